"""Gradient calibration: a smooth loss on a few representative runs, minimised through the solve (issue 12, item 6).

    python experiments/calibrate_grad.py [--from results/cal_pm*.npz | --wide results/cal_wide_linear/wide.npz]
                                         [--starts 4] [--steps 40] [--skip-defaults]
                                         [--out results/calibration_grad.json] [--quick]

The random search (experiments/calibrate.py) scores every set by the claim code (mpajax/_claims.py),
whose tests are steps: a gradient sees nothing there. Here each claim the runs can show gets a smooth
surrogate, a residual that is ~0 where the claim's inequality holds with a margin and grows linearly
outside it; the loss is half their sum of squares over CELLS, each cell one diffrax solve
(Tsit5, 0-80 s, the cells in sequence). jax.grad differentiates it through the solve with diffrax's default checkpointed
adjoint (RecursiveCheckpointAdjoint, as mpajax/_boundaries.py does for its Floquet indicator), and
optimistix's BFGS minimises it over the six unknowns, mapped through a sigmoid into the search box
of experiments/calibrate.py (so a step cannot leave it), from the best sets of the random search.

The surrogates (never the metrics: the result is scored again by mpajax._claims and the sweep):

| residual | claim | surrogate |
| --- | --- | --- |
| fig5_phi | C1 | (phi_mean - pi) / (pi/4), phi_mean the paper's plain mean of phi mod 2pi, its sawtooth smoothed |
| fig5_lock | C1 | softplus((0.9 - phi_R) / 0.05) |
| fig7_phi | C2 | (phi_mean - pi) / (pi/4) |
| fig7_amp | C2 | softplus((amp5 - amp7 + 0.05) / 0.05), amp a soft maximum of theta (TAU) |
| fig5_cv | C3 | softplus((speed_cv - 0.35) / 0.05) |
| fig7_alt | C3 | softplus((0.3 - alternation) / 0.05), alternation with sigmoid steps |
| fig9_stop | C4 | softplus(log(mean abs(phi_i') / 1e-3)) |
| amp_i_*, amp_iii_* | C7's numbers | (amplitude - pi/3) / (0.3 pi/3), (amplitude - pi/6) / (0.3 pi/6) |

A run that diverges or does not reach 80 s contributes DIVERGED to each of its residuals, with zero gradient.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from calibrate import AMP_TOL, CELLS, RANGES, TARGET_AMP  # noqa: E402  (the random search's cells and box)

import mpajax as mp  # noqa: E402  (float64 on import)
from mpajax import Divergence, Settings, circular_mean, initial_state, solve, vector_field, window_metrics  # noqa: E402

PI = math.pi
DIVERGED = 10.0  # residual of each surrogate of a run that diverged
WINDOW = (70.0, 80.0)
TAU = 0.01  # rad: temperature of the soft maximum of theta that stands in for the amplitude in the loss
K_SAW = 12  # Fourier terms of the smoothed sawtooth (phi mod 2pi); the wrap is smeared over ~2pi/K


def ranges():
    return RANGES


def to_values(z):
    """Unconstrained z (6,) -> {name: value} inside RANGES (log-uniform ranges mapped in log)."""
    out = {}
    for i, (k, (lo, hi, log)) in enumerate(ranges().items()):
        u = jax.nn.sigmoid(z[i])
        out[k] = jnp.exp(math.log(lo) + u * math.log(hi / lo)) if log else lo + u * (hi - lo)
    return out


def from_values(s: dict) -> np.ndarray:
    """Inverse of to_values (values at the box's edge are pulled 1e-6 inside)."""
    z = []
    for k, (lo, hi, log) in ranges().items():
        u = (math.log(s[k] / lo) / math.log(hi / lo)) if log else (s[k] - lo) / (hi - lo)
        u = min(max(u, 1e-6), 1 - 1e-6)
        z.append(math.log(u / (1 - u)))
    return np.array(z)


def cell_params(v: dict, omega, sigma, phi0=PI / 2, model="linear", slack=False):
    return mp.Params(mp.Pendulum(), mp.MPA(braid_angle=jnp.radians(v["braid_deg"]), wall=v["wall"], C1=v["C1"],
                                          C2=v["C2"], gamma=-v["gamma"], tension_model=model, slack=slack),
                     mp.Controller(omega=omega, sigma=sigma, A=v["A"], phi0=phi0))


def soft_mod2pi(x, K=K_SAW):
    """phi mod 2pi with its jump at 0 smoothed: pi - 2 sum_k s_k sin(k x)/k, Lanczos factors s_k (no overshoot
    beyond a few %). Equal to mod(x, 2pi) away from the wrap; used only inside the loss."""
    x = jnp.asarray(x)
    k = jnp.arange(1, K + 1, dtype=float).reshape((1,) * x.ndim + (K,))  # the harmonics on a new last axis of x
    s = jnp.sinc(k / (K + 1))
    return PI - 2.0 * jnp.sum(s * jnp.sin(k * x[..., None]) / k, -1)


def _soft_step(x, scale):
    return jax.nn.sigmoid(x / scale)


def smooth_features(t, y, p, finite, window=WINDOW):
    """Smooth stand-ins of the claim features of one run on its window samples (y sanitised: finite)."""
    phi = y[:, 2] - y[:, 3]
    _, R = circular_mean(phi)
    m = window_metrics(t, y, window)
    w = vector_field(0.0, y, p)
    w1, w2 = w[:, 2], w[:, 3]

    def cv(x):
        return jnp.std(x) / jnp.maximum(jnp.abs(jnp.mean(x)), 1e-12)

    a1, a2 = jnp.abs(w1), jnp.abs(w2)
    fast, slow = jnp.maximum(a1, a2), jnp.minimum(a1, a2)
    om = jnp.abs(p.controller.omega)
    alt = jnp.mean(_soft_step(0.2 * fast - slow, 0.02 * om) * _soft_step(fast - 0.5 * om, 0.05 * om))
    # The peak mean jumps when a small secondary peak appears or goes (a multi-peak swing): the loss reads a
    # soft maximum of theta instead, continuous and smooth: TAU log(mean exp(theta / TAU)), between max - TAU log N
    # and the max (about 0.02 rad under it for a sinusoidal swing)
    amp_soft = TAU * jax.nn.logsumexp(y[:, 0] / TAU) - TAU * jnp.log(y.shape[0])
    return {"phi_mean": jnp.mean(soft_mod2pi(phi)), "phi_R": R, "amplitude": m["amplitude"], "amp_soft": amp_soft,
            "speed_cv": jnp.maximum(cv(w1), cv(w2)), "alternation": alt,
            "stop_speed": jnp.mean(fast), "finite": finite}


def _softplus(x, scale):
    return jax.nn.softplus(x / scale)


def residuals_of(f: dict, names) -> dict:
    """Named residuals from the per-cell smooth features ({feature: (n_cells,)}, cells in ``names`` order)."""
    i = {n: k for k, n in enumerate(names)}

    def g(cell, key):
        return f[key][i[cell]]

    r = {}
    if "fig5" in i:
        r["fig5_phi"] = (g("fig5", "phi_mean") - PI) / (PI / 4)
        r["fig5_lock"] = _softplus(0.9 - g("fig5", "phi_R"), 0.05)
        r["fig5_cv"] = _softplus(g("fig5", "speed_cv") - 0.35, 0.05)
    if "fig7" in i:
        r["fig7_phi"] = (g("fig7", "phi_mean") - PI) / (PI / 4)
        r["fig7_alt"] = _softplus(0.3 - g("fig7", "alternation"), 0.05)
        if "fig5" in i:
            r["fig7_amp"] = _softplus(g("fig5", "amp_soft") - g("fig7", "amp_soft") + 0.05, 0.05)
    if "fig9" in i:
        r["fig9_stop"] = _softplus(jnp.log(g("fig9", "stop_speed") / 1e-3), 1.0)
    for n in names:
        for pre, target in TARGET_AMP.items():
            if n.startswith(pre + "_"):
                r[n] = (g(n, "amp_soft") - target) / (AMP_TOL * target)
    cells_of = {k: [c for c in names if k.startswith(c)] for k in r}
    out = {}
    for k, v in r.items():
        ok = jnp.all(jnp.stack([g(c, "finite") for c in cells_of[k]]))
        out[k] = jnp.where(ok, v, DIVERGED)
    return out


def make_loss(cells: dict = CELLS, *, t_final=80.0, window=WINDOW, rtol=1e-7, atol=1e-8, max_steps=2**16,
              model="linear", slack=False):
    """(z -> residuals dict, z -> loss) for the cells {name: (omega, sigma)} each one solve, in sequence."""
    names = list(cells)
    om = jnp.asarray([cells[n][0] for n in names])
    sg = jnp.asarray([cells[n][1] for n in names])
    ts = jnp.asarray(np.round(np.arange(round(window[0] / 0.01), round(window[1] / 0.01) + 1) * 0.01, 10))
    settings = Settings(t_final=t_final, window=window, rtol=rtol, atol=atol, max_steps=max_steps)

    def one(v, omega, sigma):
        p = cell_params(v, omega, sigma, model=model, slack=slack)
        _, ys, t_end, div, _, _ = solve(p, initial_state(p, jnp), ts, jnp.asarray(0.0), jnp.asarray(t_final),
                                        settings)
        finite = jnp.all(jnp.isfinite(ys)) & (div == Divergence.none) & (t_end >= t_final - 1e-9)
        ys = jnp.where(jnp.isfinite(ys), ys, 0.0)  # a NaN in a discarded branch would poison the gradient
        return smooth_features(ts, ys, p, finite, window)

    def residuals(z):
        v = to_values(z)
        # The cells in sequence. A vmapped batch gives the same gradient (to 1e-6 on the 7 CELLS at the
        # defaults; tests/test_batched_grad.py): the sign disagreement once blamed on vmap came from the
        # old loss (the peak mean jumps), docs/sweep.md "Gradients through a batch of solves"
        f = jax.lax.map(lambda c: one(v, c[0], c[1]), (om, sg))
        return residuals_of(f, names)

    def loss(z, args=None):
        r = residuals(z)
        return 0.5 * sum(jnp.sum(x**2) for x in r.values())

    return jax.jit(residuals), loss


def start_sets(sources, top):
    """The ``top`` best distinct sets of random-search files (calibrate_maps.best_sets ranks them)."""
    from calibrate_maps import best_sets

    return best_sets(sources, top)


_BFGS = {}


def _bfgs(loss, rtol, atol):
    """optimistix BFGS's init/step/terminate for this loss, compiled once per loss (every start reuses them)."""
    key = (id(loss), rtol, atol)
    if key not in _BFGS:
        import equinox as eqx
        import optimistix as optx

        solver = optx.BFGS(rtol=rtol, atol=atol)

        def fn(z, scale):
            return loss(z) / scale, None

        f_struct = jax.ShapeDtypeStruct((), jnp.float64)
        _BFGS[key] = (eqx.filter_jit(lambda z, a: solver.init(fn, z, a, {}, f_struct, None, frozenset())),
                      eqx.filter_jit(lambda z, a, s: solver.step(fn, z, a, {}, s, frozenset())),
                      eqx.filter_jit(lambda z, a, s: solver.terminate(fn, z, a, {}, s, frozenset())), loss)
    return _BFGS[key][:3]


def minimise(loss, z0, steps, rtol=1e-4, atol=1e-4, log=print):
    """BFGS from z0, step by step (progress and the loss history) through optimistix's solver interface.

    The loss is divided by the max-norm of its gradient at z0 (a traced argument: no recompile), so the
    first trial step moves no unknown by more than 1 in z (a quarter of its box near the middle) instead
    of a gradient's worth, which a backtracking line search would halve many times at a full solve each.
    Returns ((best loss, its z), losses of the accepted points).
    """
    init, step, term = _bfgs(loss, rtol, atol)
    z0 = jnp.asarray(z0)
    one = jnp.asarray(1.0)
    _, state, _ = step(z0, one, init(z0, one))  # evaluates loss and gradient at z0
    f0, g0 = float(state.f_info.f), np.asarray(state.f_info.grad)
    scale = jnp.asarray(max(float(np.max(np.abs(g0))), 1e-12))
    log(f"    loss {f0:.4g} at the start, gradient max-norm {float(scale):.3g} (the loss is divided by it)")
    z, state = z0, init(z0, scale)
    hist, best = [f0], (f0, np.asarray(z0))
    t0 = time.time()
    for k in range(steps):
        z, state, _ = step(z, scale, state)
        val = float(state.f_info.f) * float(scale)  # the loss at the accepted point z
        hist.append(val)
        if np.isfinite(val) and val < best[0]:
            best = (val, np.asarray(z))
        log(f"    step {k + 1}/{steps}: loss {val:.4g} (best {best[0]:.4g}) [{time.time() - t0:.0f} s]")
        done, _ = term(z, scale, state)
        if bool(done) and k > 0:
            break
    return best, hist


def parse(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--from", dest="sources", nargs="*", default=None,
                    help="random-search files to start from (default results/cal_pm*.npz; none: the defaults)")
    ap.add_argument("--starts", type=int, default=4, help="best distinct sets to start from (plus the defaults)")
    ap.add_argument("--steps", type=int, default=40, help="BFGS steps per start")
    ap.add_argument("--params", nargs="*", default=[], help="parameter files (.json) to start from too")
    ap.add_argument("--wide", nargs="*", default=[], help="experiments/calibrate_wide.py outputs (wide.npz): start "
                    "from their --starts best sets (instead of the random-search files)")
    ap.add_argument("--skip-defaults", action="store_true", help="do not start from the shipped defaults")
    ap.add_argument("--out", type=Path, default=Path("results/calibration_grad.json"))
    ap.add_argument("--quick", action="store_true", help="the defaults only, 3 steps, 20 s runs (also MPAJAX_QUICK=1)")
    a = ap.parse_args(argv)
    a.quick = a.quick or os.environ.get("MPAJAX_QUICK", "0") not in ("", "0")
    if a.steps < 0 or a.starts < 0:
        ap.error("--steps and --starts must be >= 0")
    if a.sources is None and a.wide:
        a.sources = []
    if a.sources is None:
        import glob

        a.sources = sorted(glob.glob("results/cal_pm*.npz"))
    return a


def main(argv=None) -> int:
    a = parse(argv)
    from calibrate_maps import defaults_set

    starts = [] if a.skip_defaults and not a.quick else [defaults_set() | {"source": "defaults"}]
    if not a.quick and a.sources:
        starts += start_sets(a.sources, a.starts)
    if not a.quick and a.wide:
        from calibrate_maps import wide_sets

        starts += wide_sets(a.wide, a.starts)
    if not a.quick:
        from calibrate import params_file_set

        starts += [params_file_set(f) | {"source": Path(f).stem} for f in a.params]
    kw = {"t_final": 20.0, "window": (15.0, 20.0)} if a.quick else {}
    steps = min(a.steps, 3) if a.quick else a.steps
    residuals, loss = make_loss(**kw)
    done = json.loads(a.out.read_text()) if a.out.exists() else {"runs": []}
    have = {r["start"]["source"] for r in done["runs"]}
    names = list(ranges())
    for s in starts:
        if s["source"] in have:  # resumable: one finished start per entry of the output
            print(f"calibrate_grad: {s['source']} done before, skipped", file=sys.stderr)
            continue
        print(f"calibrate_grad: start {s['source']}: " + ", ".join(f"{k}={s[k]:.4g}" for k in names),
              file=sys.stderr)
        t0 = time.time()
        z0 = from_values(s)
        r0 = {k: float(v) for k, v in residuals(jnp.asarray(z0)).items()}
        (val, z), hist = minimise(loss, z0, steps, log=lambda m: print(m, file=sys.stderr, flush=True))
        v = {k: float(x) for k, x in to_values(jnp.asarray(z)).items()}
        r1 = {k: float(x) for k, x in residuals(jnp.asarray(z)).items()}
        done["runs"].append({"start": s, "end": v | {"source": f"grad[{s['source']}]"}, "loss_start": hist[0],
                             "loss_end": val, "history": hist, "residuals_start": r0, "residuals_end": r1,
                             "seconds": time.time() - t0})
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(done, indent=1))
        print(f"  loss {hist[0]:.4g} -> {val:.4g}; " + ", ".join(f"{k}={v[k]:.4g}" for k in names), file=sys.stderr)
        print("  residuals: " + ", ".join(f"{k} {r0[k]:.2f}->{r1[k]:.2f}" for k in r0), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
