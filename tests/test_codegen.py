"""The suite's cheaper XLA code generator (tests/conftest.py, TEST_XLA_FLAGS) against XLA's default one.

The rest of the suite compiles with flags that halve XLA's compile time. Users compile with XLA's defaults.
Here the library's key computations run in a subprocess with the default code generator, and their results
are compared with the same computations in this process: the labels equal, the numbers within ten times the
differences measured, and the phi = 0 invariance (Eq. 1's sum/difference form, which FMA contraction would
break) held to 1e-10 under both (measured: exactly 0).
"""

import json
import os
import subprocess
import sys
import textwrap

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
            if k.startswith("sync_"):  # the invariance, to the bound of test_dynamics, under both
                assert np.all(a < 1e-10) and np.all(b < 1e-10), (k, a, b)
            elif k.endswith("_mode"):
                np.testing.assert_array_equal(a, b, err_msg=k)
            elif k.startswith("traj_"):  # 200 samples of 20 s: measured at most 1.6e-11 apart
                np.testing.assert_allclose(a, b, rtol=1e-9, atol=2e-10, err_msg=k)
            else:  # window metrics and multipliers: measured at most 6.4e-14 apart
                np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12, err_msg=k)


@pytest.mark.skipif(os.environ.get("MPAJAX_TEST_DEFAULT_CODEGEN", "0") not in ("", "0"),
                    reason="the suite runs with the default code generator (MPAJAX_TEST_DEFAULT_CODEGEN=1)")
def test_suite_runs_with_the_test_code_generator():
    flags = os.environ.get("XLA_FLAGS", "").split()
    assert all(f.split("=", 1)[0] in {g.split("=", 1)[0] for g in flags} for f in TEST_XLA_FLAGS), flags
