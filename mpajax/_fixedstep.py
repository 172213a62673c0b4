"""Fixed-step RK4 for sweep maps: many cells as the lanes of one compiled loop.

Integrates the closed loop of Eqs. 1-8 (``_dynamics.rates``: the layer-1 functions ``vector_field`` and so
``simulate`` evaluate, here in the array namespace ``_vecmath.namespace``, whose float64 sin/cos the CPU
vectorises). The adaptive Tsit5 solve of ``simulate`` is the reference; maps do not need its per-cell step
control. Every cell takes the same classic RK4 step h (the largest step <= h dividing t_final); the lanes of a
batch run in lockstep in a ``fori_loop``, nothing is saved before the metric window, and each window sample is
the cubic Hermite interpolant of the step it falls in (the slope at a step's end is the next step's first
stage, so it costs nothing).

The state is four (lanes,) vectors, never transposed. On the CPU each evaluation's sin/cos and its slope are
computed once: XLA's CPU backend copies an elementwise producer into every fusion that reads it (a
polynomial sin into each of its consumers; ``optimization_barrier`` does not stop it there), but the results
of a ``lax.cond`` are buffers. So the slope of each stage is the result of a conditional (``_once``), and so
are the sin/cos inside it (``_vecmath``); elsewhere (GPU) plain calls.

The divergence event of ``simulate`` (``_domain.diverging``: over the top, an MPA at its braid length, a
non-finite state) is checked at every step end, as diffrax checks a boolean event: a lane that meets it is
frozen there and its later samples hold inf, as ``simulate`` returns them.

Three drivers share the step: ``fixed_batch`` (the window samples, as ``simulate`` would return them),
``fixed_metrics`` (the per-cell metrics, the window reduced by running sums as it is made:
``_metrics.window_sums_*``) and ``run_cells`` (the sweep's: cells stream through a pool of lanes; a cell that
settled at an equilibrium or diverged before the window leaves it early and a waiting cell takes its lane;
cells that reach the window start are run to t_final in full window batches). docs/sweep.md gives the
accuracy against the adaptive path and the speed.
"""

from __future__ import annotations

import itertools
import time
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

from . import _vecmath
from ._domain import diverging as _diverging
from ._domain import exit_cause, exits, traced
from ._dynamics import initial_state, rates
from ._limits import LANE_ALIGN
from ._metrics import window_sums_finish, window_sums_init, window_sums_update
from ._results import SOLVER_RESULTS, divergence_code
from ._tension import linear_coefficients

if TYPE_CHECKING:
    from ._params import Params

__all__ = ["METHODS", "step_plan", "fixed_batch", "fixed_metrics", "run_cells", "pool_rate", "SETTLE"]

METHODS = ("rk4",)
_EVENT = SOLVER_RESULTS.index("event_occurred")  # the stored result code (_results)
# Lanes of every compiled batch are a multiple of _limits.LANE_ALIGN, so that every lane runs through the same
# vector code (with a scalar remainder loop, a cell's last bits depended on its lane).
UNROLLED = True  # the pool's step: its four stages written out (11 % faster than as a loop; the window loops)


def step_plan(ts: np.ndarray, t_final: float, h: float) -> tuple[float, int, np.ndarray, int]:
    """The fixed steps and where the window samples fall in them.

    Returns (step, n_steps, first, per_step): ``step`` = t_final / n_steps, the largest step <= h that
    divides t_final; ``first[i]`` the first sample at or after step i's start (i = 0 .. n_steps), so step
    i holds the samples first[i] .. first[i + 1] - 1; ``per_step`` the most samples one step holds."""
    if not (np.isfinite(h) and h > 0):
        raise ValueError(f"step {h!r} s must be a finite number > 0")
    n_steps = int(np.ceil(t_final / h - 1e-9))
    step = t_final / n_steps
    t_steps = np.arange(n_steps + 1) * step
    # a sample within 1e-9 steps of a step start belongs to that step (s = 0: no interpolation)
    first = np.searchsorted(ts, t_steps - 1e-9 * step, side="left").astype(np.int32)
    per_step = int(np.max(np.diff(first), initial=0))
    return step, n_steps, first, max(per_step, 1)


def _hermite(y0, f0, y1, f1, s, h):
    """Cubic Hermite interpolant on one step at fraction s (exact at s = 0): O(h^4), as RK4 itself."""
    s2, s3 = s * s, s * s * s
    return ((2 * s3 - 3 * s2 + 1) * y0 + (s3 - 2 * s2 + s) * h * f0 + (3 * s2 - 2 * s3) * y1
            + (s3 - s2) * h * f1)


def _coefficients(p):
    """S1..S4 of the linear tension once per lane (inside the loop they would not be hoisted), or None."""
    if p.mpa.tension_model != "linear":
        return None
    axes = jax.tree.map(lambda x: 0 if jnp.ndim(x) else None, p.mpa)
    if all(a is None for a in jax.tree.leaves(axes, is_leaf=lambda x: x is None)):
        return linear_coefficients(p.mpa)
    return jax.vmap(linear_coefficients, in_axes=(axes,))(p.mpa)


