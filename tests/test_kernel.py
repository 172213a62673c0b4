"""The fixed-step map kernel (mpajax/_fixedstep.py): its vector field is the model's, a cell's result does not depend
on its lane or the batching, the mirror-symmetric phi0 = 0 solution stays exact, and compacting settled lanes out
of the pool changes nothing but rounding noise."""

import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mpajax
from mpajax import _fixedstep as fs
from mpajax._dynamics import initial_state, signals, vector_field
from mpajax._modes import label_sweep
from mpajax._pendulum import moment_arms
from mpajax._settings import Settings
from mpajax._sweep import METRIC_KEYS
from mpajax._tension import G1, G2, linear_coefficients

PI = np.pi
GRID_O, GRID_S = np.linspace(-2 * PI, 2 * PI, 201), np.linspace(-0.2, 0.2, 201)
# 32 cells of the 201 x 201 Fig. 6 grid (indices into omega, sigma): 16 that come to rest before the window, 16 that
# do not (locked, irregular, diverged); one pool of 32 lanes, as the other 80 s kernel tests use
MIXED = [(192, 120), (176, 160), (168, 136), (56, 72), (192, 160), (24, 16), (88, 80), (112, 128), (48, 64),
         (128, 144), (88, 96), (184, 120), (8, 40), (64, 64), (160, 144), (40, 0), (144, 40), (184, 80), (120, 192),
         (80, 192), (144, 88), (16, 184), (192, 48), (136, 72), (120, 0), (88, 192), (72, 128), (120, 64),
         (48, 152), (40, 144), (96, 192), (192, 72)]
# metrics that are rounding noise on a window at rest (theta's last bits make and unmake "peaks"; the oscillator
# speeds are ~1e-14 rad/s, their spread over their mean noise over noise), and the mean of phi wrapped into
# [0, 2 pi) where phi sits at 0
NOISE_AT_REST = ("n_peaks", "peak_spread", "speed_cv", "phi_mean_raw")


def _term_scale(y, p, coeffs):
    """The size of the terms each component of the vector field sums (its condition): relative to it, not to the
    component itself, which vanishes where the terms cancel (Eq. 9: omega = sigma f cos theta)."""
    s = signals(y, p, coeffs)
    r1, r2 = moment_arms(p.pendulum, y[0])
    pe, c, m = p.pendulum, p.controller, p.mpa
    tension = []
    for i in (1, 2):  # |each term| of Eq. 5 (linear) or Eq. 14 (conservation)
        P, L, v = s[f"p{i}"], s[f"L{i}"], s[f"v{i}"]
        if m.tension_model == "linear":
            S1, S2, S3, S4 = coeffs
            terms = abs(S1 * P) + abs(S2 * P * L) + abs(S3 * L) + abs(S4)
        else:
            terms = abs(P * G1(m, L)) + abs(G2(m, L))
        tension.append(terms + abs(m.gamma * v))
    gravity = abs(0.5 * pe.m * pe.g * pe.l0 * np.sin(y[0]))
    return np.array([abs(y[1]), ((tension[0] + tension[1]) * (abs(r1) + abs(r2)) + gravity) / pe.I,
                     abs(c.omega) + abs(c.sigma * tension[0] * np.cos(y[0])),
                     abs(c.omega) + abs(c.sigma * tension[1] * np.cos(y[0]))])


@pytest.mark.parametrize("model,slack", [("linear", False), ("linear", True), ("conservation", False),
                                         ("conservation", True)])
