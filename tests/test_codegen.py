"""The suite's cheaper XLA code generator (tests/conftest.py, TEST_XLA_FLAGS) against XLA's default one.

The rest of the suite compiles with flags that halve XLA's compile time. Users compile with XLA's defaults,
which vectorise and contract multiply-adds into FMAs where the test flags do not. Here the tests marked
`production_codegen` (the invariances and key results: phi = 0 kept exactly by simulate and the adaptive sweep,
C5, the fixed-step path's labels against the adaptive ones, Lyapunov, periodic orbits) run in one subprocess
under the default code generator instead of here (tests/conftest.py). One of them, `test_library_cases`, computes
the library's key computations (CASES) there and saves them; the runner computes the same CASES in this process
and compares: the labels equal, the numbers within ten times the differences measured, and the phi = 0
invariance held exactly under both. CASES make the programs the other marked tests make (same shapes and
settings), so in the subprocess they cost little more than their arithmetic.
"""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from _codegen import TEST_XLA_FLAGS

# One function run on both sides: the library's main paths (Eqs. 1-8 in simulate, both tension models; the
# adaptive and fixed-step sweeps with their metrics and mode labels; the Floquet multipliers by autodiff). Each
# call is the one a `production_codegen` test makes (tests/test_dynamics.py, test_sweep.py, test_fixedstep.py,
# test_lyapunov.py), so that the default-code-generator subprocess reuses the programs it compiled for them.
CASES = textwrap.dedent("""
    import jax
    import jax.numpy as jnp
    import numpy as np
    import mpajax as mp
    from mpajax import _stability
    from mpajax._sweep import sweep

    def cases():
        out = {}
        for model in ("linear", "conservation"):
            p = mp.Params().replace(tension_model=model, omega=0.2 * np.pi, sigma=-0.075, phi0=np.pi / 2)
            out[f"traj_{model}"] = np.asarray(mp.simulate(p, 80.0, dt=0.1).y)
            sync = mp.simulate(p.replace(phi0=0.0, sigma=0.15, omega=-1.5 * np.pi), 80.0, dt=0.1)  # same compile
            out[f"sync_{model}"] = np.array([float(np.max(np.abs(np.asarray(sync.phi)))),
                                             float(np.max(np.abs(np.asarray(sync.theta))))])
        short = (np.linspace(-2 * np.pi, 2 * np.pi, 4), np.linspace(-0.2, 0.2, 3), [np.pi / 2])
        maps = {"adaptive": sweep(*short, lanes=2, t_final=20.0, window=(10.0, 20.0)),
                # the fixed-step map on 6 x 9 cells of the 201 x 201 Fig. 6 map, 80 s each
                "rk4": sweep(np.linspace(-2 * np.pi, 2 * np.pi, 201)[::40], np.linspace(-0.2, 0.2, 201)[::25],
                             [np.pi / 2], method="rk4")}
        for method, r in maps.items():
            for k in ("phi_bar", "phi_R", "amplitude", "posture", "mode"):
                out[f"sweep_{method}_{k}"] = np.asarray(r[k])
        p = mp.Params().replace(omega=jnp.asarray(0.2 * np.pi), sigma=jnp.asarray(-0.17), phi0=jnp.asarray(0.0))
        s = jax.jit(_stability.stability)(p)
        out["multipliers"] = np.sort_complex(np.asarray(s.multipliers))
        return out
""")
# the subprocess's test writes its CASES here (set by the runner)
CASES_OUT = "MPAJAX_TEST_CODEGEN_CASES"


def _default_codegen_env():
    flags = [f for f in os.environ.get("XLA_FLAGS", "").split() if f not in TEST_XLA_FLAGS]
    env = dict(os.environ, MPAJAX_TEST_DEFAULT_CODEGEN="1")
    if flags:
        env["XLA_FLAGS"] = " ".join(flags)
    else:
        env.pop("XLA_FLAGS", None)
    return env


def _cases():
    here = {}
    exec(compile(CASES, "<cases>", "exec"), here)
    return here["cases"]()


@pytest.mark.production_codegen
def test_library_cases():
    """CASES under this process's code generator: the phi = 0 invariance exactly; saved for the runner's comparison
    (with the XLA_FLAGS they ran under) when it asks."""
    out = _cases()
    for k in ("sync_linear", "sync_conservation"):
        assert np.all(out[k] == 0.0), (k, out[k])
    assert np.unique(out["sweep_rk4_mode"]).size >= 4, out["sweep_rk4_mode"]  # the map's cells span its modes
    if os.environ.get(CASES_OUT):
        np.savez(os.environ[CASES_OUT], xla_flags=np.array(os.environ.get("XLA_FLAGS", "")), **out)


def _compare_cases(path):
    """CASES here (the test code generator) against those the default-code-generator subprocess saved."""
    mine = _cases()
    with np.load(path) as default:
        child_flags = str(default["xla_flags"])
        assert not any(f in child_flags.split() for f in TEST_XLA_FLAGS), child_flags
        assert sorted(set(default.files) - {"xla_flags"}) == sorted(mine)
        for k, a in mine.items():
            b = default[k]
            if k.startswith("sync_"):  # the invariance, exactly, under both
                assert np.all(a == 0.0) and np.all(b == 0.0), (k, a, b)
            elif k.endswith("_mode"):
                np.testing.assert_array_equal(a, b, err_msg=k)
            elif k.startswith("traj_"):  # 801 samples of 80 s: measured at most 2.5e-10 (linear) and 9.2e-9
                np.testing.assert_allclose(a, b, rtol=1e-8, atol=1e-7, err_msg=k)  # (conservation) apart
            elif k.endswith("_phi_bar"):  # a circular mean: compared on the circle; measured at most 2.5e-12 apart
                np.testing.assert_array_equal(np.isnan(a), np.isnan(b), err_msg=k)
                assert np.nanmax(np.abs(np.angle(np.exp(1j * (a - b))))) < 5e-11, k
            else:  # window metrics (rk4 at most 5.2e-13 apart, adaptive 1.4e-14) and multipliers (1.0e-14)
                np.testing.assert_allclose(a, b, rtol=1e-10, atol=5e-12, err_msg=k)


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
def test_production_codegen_tests_pass_under_the_default_code_generator(deferred_to_default_codegen, tmp_path):
    """Every `production_codegen` test of this run, in one subprocess compiling with XLA's default flags; then, if
    `test_library_cases` was among them, its CASES against the same CASES here (the module's docstring).

    Each guards a bug the test flags can hide: e.g. Eq. 1's drive written plainly, f1 r1 - f2 r2, passes the
    phi = 0 tests under the test flags (the two products are rounded alike) and fails them under the default
    ones, whose FMA leaves a 1e-18 residue that an unstable phi = 0 orbit amplifies (docs/testing.md)."""
    ids = deferred_to_default_codegen
    if not ids:
        pytest.skip("no production_codegen test collected in this run")
    cases = [i for i in ids if i.endswith("::test_library_cases")]
    ids = [i for i in ids if i not in cases] + cases  # last: the programs of the others are compiled by then
    path = tmp_path / "default_cases.npz"
    env = {k: v for k, v in _default_codegen_env().items() if not k.startswith("PYTEST_XDIST")}
    env[CASES_OUT] = str(path)
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-n", "0", "-p", "no:cacheprovider", *ids],
                       capture_output=True, text=True, env=env, timeout=900, cwd=Path(__file__).resolve().parents[1])
    assert r.returncode == 0, r.stdout[-6000:] + r.stderr[-2000:]
    assert f"{len(ids)} passed" in r.stdout, r.stdout[-2000:]
    if cases:
        _compare_cases(path)