class _Loop:
    """The closed loop on lanes: ``p`` with the cells' leaves (lanes,) and the shared ones scalar. A plain holder
    of the traced values the step closes over (built inside the compiled function, never stored)."""

    def __init__(self, cells, base, h, cpu=None):
        self.cpu = jax.default_backend() == "cpu" if cpu is None else bool(cpu)  # on the CPU: the trig polynomials
        self.p = base.replace(**cells)
        self.coeffs = _coefficients(self.p)
        if isinstance(h, jax.Array):  # the pool's: (h, h / 2, h / 6), arguments of its program (see step_fractions)
            self.step_s = None
            self.h, self.half_h, self.sixth_h = h[0], h[1], h[2]
        else:  # a float (fixed_batch, fixed_metrics): constants of their program
            self.step_s = float(h)
            self.h = jnp.asarray(self.step_s, dtype=float)
            self.half_h, self.sixth_h = 0.5 * self.h, self.h / 6.0

    def rates(self, y, extra=None, p=None, coeffs=None):
        """The slope (theta', theta'', (phi1', phi2')) at y = (theta, theta', (phi1, phi2)), and the namespace
        whose trig it used (``extra``: one more array whose sin and cos it computes with them)."""
        p, coeffs = (self.p, self.coeffs) if p is None else (p, coeffs)
        theta, theta_dot, phi = y
        phi1, phi2 = phi[0], phi[1]  # the very arrays Lanes knows (an index makes a new one each time)
        xp = _vecmath.Lanes(theta, phi1, phi2, extra=extra, cpu=self.cpu)
        r = rates(theta, theta_dot, phi1, phi2, p, coeffs, xp)
        return (r[0], r[1], jnp.stack([r[2], r[3]])), xp

    def slope_and_exit(self, pred, y):
        """The slope at y and the divergence event of ``simulate`` there (one evaluation of the trig)."""
        def f(y):
            k, xp = self.rates(y)
            return k, _diverging(0.0, (y[0], y[1], y[2][0], y[2][1]), self.p, xp)  # y[0]: its sin is known

        def zeros(y):
            return tuple(jnp.zeros_like(a) for a in y), jnp.zeros(y[0].shape, bool)

        return _vecmath.once(f, pred, tuple(y), zeros=zeros, cpu=self.cpu)

    def step(self, y, k1, pred, fresh, sampling=None):
        """One classic RK4 step from y: the new state, its slope (the next step's k1), the event flag there, the
        slope at y used, and the sink's state. ``k1``: the slope at y, except in ``fresh`` lanes (just started),
        where it is computed first; ``pred``: some lane needs the step (False: the work is skipped).

        The evaluations are the iterations of one loop, so that the vector field is compiled once: the fresh
        lanes' k1 at y; k2, k3, k4 at y + a k; the slope at the new state y + h/6 (k1 + 2 k2 + 2 k3 + k4) (summed
        in that order); then, with ``sampling`` = (s, present, alive, sink, acc), the step's window samples: slot
        r the Hermite interpolant at fraction s[r] of the step, its slope handed to ``sink(acc, r, sample, slope,
        valid, present_r)`` (a spare slot, present False, is skipped)."""
        h = self.h
        any_fresh = jnp.any(fresh)
        if sampling is None and UNROLLED:
            def axpy(c, x):
                return tuple(yi + c * xi for xi, yi in zip(x, y, strict=True))

            k1 = _where(fresh, self.slope_and_exit(any_fresh, y)[0], k1)
            k2 = self.slope_and_exit(pred, axpy(self.half_h, k1))[0]
            k3 = self.slope_and_exit(pred, axpy(self.half_h, k2))[0]
            k4 = self.slope_and_exit(pred, axpy(h, k3))[0]
            y_new = tuple(yi + self.sixth_h * (a + 2.0 * b + 2.0 * c + d) for yi, a, b, c, d in zip(y, k1, k2, k3, k4,
                                                                                                   strict=True))
            f_new, out = self.slope_and_exit(pred, y_new)
            return y_new, f_new, out, k1, ()
        a = jnp.stack([0.0 * h, self.half_h, self.half_h, h, self.sixth_h])
        weight = jnp.asarray([1.0, 2.0, 2.0, 1.0, 0.0])
        s, present, alive, sink, acc = sampling if sampling is not None else (None, None, None, None, ())
        R = 0 if s is None else s.shape[0]

        def iteration(m, c):
            k, total, k1, y_new, f_new, out, acc = c
            stage = m < 5
            ms = jnp.minimum(m, 4)
            v = _where(ms == 4, total, k)
            x = _where(m == 0, y, tuple(yi + a[ms] * vi for yi, vi in zip(y, v, strict=True)))
            want = jnp.where(m == 0, any_fresh, pred)
            if R:  # a window sample: the interpolant of this step (y_new, f_new are known by now)
                r = jnp.clip(m - 5, 0, R - 1)
                x = _where(stage, x, tuple(_hermite(*q, s[r], h) for q in zip(y, k1, y_new, f_new, strict=True)))
                ok = alive & ~out
                here = present[r] & ~stage
                want = jnp.where(stage, want, here & jnp.any(ok))
            kk, out_m = self.slope_and_exit(want, x)
            if R:
                # only a sample iteration adds to the sink (a stage's would add nothing, at the cost of one)
                acc = jax.lax.cond(here, lambda a: sink(a, r, x, kk, ok & here, here), lambda a: a, acc)
            k1 = _where((m == 0) & fresh, kk, k1)
            total = _where(stage, _where(m == 0, k1, tuple(t + weight[ms] * ki for t, ki in zip(total, kk,
                                                                                              strict=True))), total)
            k = _where(stage, _where(m == 0, k1, kk), k)
            last = m == 4
            return k, total, k1, _where(last, x, y_new), _where(last, kk, f_new), jnp.where(last, out_m, out), acc

        none = jnp.zeros(y[0].shape, bool)
        _, _, k1, y_new, f_new, out, acc = jax.lax.fori_loop(jnp.where(any_fresh, 0, 1), 5 + R, iteration,
                                                             (k1, k1, k1, y, k1, none, acc))
        return y_new, f_new, out, k1, acc