def test_kernel_vector_field_is_the_model(model, slack):
    """The kernel's slope (its sin/cos, its lane-major rates) against _dynamics.vector_field in NumPy (libm) on
    random states and per-lane parameters: within 1e-13 of each component's term scale."""
    rng = np.random.default_rng(7)
    lanes = 256
    base = mpajax.Params().replace(tension_model=model, slack=slack)
    cells = {"omega": rng.uniform(-2 * PI, 2 * PI, lanes), "sigma": rng.uniform(-0.2, 0.2, lanes),
             "A": rng.uniform(0.05e6, 0.4e6, lanes)}
    y = np.stack([rng.uniform(-PI, PI, lanes), rng.uniform(-8, 8, lanes), rng.uniform(-600, 600, lanes),
                  rng.uniform(-600, 600, lanes)])
    k = np.asarray(jax.jit(lambda c, y: fs._join(fs._Loop(c, base, 0.025).rates(fs._state(y))[0]))(
        {n: jnp.asarray(v) for n, v in cells.items()}, y))
    coeffs = tuple(float(c) for c in linear_coefficients(base.mpa)) if model == "linear" else None
    worst = 0.0
    for i in range(lanes):
        p = base.replace(omega=cells["omega"][i], sigma=cells["sigma"][i], A=cells["A"][i])
        ref = np.asarray(vector_field(0.0, y[:, i], p, coeffs))
        worst = max(worst, float(np.max(np.abs(k[:, i] - ref) / _term_scale(y[:, i], p, coeffs))))
    assert worst < 1e-13, worst


def _run(cells, lanes, compact):
    out = {}

    def done(i, o):
        for key in METRIC_KEYS:
            out.setdefault(key, np.zeros(len(next(iter(cells.values()))), np.asarray(o[key]).dtype))[i] = o[key]

    stats = {}
    fs.run_cells(cells, mpajax.Params(), Settings().window_times(), 80.0, 0.025, done, lanes=lanes, compact=compact,
                 stats=stats)
    return out, stats


def test_compaction_changes_only_rounding_noise():
    """Cells that settled at rest leave the pool early (SETTLE) with the metrics of a window that holds their
    state; against running every cell to t_final: the same labels (mode, motion, both regions) and every metric
    within 1e-9, but the rest-noise ones of the cells at rest; the pool stepped its lanes less."""
    o, s = (np.array(v) for v in zip(*MIXED, strict=True))
    cells = {"omega": GRID_O[o], "sigma": GRID_S[s], "phi0": np.full(o.size, PI / 2)}
    full, st_full = _run(cells, 32, compact=False)
    fast, st_fast = _run(cells, 32, compact=True)
    assert st_full["settled"] == 0 and st_fast["settled"] >= 12
    assert st_fast["pool_lane_steps"] < 0.85 * st_full["pool_lane_steps"]
    rest = np.asarray(full["stopped"], bool)
    assert rest.sum() >= 12
    for k in METRIC_KEYS:
        a, b = np.asarray(full[k], float), np.asarray(fast[k], float)
        keep = ~rest if k in NOISE_AT_REST else np.ones(a.size, bool)
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b), err_msg=k)
        d = np.abs(np.angle(np.exp(1j * (a - b)))) if k == "phi_bar" else np.abs(a - b)  # phi_bar: an angle
        assert np.nanmax(np.where(keep, d, 0.0)) <= 1e-9, (k, np.nanmax(np.where(keep, d, 0.0)))
    shape = (1, o.size, 1)
    la, lb = ({k: np.asarray(v).reshape(shape) for k, v in r.items()} for r in (full, fast))
    for r in (la, lb):
        r["omega"], r["sigma"] = cells["omega"], np.zeros(1)
        label_sweep(r, 10.0)
    for k in ("mode", "motion", "region", "amp_region"):
        np.testing.assert_array_equal(la[k], lb[k], err_msg=k)


@pytest.fixture
def traced(monkeypatch):
    """The names of the rk4 programs ("pool", "window") traced into a new program while the test runs (their
    loops are traced in compile threads, so they are counted as their loop functions are called)."""
    names = []
    pre_window, saving = fs._pre_window, fs._saving
    monkeypatch.setattr(fs, "_pre_window", lambda *a: names.append("pool") or pre_window(*a))
    monkeypatch.setattr(fs, "_saving", lambda *a: names.append("window") or saving(*a))
    return names


