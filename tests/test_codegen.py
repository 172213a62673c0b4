"""The suite's cheaper XLA code generator (tests/conftest.py, TEST_XLA_FLAGS) against XLA's default one.

The rest of the suite compiles with flags that halve XLA's compile time. Users compile with XLA's defaults,
which vectorise and contract multiply-adds into FMAs where the test flags do not. Here

- the library's key computations run in a subprocess with the default code generator, and their results are
  compared with the same computations in this process: the labels equal, the numbers within ten times the
  differences measured, and the phi = 0 invariance held exactly under both;
- the tests marked `production_codegen` (the invariances and key results: phi = 0 kept exactly by simulate and
  the adaptive sweep, C5, the fixed-step path's labels against the adaptive ones, Lyapunov, periodic orbits)
  run in one subprocess under the default code generator instead of here (tests/conftest.py).
"""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from _codegen import TEST_XLA_FLAGS

# One function run on both sides: the library's main paths (Eqs. 1-8 in simulate, both tension models; the
# adaptive and fixed-step sweeps with their metrics and mode labels; the Floquet multipliers by autodiff).
CASES = textwrap.dedent("""
    import numpy as np
    import mpajax as mp
    from mpajax._sweep import sweep

    def cases():
        out = {}
        for model in ("linear", "conservation"):
            p = mp.Params().replace(tension_model=model, omega=0.2 * np.pi, sigma=-0.075, phi0=np.pi / 2)
            out[f"traj_{model}"] = np.asarray(mp.simulate(p, 20.0, dt=0.1).y)
            sync = mp.simulate(p.replace(phi0=0.0, sigma=0.15, omega=-1.5 * np.pi), 20.0, dt=0.1)  # same compile
            out[f"sync_{model}"] = np.array([float(np.max(np.abs(np.asarray(sync.phi)))),
                                             float(np.max(np.abs(np.asarray(sync.theta))))])
        grid = (np.linspace(-2 * np.pi, 2 * np.pi, 4), np.linspace(-0.2, 0.2, 3), [np.pi / 2])
        for method in ("adaptive", "rk4"):
            r = sweep(*grid, lanes=2, t_final=20.0, window=(10.0, 20.0), method=method)
            for k in ("phi_bar", "phi_R", "amplitude", "posture", "mode"):
                out[f"sweep_{method}_{k}"] = np.asarray(r[k])
        s = mp.stability(mp.Params().replace(omega=0.2 * np.pi, sigma=-0.17))
        out["multipliers"] = np.sort_complex(np.asarray(s.multipliers))
        return out
""")


def _default_codegen_env():
    flags = [f for f in os.environ.get("XLA_FLAGS", "").split() if f not in TEST_XLA_FLAGS]
    env = dict(os.environ, MPAJAX_TEST_DEFAULT_CODEGEN="1")
    if flags:
        env["XLA_FLAGS"] = " ".join(flags)
    else:
        env.pop("XLA_FLAGS", None)
    return env


def test_results_do_not_depend_on_the_code_generator(tmp_path):
    path = tmp_path / "default.npz"
    code = CASES + textwrap.dedent(f"""
        import os, json
        np.savez({str(path)!r}, **cases())
        print(json.dumps(os.environ.get("XLA_FLAGS", "")))
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=_default_codegen_env(),
                       timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    child_flags = json.loads(r.stdout.strip().splitlines()[-1])
    assert not any(f in child_flags.split() for f in TEST_XLA_FLAGS), child_flags
    here = {}
    exec(compile(CASES, "<cases>", "exec"), here)
    mine = here["cases"]()
    with np.load(path) as default:
        assert sorted(default.files) == sorted(mine)
        for k, a in mine.items():
            b = default[k]
            if k.startswith("sync_"):  # the invariance, exactly, under both
                assert np.all(a == 0.0) and np.all(b == 0.0), (k, a, b)
            elif k.endswith("_mode"):
                np.testing.assert_array_equal(a, b, err_msg=k)
            elif k.startswith("traj_"):  # 200 samples of 20 s: measured at most 1.6e-11 apart
                np.testing.assert_allclose(a, b, rtol=1e-9, atol=2e-10, err_msg=k)
            else:  # window metrics and multipliers: measured at most 6.4e-14 apart
                np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12, err_msg=k)


def test_test_code_generator_flags(monkeypatch):
    """use_test_codegen adds TEST_XLA_FLAGS to XLA_FLAGS once, keeps a flag the user set (their value wins), and
    adds nothing under MPAJAX_TEST_DEFAULT_CODEGEN=1; its subprocesses inherit the result."""
    from _codegen import use_test_codegen

    monkeypatch.delenv("MPAJAX_TEST_DEFAULT_CODEGEN", raising=False)
    monkeypatch.setenv("XLA_FLAGS", "--xla_backend_optimization_level=2 --xla_dump_to=/tmp/x")
    use_test_codegen()
    use_test_codegen()
    flags = os.environ["XLA_FLAGS"].split()
    assert flags == ["--xla_backend_optimization_level=2", "--xla_dump_to=/tmp/x",
                     "--xla_cpu_use_fusion_emitters=false"], flags
    child = subprocess.run([sys.executable, "-c", "import os; print(os.environ['XLA_FLAGS'])"], capture_output=True,
                           text=True, timeout=60)
    assert child.stdout.split() == flags
    monkeypatch.setenv("MPAJAX_TEST_DEFAULT_CODEGEN", "1")
    monkeypatch.delenv("XLA_FLAGS")
    use_test_codegen()
    assert "XLA_FLAGS" not in os.environ


@pytest.mark.skipif(os.environ.get("MPAJAX_TEST_DEFAULT_CODEGEN", "0") not in ("", "0"),
                    reason="the suite runs with the default code generator: the marked tests ran in it")
def test_production_codegen_tests_pass_under_the_default_code_generator(deferred_to_default_codegen):
    """Every `production_codegen` test of this run, in one subprocess compiling with XLA's default flags.

    Each guards a bug the test flags can hide: e.g. Eq. 1's drive written plainly, f1 r1 - f2 r2, passes the
    phi = 0 tests under the test flags (the two products are rounded alike) and fails them under the default
    ones, whose FMA leaves a 1e-18 residue that an unstable phi = 0 orbit amplifies (docs/testing.md)."""
    ids = deferred_to_default_codegen
    if not ids:
        pytest.skip("no production_codegen test collected in this run")
    env = {k: v for k, v in _default_codegen_env().items() if not k.startswith("PYTEST_XDIST")}
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-n", "0", "-p", "no:cacheprovider", *ids],
                       capture_output=True, text=True, env=env, timeout=900, cwd=Path(__file__).resolve().parents[1])
    assert r.returncode == 0, r.stdout[-6000:] + r.stderr[-2000:]
    assert f"{len(ids)} passed" in r.stdout, r.stdout[-2000:]