def _where(mask, a, b):
    """Per component of states or slopes (theta, theta', (phi1, phi2)): the pair gets the mask on each side."""
    return tuple(jnp.where(jnp.broadcast_to(mask, jnp.shape(x)), x, y) for x, y in zip(a, b, strict=True))


def _rows(y):
    """A state (theta, theta', (phi1, phi2)) as its four rows."""
    return y[0], y[1], y[2][0], y[2][1]


def _state(rows):
    """Four rows (a (4, ...) array or sequence) as a state: the phases as one pair, so that every operation on
    them is one expression for both sides (written per side, a compiler may round the two differently, and the
    mirror-symmetric phi = 0 solution of claim C5 must stay bitwise symmetric)."""
    return rows[0], rows[1], jnp.stack([rows[2], rows[3]])


def _join(y):
    return jnp.stack(_rows(y))


def _plan(ts, t_final, h):
    ts = np.asarray(ts, dtype=float)
    step_s, n_steps, first, per_step = step_plan(ts, float(t_final), float(h))
    holds = np.nonzero(np.diff(first) > 0)[0]
    i_w = int(holds[0]) if holds.size else n_steps  # the first step that holds a sample
    return ts, step_s, n_steps, first, per_step, i_w


def _pre_window(loop, y, k1, fresh, alive, count, n_end, n, i_w):
    """Up to ``n`` steps of every lane that is alive and short of step ``i_w`` (``count``: the steps each lane
    has taken), nothing saved; a lane that meets the event is frozen there, one that reaches i_w waits."""

    def body(_, c):
        y, k1, fresh, alive, count, n_end = c
        active = alive & (count < i_w)
        y_new, f_new, out, k1, _ = loop.step(y, k1, jnp.any(active), fresh)
        ok = ~out
        n_end = jnp.where(active & ~ok, count + 1, n_end)
        return (_where(active, y_new, y), _where(active, f_new, k1), fresh & ~active, jnp.where(active, ok, alive),
                count + active.astype(count.dtype), n_end)

    return jax.lax.fori_loop(0, n, body, (y, k1, fresh, alive, count, n_end))


def window_plan(plan, pad: bool = False) -> dict:
    """The window loop's part of a ``_plan`` as arrays: ``first`` (step i holds samples first[i] .. first[i + 1]
    - 1), ``pos`` (sample j at fraction pos[j] - i of step i; entry n_t, a step's spare slot, 0), ``tj`` (the
    sample times; entry n_t NaN), the loop bounds ``i_w`` and ``n_steps``, ``n_t`` and ``h`` (``step_fractions``).
    With ``pad`` the arrays are padded to powers of two, so that the window program of plans of nearby sizes is
    one program."""
    ts, step_s, n_steps, first, _, i_w = plan
    ts = np.asarray(ts, float)
    n_t = ts.size
    size = (lambda k: 1 << (k - 1).bit_length()) if pad else (lambda k: k)
    f = np.full(size(n_steps + 1), first[-1], np.int32)
    f[:n_steps + 1] = first
    pos, tj = np.zeros(size(n_t + 1)), np.full(size(n_t + 1), np.nan)
    pos[:n_t], tj[:n_t] = ts / step_s, ts
    return {"first": f, "pos": pos, "tj": tj, "i_w": np.int32(i_w), "n_steps": np.int32(n_steps),
            "n_t": np.int32(n_t), "h": step_fractions(step_s)}


def _saving(loop, y, k1, fresh, alive, n_end, wp, per_step, n_last, sink, acc):
    """Steps wp["i_w"] .. wp["n_steps"] - 1 (``window_plan``) in lockstep; each window sample handed to ``sink(acc,
    j, sample, slope, valid, present)`` in time order (j: its index in ts; present False for a step's spare slot),
    then the ``n_last`` samples at t_final itself. Returns (y, k1, alive, n_end, acc)."""
    first_j, pos, n_t = jnp.asarray(wp["first"]), jnp.asarray(wp["pos"]), jnp.asarray(wp["n_t"])
    h = loop.h
    slots = jnp.arange(per_step, dtype=first_j.dtype)

    def body(i, c):
        y, k1, fresh, alive, n_end, acc = c
        j0 = first_j[i]
        present = slots < first_j[i + 1] - j0
        j = jnp.where(present, j0 + slots, n_t)
        s = pos[j] - i.astype(h.dtype)

        def slot_sink(acc, r, sample, slope, valid, here):
            return sink(acc, j[r], sample, slope, valid, here)

        y_new, f_new, out, k1, acc = loop.step(y, k1, jnp.any(alive), fresh, (s, present, alive, slot_sink, acc))
        ok = alive & ~out
        n_end = jnp.where(alive & ~ok, i + 1, n_end)
        return _where(alive, y_new, y), _where(alive, f_new, k1), fresh & ~alive, ok, n_end, acc

    y, k1, fresh, alive, n_end, acc = jax.lax.fori_loop(jnp.asarray(wp["i_w"]), jnp.asarray(wp["n_steps"]), body,
                                                        (y, k1, fresh, alive, n_end, acc))
    last = first_j[jnp.asarray(wp["n_steps"])]
    for r in range(n_last):  # samples at t_final (the end of the last step), its slope k1
        acc = sink(acc, last + r, y, k1, alive, jnp.asarray(True))
    return y, k1, alive, n_end, acc


def _ends(loop, y, alive, n_end, t_final):
    """t_end, divergence code, result code, num_steps per lane, as ``_simulate._solve`` reports them."""
    h = loop.h
    t_end = jnp.where(alive, jnp.asarray(float(t_final)), n_end.astype(h.dtype) * h)
    result = jnp.where(alive, 0, _EVENT)
    axes = jax.tree.map(lambda x: 0 if jnp.ndim(x) else None, loop.p)
    # the cause from the frozen state, as simulate reads it after the event
    div = jax.vmap(lambda y, q: divergence_code(exit_cause(y, q)),
                   in_axes=(1, axes))(_join(y), loop.p)
    return t_end, div, result, n_end


