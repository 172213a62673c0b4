"""The XLA settings mpajax asks for before the backend starts (mpajax/_xlaflags.py): vector width, threads."""

import os
import subprocess
import sys

import pytest

import mpajax._xlaflags as xf
from mpajax._xlaflags import (
    VECTOR_WIDTH_ENV,
    VECTOR_WIDTH_FLAG,
    apply_cpu_flags,
    cpu_has_avx512,
    requested_width,
    vector_width,
)


@pytest.fixture
def cpus(tmp_path, monkeypatch):
    """Fake /proc/cpuinfo files, in a process whose JAX backend counts as not yet started."""
    monkeypatch.setattr(xf, "_backend_started", lambda: False)

    def write(flags: str):
        p = tmp_path / f"cpuinfo-{abs(hash(flags))}"
        p.write_text(f"processor\t: 0\nvendor_id\t: GenuineIntel\nflags\t\t: {flags}\n\nprocessor\t: 1\n"
                     f"flags\t\t: {flags}\n")
        return str(p)
    return {"avx512": write("fpu sse2 avx avx2 fma avx512f avx512dq avx512bw"),
            "avx2": write("fpu sse2 avx avx2 fma avx512_bf16_lookalike"),
            "missing": str(tmp_path / "no-such-file")}


def test_cpu_detection_reads_the_flags_line(cpus):
    assert cpu_has_avx512(cpus["avx512"])
    assert not cpu_has_avx512(cpus["avx2"])  # a flag that merely contains the letters does not count
    assert not cpu_has_avx512(cpus["missing"])


def test_added_once_on_avx512_only(cpus):
    env = {"XLA_FLAGS": "--xla_foo=1"}
    assert not apply_cpu_flags(env, cpus["avx2"]) and env == {"XLA_FLAGS": "--xla_foo=1"}
    assert apply_cpu_flags(env, cpus["avx512"])
    assert env["XLA_FLAGS"] == f"--xla_foo=1 {VECTOR_WIDTH_FLAG}=512"
    assert not apply_cpu_flags(env, cpus["avx512"])  # idempotent
    assert env["XLA_FLAGS"].count(VECTOR_WIDTH_FLAG) == 1
    empty = {}
    assert apply_cpu_flags(empty, cpus["avx512"]) and empty["XLA_FLAGS"] == f"{VECTOR_WIDTH_FLAG}=512"


def test_the_users_choice_wins(cpus):
    env = {"XLA_FLAGS": f"{VECTOR_WIDTH_FLAG}=128"}
    assert not apply_cpu_flags(env, cpus["avx512"]) and env["XLA_FLAGS"] == f"{VECTOR_WIDTH_FLAG}=128"
    off = {VECTOR_WIDTH_ENV: "0"}
    assert vector_width(off, cpus["avx512"]) is None and not apply_cpu_flags(off, cpus["avx512"])
    assert "XLA_FLAGS" not in off
    assert vector_width({VECTOR_WIDTH_ENV: "256"}, cpus["avx512"]) == "256"
    assert vector_width({VECTOR_WIDTH_ENV: "512"}, cpus["avx2"]) == "512"
    assert vector_width({VECTOR_WIDTH_ENV: "auto"}, cpus["avx2"]) is None
    # what the command validates reads the environment only: the CPU decides "auto" later
    assert requested_width({}) == requested_width({VECTOR_WIDTH_ENV: " Auto "}) == "auto"
    assert requested_width({VECTOR_WIDTH_ENV: "off"}) is None and requested_width({VECTOR_WIDTH_ENV: "128"}) == "128"


@pytest.mark.parametrize("bad", ["1024", "wide", "-1"])
def test_a_bad_choice_names_what_is_allowed(bad, cpus):
    with pytest.raises(ValueError, match=rf"{VECTOR_WIDTH_ENV}=.*allowed are 0 .*auto, 128, 256, 512"):
        vector_width({VECTOR_WIDTH_ENV: bad}, cpus["avx2"])


def test_not_added_once_a_backend_runs(cpus, monkeypatch):
    import jax.numpy as jnp

    monkeypatch.undo()  # the real check
    jnp.zeros(1).block_until_ready()  # this process's backend is up: XLA will not read XLA_FLAGS again
    assert xf._backend_started()
    env = {}
    assert not apply_cpu_flags(env, cpus["avx512"]) and env == {}