def test_maps_of_another_duration_and_step_share_the_compiled_programs(traced, monkeypatch):
    """The pool's step and window start are arguments of its compiled program: a map of another duration, window
    and step (same lanes) traces and compiles no new pool, and one whose window has the same samples per step
    and padded sizes (``window_plan``) no new window; its cells are those of fixed_metrics, the lockstep loop
    with the plan as constants (to rounding)."""
    o, s = (np.array(v) for v in zip(*MIXED[:8], strict=True))
    cells = {"omega": GRID_O[o], "sigma": GRID_S[s], "phi0": np.full(o.size, PI / 2)}
    base = mpajax.Params()
    fs.run_cells(cells, base, np.linspace(10.0, 12.0, 201), 12.0, 0.025, lambda i, o: None, lanes=32)
    traced.clear()  # what that first map compiled
    ts, out = np.linspace(5.0, 7.0, 101), {}

    def done(i, res):
        for key in ("amplitude", "phi_R", "posture", "num_steps"):
            out.setdefault(key, np.zeros(o.size, np.asarray(res[key]).dtype))[i] = res[key]

    fs.run_cells(cells, base, ts, 7.0, 0.02, done, lanes=32)
    assert "pool" not in traced
    traced.clear()  # a window of the same samples per step and padded sizes as the first: no new window either
    fs.run_cells(cells, base, np.linspace(7.0, 9.0, 201), 9.0, 0.025, lambda i, o: None, lanes=32)
    monkeypatch.undo()  # counting ends (the traced fixture patches with this monkeypatch)
    assert not traced
    ref = jax.jit(lambda c: fs.fixed_metrics(c, base, ts, 7.0, 0.02))(cells)
    np.testing.assert_array_equal(out["num_steps"], np.asarray(ref["num_steps"]))
    for key in ("amplitude", "phi_R", "posture"):
        np.testing.assert_allclose(out[key], np.asarray(ref[key]), rtol=1e-9, atol=1e-9, err_msg=key)  # SETTLE


def test_calibration_starts_the_window_compile_and_its_warm_up_takes_no_step(traced, monkeypatch):
    """The time calibration (``pool_rate``) starts compiling the sweep's window program beside its own pool, by a
    call whose plan takes no step (its lanes come back as they went in); the sweep that follows traces neither
    program again. 96 lanes and a 12.5 s plan: programs no other test compiles."""
    o, s = (np.array(v) for v in zip(*MIXED[:8], strict=True))
    cells = {"omega": GRID_O[o], "sigma": GRID_S[s], "phi0": np.full(o.size, PI / 2)}
    base, ts = mpajax.Params(), np.linspace(10.5, 12.5, 201)
    warming = set(fs._WARM)
    rate, _ = fs.pool_rate(cells, base, ts, 12.5, 0.025, 96, 50)
    assert rate > 0
    new = [f for k, f in fs._WARM.items() if k not in warming]
    assert len(new) == 1, "the calibration started no window compile"
    acc, y, alive, n_end = new[0].result()
    y0 = np.asarray(initial_state(base.replace(phi0=cells["phi0"]), np)).T
    np.testing.assert_array_equal(np.asarray(y)[:, :8], y0)  # no step taken
    assert np.all(np.asarray(alive)) and sorted(traced) == ["pool", "window"]
    traced.clear()
    fs.run_cells(cells, base, ts, 12.5, 0.025, lambda i, o: None, lanes=96)
    monkeypatch.undo()  # counting ends (the traced fixture patches with this monkeypatch)
    assert not traced