def _start(loop, lanes):
    """The initial state of every lane (its slope is computed by the first step: fresh)."""
    y0 = initial_state(loop.p, jnp)
    y = _state([jnp.broadcast_to(y0[..., c], (lanes,)) for c in range(4)])
    return y, tuple(jnp.zeros_like(a) for a in y), jnp.ones(lanes, bool)


def _lanes_of(cells) -> int:
    return {np.shape(v)[0] for v in cells.values()}.pop()


def _lockstep(cells, base, ts, t_final, h):
    """Every lane from t = 0 to the window start in lockstep: (loop, plan, y, k1, fresh, alive, n_end)."""
    plan = _plan(ts, t_final, h)
    ts, step_s, n_steps, first, per_step, i_w = plan
    lanes = _lanes_of(cells)
    loop = _Loop(cells, base, step_s)
    y, k1, fresh = _start(loop, lanes)
    alive, n_end = jnp.ones(lanes, bool), jnp.full(lanes, n_steps, jnp.int32)
    y, k1, fresh, alive, _, n_end = _pre_window(loop, y, k1, fresh, alive, jnp.zeros(lanes, jnp.int32), n_end,
                                                i_w, i_w)
    return loop, plan, y, k1, fresh, alive, n_end


def fixed_batch(cells: dict, base: Params, ts: np.ndarray, t_final: float, h: float, method: str = "rk4"):
    """Window samples of a batch of cells {leaf: (lanes,)} by fixed-step RK4, all lanes in one loop.

    Returns (ys (lanes, T, 4), t_end, divergence, result, num_steps (lanes,)): per lane, the outputs
    of ``_simulate._solve`` on the window grid ``ts``. Traceable (call it inside jit)."""
    if method not in METHODS:
        raise ValueError(f"unknown fixed-step method {method!r}: allowed {', '.join(METHODS)}")
    loop, plan, y, k1, fresh, alive, n_end = _lockstep(cells, base, ts, t_final, h)
    ts, per_step = plan[0], plan[4]

    def sink(buf, j, sample, slope, valid, present):
        val = jnp.where(valid[None], _join(sample), jnp.inf)
        return jax.lax.dynamic_update_index_in_dim(buf, val, jnp.where(present, j, ts.size), 0)

    buf = jnp.zeros((ts.size + 1, 4, y[0].shape[0]), float)
    y, k1, alive, n_end, buf = _saving(loop, y, k1, fresh, alive, n_end, window_plan(plan), per_step,
                                       _last_samples(plan), sink, buf)
    ys = jnp.moveaxis(buf[:ts.size], 2, 0)  # (lanes, T, 4)
    return (ys, *_ends(loop, y, alive, n_end, t_final))


def _sums_sink(loop, tj):
    """Add one window sample to the running sums (``_metrics.window_sums_update``, a block of one); ``tj``: the
    sample times (``window_plan``)."""
    tj = jnp.asarray(tj)
    omega = loop.p.controller.omega

    def sink(acc, j, sample, slope, valid, present):
        th, _, ph = sample
        phi = ph[0] - ph[1]
        s, c = _vecmath.once(lambda x: _vecmath.sin_cos(x, x, cpu=loop.cpu), present & jnp.any(valid), phi,
                             zeros=lambda x: (jnp.zeros_like(x), jnp.zeros_like(x)), cpu=loop.cpu)  # circular mean
        w = slope[2]
        return window_sums_update(acc, tj[j][None], th[None], ph[0][None], ph[1][None], w[0][None], w[1][None],
                                  valid[None], present[None], omega, c[None], s[None])

    return sink


def _window_sums(loop, wp, per_step, n_last, y, k1, fresh):
    """From the window start to t_final (``window_plan`` ``wp``) with the running sums: (acc, y, alive, n_end) per
    lane."""
    lanes = y[0].shape[0]
    alive, n_end = jnp.ones(lanes, bool), jnp.full(lanes, wp["n_steps"], jnp.int32)
    y, _, alive, n_end, acc = _saving(loop, y, k1, fresh, alive, n_end, wp, per_step, n_last,
                                      _sums_sink(loop, wp["tj"]), window_sums_init((lanes,)))
    return acc, y, alive, n_end


def _last_samples(plan) -> int:
    """How many window samples lie at t_final itself (after the last step's start)."""
    ts, _, _, first, _, _ = plan
    return int(np.asarray(ts).size - int(first[-1]))


def fixed_metrics(cells: dict, base, ts: np.ndarray, t_final: float, h: float) -> dict:
    """Every per-cell output of the sweep (``_sweep.METRIC_KEYS``) of a batch of cells {leaf: (lanes,)} in one
    lockstep loop, the window reduced by running sums. Traceable; what ``fixed_batch`` + the window metrics
    give, to rounding."""
    loop, plan, y, k1, fresh, alive0, n_end0 = _lockstep(cells, base, ts, t_final, h)
    acc, y_w, alive_w, n_end_w = _window_sums(loop, window_plan(plan), plan[4], _last_samples(plan), y, k1, fresh)
    out = window_sums_finish(acc)
    # a lane that diverged before the window keeps its state, step count and cause from there
    y = _where(alive0, y_w, y)
    alive, n_end = alive0 & alive_w, jnp.where(alive0, n_end_w, n_end0)
    t_end, div, result, n_end = _ends(loop, y, alive, n_end, t_final)
    return out | {"t_end": t_end, "divergence": div, "result": result, "num_steps": n_end}


# -- the sweep's driver: a pool of lanes with compaction ----------------------------------------------------------