def test_import_sets_it_before_jax_starts():
    code = ("import os, mpajax; from mpajax._xlaflags import vector_width; import jax.numpy as jnp;"
            "jnp.ones(1).block_until_ready(); w = vector_width();"
            "flags = os.environ.get('XLA_FLAGS', '');"
            f"assert (f'{VECTOR_WIDTH_FLAG}=' + w in flags) if w else '{VECTOR_WIDTH_FLAG}' not in flags, flags;"
            "print('ok')")
    env = {k: v for k, v in os.environ.items() if k != VECTOR_WIDTH_ENV}
    for choice in (None, "256"):
        if choice is not None:
            env[VECTOR_WIDTH_ENV] = choice
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
        assert out.returncode == 0 and out.stdout.strip() == "ok", (choice, out.stderr[-2000:])


def test_a_bad_choice_warns_at_import_and_the_command_refuses_it(cpus, monkeypatch, capsys):
    env = {VECTOR_WIDTH_ENV: "1024", "XLA_FLAGS": "--xla_foo=1"}
    with pytest.warns(RuntimeWarning, match=rf"{VECTOR_WIDTH_ENV}='1024': allowed are .*XLA's default vector width"):
        assert not apply_cpu_flags(env, cpus["avx512"])
    assert env["XLA_FLAGS"] == "--xla_foo=1"
    from mpajax.cli import main

    monkeypatch.setenv(VECTOR_WIDTH_ENV, "wide")
    assert main(["sweep", "--omega", "0:1:2", "--sigma", "0:0.1:2", "--phi0", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == f"mpajax: error: {VECTOR_WIDTH_ENV}='wide': allowed are 0 (XLA's default), auto, 128, 256, 512"


def test_one_thread_pool_only_before_the_backend_and_not_over_the_users_choice(monkeypatch):
    monkeypatch.setattr(xf, "_backend_started", lambda: False)
    env = {}
    assert xf.one_thread_pool(env) and env == {"PJRT_NPROC": "1"}
    assert not xf.one_thread_pool(env)  # set already
    mine = {"PJRT_NPROC": "4"}
    assert not xf.one_thread_pool(mine) and mine == {"PJRT_NPROC": "4"}
    monkeypatch.setattr(xf, "_backend_started", lambda: True)
    late = {}
    assert not xf.one_thread_pool(late) and late == {}


@pytest.mark.skipif(not os.path.isdir("/proc/self/task") or (os.cpu_count() or 1) < 2,
                    reason="counts XLA's threads through /proc on a machine of two or more cores")
def test_one_thread_pool_gives_the_backend_one_intra_op_thread():
    """What the ``--jobs`` processes rely on: XLA sizes its CPU thread pool by PJRT_NPROC when the backend is
    made (one thread), else by the cores (two or more here)."""
    # The probe widens its mask to every core it may use (a test worker may be pinned to one; a core the
    # sandbox refuses is left out) and reads each thread's name, passing over threads that end meanwhile.
    probe = ("import os, sys, mpajax._xlaflags as x\n"
             "ok = []\n"
             "for c in range(os.cpu_count() or 1):\n"
             "    try: os.sched_setaffinity(0, {c}); ok.append(c)\n"
             "    except OSError: pass\n"
             "if ok: os.sched_setaffinity(0, ok)\n"
             "if sys.argv[1] == '1': x.one_thread_pool()\n"
             "import jax; jax.devices()\n"
             "names = []\n"
             "for t in os.listdir('/proc/self/task'):\n"
             "    try: names.append(open(f'/proc/self/task/{t}/comm').read().strip())\n"
             "    except OSError: pass\n"
             "print(names.count('tf_XLAEigen'), len(os.sched_getaffinity(0)), len(names))\n")
    env = {k: v for k, v in os.environ.items() if k != "PJRT_NPROC"}
    runs = [subprocess.run([sys.executable, "-c", probe, flag], env=env, capture_output=True, text=True)
            for flag in ("1", "0")]
    for r in runs:
        assert r.returncode == 0, r.stderr
    (with_it, cores, seen), (without, _, _) = (map(int, r.stdout.split()) for r in runs)
    if cores < 2 or not seen:
        pytest.skip("this process may run on one core only, or cannot read its threads' names")
    assert with_it == 1 and without >= 2, (with_it, without)
