"""The window as running sums (mpajax/_metrics.py window_sums_*) against the two-pass window metrics.

Both read the same samples: the fixed-step kernel's window of cells that cover every kind of window (stopped,
locked in II and IIIa, alternating, chaotic, pinned at phi = 0, diverged before the window) and that window cut
short as a divergence inside it leaves it (inf from a sample on). Fed in blocks of 1-3 samples with spare slots,
as the kernel feeds them, the sums give every metric of window_metrics | oscillator_metrics to 1e-9.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mpajax
from mpajax._fixedstep import fixed_batch
from mpajax._metrics import oscillator_metrics, window_metrics, window_sums_finish, window_sums_init, window_sums_update
from mpajax._modes import MODE_NAMES
from mpajax._settings import Settings
from mpajax._sweep import METRIC_KEYS

PI = np.pi
# (omega / pi, sigma, phi0): cells of the Fig. 6 grid (every 8th omega and sigma of 201) and one of Fig. 10's
CELLS = {"stopped": (-2.0, -0.2, PI / 2), "II": (-2.0, -0.04, PI / 2), "IIIa": (-0.24, -0.104, PI / 2),
         "alternating": (1.84, -0.072, PI / 2), "chaotic": (-1.2, 0.04, PI / 2), "diverged": (-2.0, 0.056, PI / 2),
         "pinned": (-1.92, np.linspace(-0.2, 0.2, 201)[147], 0.0)}
T_FINAL, WINDOW = 80.0, (70.0, 80.0)
TOL = 1e-9
# metrics that are rounding noise on a window at rest (a pendulum at rest: theta's last bits make and unmake
# "peaks"; the oscillator speeds are ~1e-14 rad/s, so their spread over their mean is noise over noise)
NOISE_AT_REST = {"n_peaks", "peak_spread", "speed_cv"}


@pytest.fixture(scope="module")
def windows():
    ts = Settings(t_final=T_FINAL, window=WINDOW).window_times()
    c = np.array(list(CELLS.values()))
    cells = {"omega": jnp.asarray(c[:, 0] * PI), "sigma": jnp.asarray(c[:, 1]), "phi0": jnp.asarray(c[:, 2])}
    ys = np.asarray(jax.jit(lambda q: fixed_batch(q, mpajax.Params(), ts, T_FINAL, 0.025)[0])(cells))
    cut = ys[list(CELLS).index("II")].copy()
    cut[500:] = np.inf  # as a divergence at 75 s leaves the window
    ys = np.concatenate([ys, cut[None]])
    names = [*CELLS, "diverged in window"]
    params = mpajax.Params().replace(omega=np.append(c[:, 0] * PI, c[1, 0] * PI), sigma=np.append(c[:, 1], c[1, 1]),
                                     phi0=np.append(c[:, 2], c[1, 2]))
    return ts, ys, names, params, cells


def _two_pass(ts, ys, params):
    def one(y, om, sg):
        p = mpajax.Params().replace(omega=om, sigma=sg)
        return window_metrics(jnp.asarray(ts), y, WINDOW) | oscillator_metrics(jnp.asarray(ts), y, p, WINDOW)

    return jax.device_get(jax.jit(jax.vmap(one))(jnp.asarray(ys), params.controller.omega, params.controller.sigma))


def _running(ts, ys, params, rng):
    """The sums over the samples, in blocks of 1-3 padded to 3 slots (the spare ones absent), in NumPy."""
    from mpajax._dynamics import vector_field

    with np.errstate(all="ignore"):
        lanes = ys.shape[0]
        w = np.stack([np.asarray(vector_field(0.0, np.where(np.isfinite(ys[i]), ys[i], 0.0),
                                              params.replace(omega=params.controller.omega[i],
                                                             sigma=params.controller.sigma[i],
                                                             phi0=params.controller.phi0[i])))
                      for i in range(lanes)])
        acc = window_sums_init((lanes,), np)
        j = 0
        while j < ts.size:
            r = int(rng.integers(1, 4))
            idx = np.arange(j, j + 3)
            present = idx < min(j + r, ts.size)
            idx = np.minimum(idx, ts.size - 1)
            y = ys[:, idx].transpose(1, 2, 0)  # (3, 4, lanes)
            valid = np.isfinite(y[:, 0]) & present[:, None]
            acc = window_sums_update(acc, ts[idx], y[:, 0], y[:, 2], y[:, 3], w[:, idx, 2].T, w[:, idx, 3].T, valid,
                                     present, params.controller.omega, xp=np)
            j += int(present.sum())
        return window_sums_finish(acc, np)


def test_running_sums_equal_the_two_pass_metrics(windows):
    ts, ys, names, params, _ = windows
    ref = _two_pass(ts, ys, params)
    got = _running(ts, ys, params, np.random.default_rng(0))
    assert set(got) == set(ref) and set(got) | {"t_end", "divergence", "result", "num_steps"} == set(METRIC_KEYS)
    for k in ref:
        a, b = np.asarray(ref[k], float), np.asarray(got[k], float)
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b), err_msg=k)
        ok = ~np.isnan(a) & ~(np.asarray(ref["stopped"]) & (k in NOISE_AT_REST))
        np.testing.assert_allclose(b[ok], a[ok], rtol=0, atol=TOL * max(1.0, np.abs(a[ok]).max()), err_msg=k)
    # the cells are what they stand for
    assert np.isnan(ref["phi_bar"][names.index("diverged")]) and ref["n_peaks"][names.index("diverged")] == 0
    assert ref["stopped"][names.index("stopped")] and ref["alternation"][names.index("alternating")] > 0.5
    assert ref["peak_spread"][names.index("chaotic")] > 0.1 and ref["phi_mean"][names.index("pinned")] == 0
    assert 0 < np.isfinite(ys[-1, :, 0]).sum() < ts.size


def test_kernel_metrics_equal_its_samples_reduced_twice(windows):
    """The sweep's kernel (run_cells: the running sums inside the saving loop) against fixed_batch's samples
    through the two-pass metrics: one stepping code, two programs. Labels equal; the metrics within 1e-9
    (chaotic cells: the programs may round differently, which the chaotic cell amplifies; rest-noise metrics
    excluded). Without compaction, so every cell runs to t_final."""
    from mpajax._fixedstep import run_cells
    from mpajax._modes import classify_mode

    ts, ys, names, params, cells = windows
    ref = _two_pass(ts, ys[:-1], params.replace(omega=params.controller.omega[:-1],
                                                sigma=params.controller.sigma[:-1], phi0=params.controller.phi0[:-1]))
    got = {}

    def done(idx, out):
        for k, v in out.items():
            got.setdefault(k, np.zeros(len(CELLS), np.asarray(v).dtype))[idx] = v

    run_cells({k: np.asarray(v) for k, v in cells.items()}, mpajax.Params(), ts, T_FINAL, 0.025, done, lanes=32,
              compact=False)
    refx = {k: np.asarray(v) for k, v in ref.items()} | {k: got[k] for k in ("divergence", "result")}
    np.testing.assert_array_equal(classify_mode(got), classify_mode(refx))
    assert MODE_NAMES[classify_mode(got)[names.index("diverged")]] == "diverged"
    regular = [i for i, n in enumerate(names[:-1]) if n != "chaotic"]
    for k in ref:
        a, b = np.asarray(ref[k], float)[regular], np.asarray(got[k], float)[regular]
        if k in NOISE_AT_REST:
            keep = ~np.asarray(ref["stopped"])[regular]
            a, b = a[keep], b[keep]
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b), err_msg=k)
        ok = ~np.isnan(a)
        if k == "phi_bar":  # an angle in [0, 2 pi): at 0 its rounding may wrap it to 2 pi
            a, b = np.zeros_like(a), np.angle(np.exp(1j * (b - a)))
        if k == "phi_mean_raw":  # rounding noise where phi sits at 0 (samples just above 0 and just below 2 pi)
            ok &= np.abs(np.angle(np.exp(1j * np.asarray(ref["phi_bar"])[regular]))) > 1e-3
        np.testing.assert_allclose(b[ok], a[ok], rtol=0, atol=TOL, err_msg=k)