# A lane counts as settled at an equilibrium when, at the end of a call of the pool, every component of its slope
# is below ``slope`` (rad/s, rad/s^2) and its state moved less than ``floor`` (rad, rad/s) over the call, or less
# than ``move`` and at most half of what it moved over the call before (still contracting). It then leaves the
# pool with the metrics of a window that holds its state (docs/sweep.md, "Compaction").
SETTLE = {"slope": 1e-9, "move": 1e-11, "floor": 1e-13}
# Steps of the pool between two looks at its lanes: fewer calls mean less host work that the devices wait for,
# longer ones more of a finishing lane's last call wasted (half of it on average; docs/sweep.md, "Compaction").
STEPS_PER_CALL = 400

_PROGRAMS: dict = {}
_POOLS: dict = {}


def step_fractions(h: float) -> np.ndarray:
    """(h, h / 2, h / 6) of RK4's stages, rounded on the host: the values a compiler folds from a constant h (at
    run time it may divide by 6 as a multiply by 1/6, which rounds differently)."""
    return np.array([h, 0.5 * h, h / 6.0])


def _pool_program(cpu):
    """The pool's compiled function: ``n`` steps of h s each (``h``: ``step_fractions``), a lane stopping at step
    ``i_w`` (the window start). The step and i_w are its arguments, so maps of any duration, window and step
    share one compile per lane count and parameter structure."""
    if cpu not in _POOLS:
        def pool(st, cells, base, n, h, i_w):
            loop = _Loop(cells, base, h, cpu)
            y, k1, fresh, alive, count, n_end = _pre_window(loop, _state(st["y"]), _state(st["k1"]), st["fresh"],
                                                            st["alive"], st["count"], st["n_end"], n, i_w)
            y = _join(y)
            return {"y": y, "k1": _join(k1), "fresh": fresh, "alive": alive, "count": count, "n_end": n_end,
                    "moved": jnp.max(jnp.abs(y - st["y"]), axis=0)}

        _POOLS[cpu] = jax.jit(pool)
    return _POOLS[cpu]


_SPREAD: dict = {}


def _sharded(fn, devices, lanes_args, out_ndims):
    """``fn`` (a one-device program on (..., lanes) arrays) on every one of ``devices`` at once, compiled once for
    them all: a jitted ``shard_map`` over the lanes' (last) axis of the arguments flagged in ``lanes_args`` (the
    others replicated) and of its outputs (``out_ndims``: their ranks, as a pytree), so each device runs the
    single-device program on its block of lanes and every lane computes what it computes on one device. It
    takes and returns flat (..., devices x lanes) arrays, device i holding lanes i L .. (i + 1) L - 1; one compile
    per argument structure."""
    from jax.sharding import Mesh, NamedSharding
    from jax.sharding import PartitionSpec as P

    mesh = Mesh(np.asarray(devices), ("lanes",))
    compiled: dict = {}

    def lanes_last(ndim):
        return P(*([None] * (ndim - 1)), "lanes")

    out_specs = jax.tree.map(lanes_last, out_ndims)

    def call(*args):
        leaves, tree = jax.tree.flatten(args)
        key = tree, tuple(np.ndim(x) for x in leaves)
        if key not in compiled:
            in_specs = tuple(jax.tree.map(lambda x, lanes=lanes: lanes_last(np.ndim(x)) if lanes else P(), a)
                             for a, lanes in zip(args, lanes_args, strict=True))
            program = jax.shard_map(fn, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_vma=False)
            compiled[key] = jax.jit(program, in_shardings=jax.tree.map(lambda q: NamedSharding(mesh, q), in_specs,
                                                                       is_leaf=lambda q: isinstance(q, P)))
        return compiled[key](*args)

    return call


def _spread(ts, t_final, h, cpu, devices):
    """The pool's and the window's programs of ``_programs`` on every one of ``devices`` at once (``_sharded``)
    instead of compiled once per device. They take and return flat (..., lanes) host arrays."""
    plan, _, _ = _programs(ts, t_final, h, cpu)
    key = (np.asarray(ts, float).tobytes(), float(t_final), float(h), bool(cpu), tuple(d.id for d in devices))
    if key not in _SPREAD:
        if len(_SPREAD) > 8:
            _SPREAD.clear()
        pool = _sharded(_pool_program(bool(cpu)).__wrapped__, devices, (True, True, False, False, False, False),
                        {"y": 2, "k1": 2, "fresh": 1, "alive": 1, "count": 1, "n_end": 1, "moved": 1})
        raw_window = _window_program(plan[4], _last_samples(plan), bool(cpu)).__wrapped__
        acc = jax.tree.map(np.ndim, window_sums_init((1,), np))
        window = _sharded(raw_window, devices, (True, True, True, True, False, False), (acc, 2, 1, 1))
        _SPREAD[key] = _plan_bound(plan, pool, window)
    return (plan, *_SPREAD[key])


def _plan_bound(plan, pool, window):
    """``pool(st, cells, base, n)`` and ``window(y, k1, fresh, cells, base, steps=True)``: the shared programs
    (one device's or ``_sharded``) with the plan's step, window start and padded window plan as their arguments
    (``steps`` False: the plan that takes no step, ``_idle_plan``)."""
    h_arg, i_w_arg, wp = step_fractions(plan[1]), np.int32(plan[5]), window_plan(plan, pad=True)
    idle = _idle_plan(wp)

    def pool_call(st, cells, base, n):
        return pool(st, cells, base, n, h_arg, i_w_arg)

    def window_call(y, k1, fresh, cells, base, steps=True):
        return window(y, k1, fresh, cells, base, wp if steps else idle)

    return pool_call, window_call