@pytest.mark.production_codegen
def test_two_host_devices_give_one_devices_map(tmp_path):
    """The fixed-step map on two host devices (one program for both, two pools taking turns; set before jax
    starts, so in a subprocess) is bit for bit the one-device map, over several calls, refills and window
    batches; the time calibration runs that program on both devices. Bit for bit as users compile it."""
    # the default duration and window at 64 lanes: in the runner the one-device map's programs are those of
    # test_codegen's rk4 case; 144 cells over 2 x 64 lanes refill
    grid = (np.linspace(-2 * PI, 2 * PI, 12), np.linspace(-0.2, 0.2, 12), [PI / 2])
    kw = {"method": "rk4", "lanes": 64}
    code = textwrap.dedent(f"""
        import numpy as np, jax
        import mpajax
        from mpajax import _fixedstep as fs
        from mpajax._sweep import sweep
        from mpajax._settings import Settings
        devices = jax.local_devices()
        assert len(devices) == 2
        r = sweep(*{[list(g) for g in grid]!r}, devices=devices, **{kw!r})
        s = Settings(method="rk4")
        cells = {{"omega": np.linspace(-6, 6, 8), "sigma": np.full(8, -0.05), "phi0": np.full(8, np.pi / 2)}}
        rate, extra = fs.pool_rate(cells, mpajax.Params(), s.window_times(), s.t_final, s.step, 64, 100,
                                   devices=devices)
        assert np.isfinite(rate) and rate > 0 and extra >= 0, (rate, extra)
        np.savez({str(tmp_path / "two.npz")!r}, **{{k: v for k, v in r.items() if isinstance(v, np.ndarray)}})
    """)
    flags = " ".join([os.environ.get("XLA_FLAGS", ""), "--xla_force_host_platform_device_count=2"]).strip()
    r = subprocess.run([sys.executable, "-c", code], env=dict(os.environ, XLA_FLAGS=flags, JAX_PLATFORMS="cpu"),
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    from mpajax._sweep import sweep

    one = sweep(*grid, **kw)
    with np.load(tmp_path / "two.npz") as two:
        assert {"mode", "phi_bar", "amplitude"} <= set(two.files)
        for k in two.files:
            np.testing.assert_array_equal(np.asarray(one[k]), two[k], err_msg=k)


@pytest.mark.production_codegen
def test_cell_independent_of_lane_and_batching_under_the_default_code_generator():
    """As users compile it (XLA's default code generator: a production_codegen test, so in the runner's
    subprocess): a cell's outputs are bit for bit the same whatever its lane and the pool it runs in (22 cells in
    pools of 1 and 22 requested lanes, permuted), so a multi-process run equals a one-process run; and the
    phi0 = 0 cells of the omega = -1.92 pi row, where the mirror-symmetric solution is unstable, keep theta = 0
    and phi = 0 exactly. With lanes not padded to a multiple of LANE_ALIGN (set it to 1), the cells' last bits
    depend on their lane and this fails."""
    from mpajax._sweep import sweep_cells

    rng = np.random.default_rng(3)
    sym = np.linspace(-0.2, 0.2, 201)[[147, 149, 158, 167, 172, 186, 191, 194, 195]]
    n = 13
    cells = {"omega": np.concatenate([np.full(9, -1.92 * np.pi), rng.uniform(-2 * np.pi, 2 * np.pi, n)]),
             "sigma": np.concatenate([sym, rng.uniform(-0.2, 0.2, n)]),
             "phi0": np.concatenate([np.zeros(9), np.full(n, np.pi / 2)])}
    a = sweep_cells(cells, method="rk4", lanes=1)
    perm = rng.permutation(cells["omega"].size)
    b = sweep_cells({k: v[perm] for k, v in cells.items()}, method="rk4", lanes=22)
    differ = [k for k in a if not np.array_equal(np.asarray(a[k])[perm], np.asarray(b[k]), equal_nan=True)]
    assert differ == [], differ
    for r, order in ((a, slice(None)), (b, np.argsort(perm))):
        for k in ("amplitude", "swing", "phi_mean"):
            assert float(np.max(np.abs(np.asarray(r[k])[order][:9]))) == 0.0, k
