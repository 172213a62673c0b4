"""Fixed-step RK4 for sweep maps: many cells as the lanes of one compiled loop.

Integrates the closed loop of Eqs. 1-8 (``_dynamics.vector_field``, the same function ``simulate``
integrates). The adaptive Tsit5 solve of ``simulate`` is the reference; maps do not need its per-cell
step control. Here every cell takes the same classic RK4 step h, the lanes of a batch run in lockstep
in a ``fori_loop`` (no lane waits for a slower one, no controller, nothing saved before the window),
and only the window's samples are kept (each the cubic Hermite interpolant of the step it falls in).
They go through the same ``_metrics.window_metrics`` / ``oscillator_metrics`` as the adaptive path,
so every metric (and every metric added there later) comes out of the same code.

The divergence event of ``simulate`` (``_simulate._diverging``: over the top, an MPA at its braid
length, a non-finite state) is checked at every step end, as diffrax checks a boolean event: a lane
that meets it is frozen there and its later samples hold inf, as ``simulate`` returns them.
The accuracy against the adaptive rtol 1e-8 path is pinned by tests/test_fixedstep.py; docs/sweep.md
gives the measured differences and speed.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import diffrax as dfx
import jax
import jax.numpy as jnp
import numpy as np

from ._dynamics import initial_state, vector_field
from ._results import SOLVER_RESULTS, divergence_code
from ._simulate import _classify, _diverging
from ._tension import linear_coefficients

if TYPE_CHECKING:
    from ._params import Params

__all__ = ["METHODS", "step_plan", "fixed_batch"]

METHODS = ("rk4",)
_EVENT = SOLVER_RESULTS.index("event_occurred")  # the stored result code (_results)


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


def _lane_axes(p):
    """vmap axes of a Params whose cell leaves carry the lane axis (0) and the rest are shared (None)."""
    return jax.tree.map(lambda x: 0 if jnp.ndim(x) else None, p)


def fixed_batch(cells: dict, base: Params, ts: np.ndarray, t_final: float, h: float, method: str = "rk4"):
    """Window samples of a batch of cells {leaf: (lanes,)} by fixed-step RK4, all lanes in one loop.

    Returns (ys (lanes, T, 4), t_end, divergence, result, num_steps (lanes,)): per lane, the outputs
    of ``_simulate._solve`` on the window grid ``ts``. The step is the largest <= h dividing t_final;
    a sample inside a step is the cubic Hermite interpolant of the step's ends and slopes (the slope
    at the end is the next step's first stage, so it costs nothing).
    The state is carried as (4, lanes), each component a contiguous vector of the lanes (a (lanes, 4)
    layout measured 2x slower per step)."""
    if method not in METHODS:
        raise ValueError(f"unknown fixed-step method {method!r}: allowed {', '.join(METHODS)}")
    ts = np.asarray(ts, dtype=float)
    step_s, n_steps, first, per_step = step_plan(ts, float(t_final), float(h))
    n_t = ts.size
    lanes = {np.shape(v)[0] for v in cells.values()}.pop()
    p = base.replace(**cells)  # leaves of the cells: (lanes,); vector_field broadcasts over them
    axes = _lane_axes(p)
    # S1..S4 once per lane, not at every evaluation (inside the loop they are not hoisted)
    coeffs = None
    if p.mpa.tension_model == "linear":
        coeffs = jax.vmap(lambda q: linear_coefficients(q.mpa), in_axes=(axes,))(p)
        coeffs = tuple(jnp.broadcast_to(c, (lanes,)) for c in coeffs)
    y0 = jax.vmap(lambda q: initial_state(q, jnp), in_axes=(axes,))(p)
    yT0 = jnp.broadcast_to(y0, (lanes, 4)).T
    hh = jnp.asarray(step_s, dtype=yT0.dtype)
    diverging = jax.vmap(_diverging, in_axes=(None, 1, axes))
    first_j = jnp.asarray(first)
    # sample times in steps (sample j lies at fraction pos[j] - i of step i); an entry for the spare slot
    pos = jnp.asarray(np.append(ts / step_s, 0.0))

    def f(yT):
        return vector_field(0.0, yT.T, p, coeffs).T

    def advance(y, k1, alive):
        k2 = f(y + (0.5 * hh) * k1)
        k3 = f(y + (0.5 * hh) * k2)
        k4 = f(y + hh * k3)
        y_new = y + (hh / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        f_new = f(y_new)  # the next step's k1, and the slope at this step's end
        return y_new, f_new, alive & ~diverging(0.0, y_new, p)

    def freeze(i, y, k1, alive, n_end, y_new, f_new, ok):  # a lane that left the domain stays where it did
        keep = alive[None]  # (1, lanes) against the (4, lanes) state
        return jnp.where(keep, y_new, y), jnp.where(keep, f_new, k1), ok, jnp.where(alive & ~ok, i + 1, n_end)

    def step(i, carry):  # before the window: nothing saved
        y, k1, alive, n_end = carry
        return freeze(i, *carry, *advance(y, k1, alive))

    def step_saving(i, carry):
        y, k1, alive, n_end, buf = carry
        y_new, f_new, ok = advance(y, k1, alive)
        j0 = first_j[i]
        count = first_j[i + 1] - j0
        for r in range(per_step):  # the step's samples (after the window: the spare slot)
            j = jnp.where(r < count, j0 + r, n_t)
            s = jax.lax.dynamic_index_in_dim(pos, j, keepdims=False) - i.astype(hh.dtype)
            val = jnp.where(ok[None], _hermite(y, k1, y_new, f_new, s, hh), jnp.inf)
            buf = jax.lax.dynamic_update_index_in_dim(buf, val, j, 0)
        return (*freeze(i, y, k1, alive, n_end, y_new, f_new, ok), buf)

    # Two loops (before the window, then to t_final saving the samples): the saving costs nothing in
    # the first 7/8 of a Fig. 6 cell, for a second copy of the step to compile (~1 s).
    holds = np.nonzero(np.diff(first) > 0)[0]
    i_w = int(holds[0]) if holds.size else n_steps
    carry = (yT0, f(yT0), jnp.ones(lanes, bool), jnp.full(lanes, n_steps, jnp.int32))
    carry = jax.lax.fori_loop(0, i_w, step, carry)
    buf = jnp.zeros((n_t + 1, 4, lanes), yT0.dtype)
    yT_end, _, alive, num_steps, buf = jax.lax.fori_loop(i_w, n_steps, step_saving, (*carry, buf))
    # samples at t_final itself (the end of the last step)
    for j in range(int(first[-1]), n_t):
        buf = buf.at[j].set(jnp.where(alive[None], yT_end, jnp.inf))
    ys = jnp.moveaxis(buf[:n_t], 2, 0)  # (lanes, T, 4)
    t_end = jnp.where(alive, jnp.asarray(float(t_final)), num_steps.astype(hh.dtype) * hh)
    result = jnp.where(alive, 0, _EVENT)
    # the cause from the frozen state, as simulate's _classify reads it after the event
    div = jax.vmap(lambda y, q: divergence_code(_classify(y, dfx.RESULTS.successful, q)),
                   in_axes=(0, axes))(yT_end.T, p)
    return ys, t_end, div, result, num_steps