def _idle_plan(wp: dict) -> dict:
    """A window plan of the same arrays whose loop takes no step (first step = last): a call with it compiles the
    window program and computes almost nothing."""
    return wp | {"i_w": wp["n_steps"]}


def _bound(ts, t_final, h, base, devices):
    """The pool's and the window's programs of one step plan on ``devices`` (a list; [None]: the default device)
    with ``base`` bound: (plan, pool(st, cells, n), window(y, k1, fresh, cells, steps=True), key). Several devices
    run each call at once (``_spread``), one device takes its arrays there; ``key`` names the programs and their
    argument structure for ``_warm_window``."""
    cpu = (devices[0].platform if devices[0] is not None else jax.default_backend()) == "cpu"
    d = devices[0]
    if len(devices) > 1:
        plan, pool, window = _spread(ts, t_final, h, cpu, devices)
        bt = traced(base)
        put = lambda a: a  # noqa: E731 - the sharded programs place their arguments
    else:
        plan, pool, window = _programs(ts, t_final, h, cpu)
        bt = traced(base) if d is None else jax.device_put(traced(base), d)
        put = (lambda a: a) if d is None else (lambda a: jax.device_put(a, d))
    key = (np.asarray(ts, float).tobytes(), float(t_final), float(h), cpu,
           tuple(getattr(x, "id", None) for x in devices), jax.tree.structure(bt))

    def pool_call(st, cells, n):
        return pool(*put((st, cells)), bt, n)

    def window_call(y, k1, fresh, cells, steps=True):
        return window(*put((y, k1, fresh, cells)), bt, steps)

    return plan, pool_call, window_call, key


_WARM: dict = {}


def _warm_window(key, window, y, cells):
    """The window program for lanes like ``y`` (4, L) and ``cells`` {leaf: (L,)}, compiled in a background thread
    by a call that takes no step (``_idle_plan``), once per program and argument structure: a future. The sweep's
    time calibration starts it beside its own compile of the pool, so that the two compile on both cores."""
    from concurrent.futures import ThreadPoolExecutor

    full = (key, y.shape, tuple(sorted(cells)))
    old = _WARM.get(full)
    if old is not None and old.done() and old.exception() is not None:  # a failed compile is tried again
        del _WARM[full]
    if full not in _WARM:
        if len(_WARM) > 8:
            _WARM.clear()
        # copies: the caller's arrays may change while the thread hands them to the program
        args = (np.array(y, float), np.zeros(y.shape), np.ones(y.shape[1], bool),
                {k: np.array(v, float) for k, v in cells.items()})
        compiling = ThreadPoolExecutor(max_workers=1)
        _WARM[full] = compiling.submit(lambda: jax.block_until_ready(window(*args, steps=False)))
        compiling.shutdown(wait=False)
    return _WARM[full]


def _programs(ts, t_final, h, cpu):
    """The pool's and the window's compiled functions for one step plan (jit caches them per shape); ``cpu``: they
    run on the CPU (the trig polynomials, the slopes as conditional results) or not (native sin/cos)."""
    key = (np.asarray(ts, float).tobytes(), float(t_final), float(h), bool(cpu))
    if key not in _PROGRAMS:
        if len(_PROGRAMS) > 8:
            _PROGRAMS.clear()
        plan = _plan(ts, t_final, h)
        _PROGRAMS[key] = plan, *_plan_bound(plan, _pool_program(bool(cpu)),
                                            _window_program(plan[4], _last_samples(plan), bool(cpu)))
    return _PROGRAMS[key]


_WINDOWS: dict = {}


def _window_program(per_step: int, n_last: int, cpu: bool):
    """The window's compiled function: full batches from the window start to t_final with the running sums. The
    plan (``window_plan``, padded) is its argument: plans of nearby sizes with the same samples per step share it."""
    key = (int(per_step), int(n_last), bool(cpu))
    if key not in _WINDOWS:
        def window(y, k1, fresh, cells, base, wp):
            loop = _Loop(cells, base, wp["h"], cpu)
            acc, y, alive, n_end = _window_sums(loop, wp, per_step, n_last, _state(y), _state(k1), fresh)
            return acc, _join(y), alive, n_end

        _WINDOWS[key] = jax.jit(window)
    return _WINDOWS[key]


def _host_outputs(params, y, alive, n_end, metrics, t_final, step_s):
    """Every per-cell output (as ``fixed_metrics``) from finished lanes' metrics and end states, in NumPy;
    ``params``: the lanes' parameters (leaves of shape (lanes,) or scalars)."""
    from ._results import DIVERGENCE_CAUSES

    over, stretched, nonfinite = exits(y, params, np)
    div = np.select([nonfinite, over, stretched], [DIVERGENCE_CAUSES.index(c) for c in
                                                   ("non_finite", "over_the_top", "overstretched")], 0)
    div = np.where(alive, 0, div)
    return metrics | {"t_end": np.where(alive, float(t_final), n_end * step_s), "divergence": div,
                      "result": np.where(alive, 0, _EVENT), "num_steps": n_end}


def _constant_window(y, k1, omega, t0):
    """The window metrics of lanes that rest at y (slope k1 there): a window whose every sample is y."""
    acc = window_sums_init(y.shape[1:], np)
    one = lambda a: a[None]  # noqa: E731 - a block of one sample
    phi = y[2] - y[3]
    acc = window_sums_update(acc, np.asarray([t0]), one(y[0]), one(y[2]), one(y[3]), one(k1[2]), one(k1[3]),
                             np.ones((1, y.shape[1]), bool), np.ones(1, bool), omega, one(np.cos(phi)),
                             one(np.sin(phi)), np)
    return window_sums_finish(acc, np)


class _Pool:
    """The lanes of the pool (over all devices): their state (NumPy, between calls), which cell each holds (-1:
    none) and its parameters; the host refills, reads and finishes them between the compiled calls."""

    def __init__(self, lanes, n_steps, i_w, leaves):
        L = lanes
        self.st = {"y": np.zeros((4, L)), "k1": np.zeros((4, L)), "fresh": np.zeros(L, bool),
                   "alive": np.zeros(L, bool), "count": np.full(L, i_w, np.int32),
                   "n_end": np.full(L, n_steps, np.int32)}
        self.moved_before = np.full(L, np.inf)
        self.cell = np.full(L, -1)
        self.params = {k: np.full(L, v) for k, v in leaves.items()}


def run_cells(cells: dict, base, ts, t_final: float, h: float, on_done, *, lanes: int, devices=None,
              compact: bool = True, steps_per_call: int = STEPS_PER_CALL, stats: dict | None = None,
              order=None) -> None:
    """Every per-cell output of ``fixed_metrics`` for the flat cells {leaf: (n,)} (NumPy), by a pool of ``lanes``
    lanes (a multiple of LANE_ALIGN) on each of ``devices`` (default: the default device): each cell's outputs
    are handed to ``on_done(index, outputs)`` (arrays over the cells finished together) as soon as they are known.

    Each compiled call steps the pool's lanes ``steps_per_call`` steps, each lane from its own start: a lane
    that reaches the window start joins the window queue, a lane that diverged before it is finished there, and
    (with ``compact``) so is a lane that settled at an equilibrium (``SETTLE``); its lane takes the next waiting
    cell. The window queue runs in batches of ``lanes`` per device from the window start to t_final with the
    running sums. On several devices the pool's and the window's programs are compiled once for all of them
    (``_spread``) and each call runs on every device at once, ``lanes`` lanes each; the two programs compile in
    parallel threads. Every lane runs the same compiled code whatever its device, position and start, so a
    cell's outputs do not depend on the batching (tests/test_kernel.py). ``stats``: filled with counts (cells
    settled, diverged, calls, steps). ``order``: the indices of the cells to run, in the order they take a lane
    (default: all, in order); an iterator read as lanes free up, so processes that share one grid can draw from
    one counter."""
    from concurrent.futures import ThreadPoolExecutor

    if lanes % LANE_ALIGN:
        raise ValueError(f"lanes = {lanes} must be a multiple of {LANE_ALIGN}")
    devices = list(devices) if devices else [None]
    (ts, step_s, n_steps, first, per_step, i_w), pool, window, key = _bound(ts, t_final, h, base, devices)
    get = jax.device_get
    cells = {k: np.ascontiguousarray(v, dtype=float) for k, v in cells.items()}
    n = _lanes_of(cells)
    y0 = np.asarray(initial_state(base.replace(phi0=cells["phi0"]) if "phi0" in cells else base, np), float)
    y0 = np.broadcast_to(y0, (n, 4)).T  # (4, n)
    omega = np.broadcast_to(np.asarray(cells.get("omega", base.controller.omega), float), (n,))
    L = lanes * len(devices)  # a pool's lanes, and a window batch's, over all devices
    # On several devices two pools take turns: each call runs on every device, and while the host handles one
    # pool's call the devices run the other's (one pool would leave the devices idle then).
    pools = [_Pool(L, n_steps, i_w, {k: v[0] for k, v in cells.items()}) for _ in range(1 + (len(devices) > 1))]
    queue = iter(range(n)) if order is None else iter(order)
    wq: list[tuple[int, np.ndarray, np.ndarray, bool]] = []  # the window queue: (cell, y, k1, fresh)
    info = {"settled": 0, "diverged_early": 0, "pool_calls": 0, "window_batches": 0, "pool_lane_steps": 0,
            "pool_slot_steps": 0}
    n_call = min(steps_per_call, i_w)

    def window_inputs(batch):
        idx = np.array([b[0] for b in batch])
        pad = L - idx.size
        ys = np.stack([b[1] for b in batch] + [batch[0][1]] * pad, axis=1)
        ks = np.stack([b[2] for b in batch] + [batch[0][2]] * pad, axis=1)
        fresh = np.array([b[3] for b in batch] + [batch[0][3]] * pad)
        sub = {k: np.concatenate([v[idx], np.full(pad, v[idx[0]])]) for k, v in cells.items()}
        return idx, (ys, ks, fresh, sub)

    # compile both programs before the first call needs them, in parallel threads (XLA compiles without the GIL):
    # the window's while the pool runs (started earlier by the time calibration, if it ran)
    ready_window = _warm_window(key, window, window_inputs([(0, y0[:, 0], np.zeros(4), True)])[1][0], pools[0].params)
    compiling = ThreadPoolExecutor(max_workers=1)
    idle, idle_params = pools[0].st | {}, pools[0].params | {}
    ready_pool = compiling.submit(lambda: jax.block_until_ready(pool(idle, idle_params, np.int32(0))))
    compiling.shutdown(wait=False)

    def refill(P):
        free = np.nonzero(P.cell < 0)[0]
        c = np.fromiter(itertools.islice(queue, free.size), np.int64)  # drawn only as lanes free up (``order``)
        lane = free[:c.size]
        P.cell[lane] = c
        P.st["y"][:, lane], P.st["k1"][:, lane] = y0[:, c], 0.0
        P.st["fresh"][lane], P.st["alive"][lane], P.st["count"][lane], P.st["n_end"][lane] = True, True, 0, n_steps
        P.moved_before[lane] = np.inf
        for k, v in cells.items():
            P.params[k][lane] = v[c]

    # the cells' parameters validated once; a finished batch's are sliced from them (no check per batch)
    all_params = base.replace(**cells) if cells else base

    def finish(idx, y, alive, n_end, metrics):
        sub = jax.tree.map(lambda a: a[idx] if np.ndim(a) else a, all_params)
        on_done(idx, _host_outputs(sub, y, alive, n_end, metrics, t_final, step_s))

    def finish_window(idx, result):
        acc, y, alive, n_end = get(result)
        m = idx.size
        with np.errstate(all="ignore"):
            metrics = window_sums_finish({k: np.asarray(v)[..., :m] for k, v in acc.items()}, np)
            finish(idx, np.asarray(y)[:, :m], np.asarray(alive)[:m], np.asarray(n_end)[:m], metrics)
        info["window_batches"] += 1

    def after_call(P, out):
        count_before = P.st["count"].copy()
        if out is not None:
            P.st = {k: np.array(out[k]) for k in P.st}
            moved = np.asarray(out["moved"])
        else:  # the window starts at t = 0
            moved = np.full(L, np.inf)
        st, cell = P.st, P.cell
        used = cell >= 0
        info["pool_calls"] += 1
        info["pool_lane_steps"] += int((st["count"] - count_before)[used].sum())
        info["pool_slot_steps"] += L * n_call
        diverged = used & ~st["alive"]
        at_window = used & st["alive"] & (st["count"] >= i_w)
        settled = np.zeros(L, bool)
        if compact:
            slope = np.max(np.abs(st["k1"]), axis=0)
            settled = used & st["alive"] & ~st["fresh"] & (slope < SETTLE["slope"]) & (
                (moved < SETTLE["floor"]) | ((moved < SETTLE["move"]) & (moved <= 0.5 * P.moved_before)))
        P.moved_before = np.where(used, moved, np.inf)
        done = diverged | settled
        if done.any():
            lanes_done = np.nonzero(done)[0]
            idx = cell[lanes_done]
            y, k1, alive = st["y"][:, lanes_done], st["k1"][:, lanes_done], st["alive"][lanes_done]
            with np.errstate(all="ignore"):
                rest = _constant_window(y, k1, omega[idx], float(ts[0]))
                empty = window_sums_finish(window_sums_init(idx.shape, np), np)
                metrics = {k: np.where(alive, rest[k], empty[k]) for k in rest}
                finish(idx, y, alive, np.where(alive, n_steps, st["n_end"][lanes_done]), metrics)
            info["settled"] += int(settled.sum())
            info["diverged_early"] += int(diverged.sum())
        for lane in np.nonzero(at_window & ~settled)[0]:
            wq.append((int(cell[lane]), st["y"][:, lane].copy(), st["k1"][:, lane].copy(), bool(st["fresh"][lane])))
        cell[done | at_window] = -1
        st["alive"][cell < 0] = False
        refill(P)

    for P in pools:
        refill(P)
    ready_pool.result()

    def call(P):  # dispatched, not awaited: the devices run while the host works
        return pool(P.st, P.params, np.int32(n_call)) if n_call else None

    # a pool's next call goes out as soon as its last one is handled (the order of refills, and so every result,
    # does not depend on the timing)
    running = {i: call(P) for i, P in enumerate(pools) if (P.cell >= 0).any()}
    while running or wq:
        windows = []
        while len(wq) >= L or (wq and not running):
            batch, wq[:] = wq[:L], wq[L:]
            idx, args = window_inputs(batch)
            ready_window.result()
            windows.append((idx, window(*args)))
        for i in sorted(running):
            out = running.pop(i)
            after_call(pools[i], None if out is None else get(out))
            if (pools[i].cell >= 0).any():
                running[i] = call(pools[i])
        for idx, result in windows:
            finish_window(idx, result)
    if stats is not None:
        stats.update(info)


def pool_rate(cells: dict, base, ts, t_final: float, h: float, lanes: int, n_steps: int, device=None,
              devices=None):
    """How fast the pool program of a sweep runs here: (lane-steps per second and device of its second call, the
    first call's extra time, s) on ``lanes`` lanes per device (the sweep's pool) holding ``cells`` ({leaf: (k,)},
    NumPy; repeated to fill the lanes) over ``n_steps`` steps, on ``device`` or, all at once, on ``devices``. It is
    the program the sweep then runs (compiled once for both), and the sweep's window program starts compiling
    beside it (``_warm_window``)."""
    devices = list(devices) if devices and len(devices) > 1 else [device]
    (ts, _, n_all, _, _, i_w), pool, window, key = _bound(ts, t_final, h, base, devices)
    L = lanes * len(devices)
    k = _lanes_of(cells)
    pick = np.arange(L) % k
    lane_cells = {leaf: np.ascontiguousarray(np.asarray(v, dtype=float)[pick]) for leaf, v in cells.items()}
    y0 = np.asarray(initial_state(base.replace(phi0=lane_cells["phi0"]) if "phi0" in lane_cells else base, np))
    st = {"y": np.ascontiguousarray(np.broadcast_to(y0, (L, 4)).T), "k1": np.zeros((4, L)),
          "fresh": np.ones(L, bool), "alive": np.ones(L, bool), "count": np.zeros(L, np.int32),
          "n_end": np.full(L, n_all, np.int32)}
    _warm_window(key, window, st["y"], lane_cells)  # the sweep's window compiles beside this pool (both cores)
    args = (st, lane_cells)
    n = np.int32(min(int(n_steps), max(i_w, 1)))
    t0 = time.perf_counter()
    jax.block_until_ready(pool(*args, n))
    t1 = time.perf_counter()
    jax.block_until_ready(pool(*args, n))
    run_s = max(time.perf_counter() - t1, 1e-6)
    return lanes * int(n) / run_s, max(0.0, (t1 - t0) - run_s)
