"""One trajectory of the closed loop, integrated with diffrax and sampled on a time grid."""

from __future__ import annotations

from typing import TYPE_CHECKING

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._domain import diverging, exit_cause, traced
from ._dynamics import initial_state, signals, vector_field
from ._params import Params, host_params
from ._results import DIVERGENCE_CAUSES, Divergence, cause_name
from ._settings import SOLVERS, Settings, SettingsError

if TYPE_CHECKING:
    from typing import Any

    from jax.typing import ArrayLike

__all__ = ["Solution", "simulate", "solve", "DIVERGENCE_CAUSES", "Divergence", "make_solver", "traced"]


class Solution(eqx.Module):
    """A sampled trajectory on the grid ``t``; samples after a terminating event hold inf."""

    params: Params
    t: jax.Array  # (T,)
    y: jax.Array  # (T, 4): theta, theta_dot, phi1, phi2
    t_end: jax.Array  # time reached (t_final unless a divergence event stopped the solve)
    divergence: Divergence  # why the solve left the model's domain (Divergence.none if it did not)
    result: dfx.RESULTS
    num_steps: jax.Array

    @property
    def theta(self) -> jax.Array:
        return self.y[..., 0]

    @property
    def theta_dot(self) -> jax.Array:
        return self.y[..., 1]

    @property
    def phi1(self) -> jax.Array:
        return self.y[..., 2]

    @property
    def phi2(self) -> jax.Array:
        return self.y[..., 3]

    @property
    def phi(self) -> jax.Array:
        """Phase difference phi1 - phi2 (Eq. 8), unwrapped, rad."""
        return self.y[..., 2] - self.y[..., 3]

    @property
    def diverged(self) -> jax.Array:
        return self.divergence != Divergence.none

    @property
    def out_of_steps(self) -> jax.Array:
        """Whether the solve stopped at ``max_steps`` before t_final: not a divergence (rerun with more steps)."""
        return self.result == dfx.RESULTS.max_steps_reached

    @property
    def outcome(self) -> str:
        """How the solve ended (``_results.OUTCOMES``): "completed" (reached t_final), "diverged" (left the
        model's domain: ``cause`` says how) or "max_steps" (ran out of steps first)."""
        if bool(self.diverged):
            return "diverged"
        return "max_steps" if bool(self.out_of_steps) else "completed"

    @property
    def cause(self) -> str:
        """The divergence's name (``_results.DIVERGENCE_CAUSES``), e.g. "over_the_top"."""
        return cause_name(self.divergence)

    def signals(self) -> dict:
        """Pressures, lengths, contraction velocities and tensions on the sample grid: NumPy float64 arrays,
        computed on the host as the rig path computes them (``host_params``), since op by op in JAX every new run
        length would compile each operation again. Traced parameters (inside a transformation) compute in JAX."""
        try:
            host = host_params(self.params)
        except jax.errors.ConcretizationTypeError:
            return signals(self.y, self.params)
        with np.errstate(all="ignore"):  # the samples after a divergence are inf / NaN
            return signals(np.asarray(self.y), *host)


def _classify(y_end, result, params: Params) -> Divergence:
    """The cause read from the state where the solve stopped (``_domain.exit_cause``); a solver failure with the
    state still inside the domain is ``solver_failure``. Running out of ``max_steps`` is not a divergence:
    ``none`` (the solve's ``result`` says it)."""
    event = result == dfx.RESULTS.event_occurred
    failed = (result != dfx.RESULTS.successful) & ~event & (result != dfx.RESULTS.max_steps_reached)
    return exit_cause(y_end, params, failed)


def make_solver(name: str = "tsit5"):
    """The diffrax solver of a name in ``_settings.SOLVERS``."""
    solvers = dict(zip(SOLVERS, (dfx.Tsit5, dfx.Dopri5, dfx.Dopri8, dfx.Kvaerno5), strict=True))
    try:
        return solvers[name.lower()]()
    except KeyError:
        raise ValueError(f"unknown solver {name!r}: allowed {', '.join(solvers)}") from None


@eqx.filter_jit
def _solve(params: Params, y0, ts, t0, t1, solver, rtol, atol, dt0, max_steps):
    term = dfx.ODETerm(vector_field)
    sol = dfx.diffeqsolve(
        term, solver, t0=t0, t1=t1, dt0=dt0, y0=y0, args=params,
        saveat=dfx.SaveAt(ts=ts, t1=True),
        stepsize_controller=dfx.PIDController(rtol=rtol, atol=atol),
        event=dfx.Event(diverging), max_steps=max_steps, throw=False,
    )
    # diffrax compacts the output: after a terminating event the final state sits in the slot after
    # the last grid time reached, and every later slot is inf.
    k = jnp.sum(jnp.isfinite(sol.ts)) - 1
    t_end, y_end = sol.ts[k], sol.ys[k]
    on_grid = sol.ts[:-1] == ts
    ys = jnp.where(on_grid[:, None], sol.ys[:-1], jnp.inf)
    return ts, ys, t_end, _classify(y_end, sol.result, params), sol.result, sol.stats["num_steps"]


def solve(params: Params, y0: ArrayLike, ts: ArrayLike, t0: float, t1: float, settings: Settings):
    """The adaptive solve of Eqs. 1-8 from ``y0`` at ``t0`` to ``t1``, saving at ``ts``, with the solver options
    of ``settings`` (solver, rtol, atol, dt0, max_steps). The tolerances and dt0 are traced (a new tolerance
    runs the same compiled program); the solver and max_steps are static.
    Returns (ts, ys, t_end, divergence, result, num_steps); usable inside jit and vmap."""
    return _solve(params, y0, ts, t0, t1, make_solver(settings.solver), jnp.asarray(settings.rtol),
                  jnp.asarray(settings.atol), jnp.asarray(settings.dt0), settings.max_steps)


def simulate(params: Params, t_final: float | None = None, *, settings: Settings | None = None,
             ts: ArrayLike | None = None, y0: ArrayLike | None = None, **options: Any) -> Solution:
    """Integrate Eqs. 1-8 from the paper's initial state over [0, t_final] s.

    ``settings`` (a :class:`~mpajax.Settings`, default ``Settings()``: Tsit5, PID controller, rtol 1e-8,
    atol 1e-9, float64) says how; ``t_final`` and keyword ``options`` (any Settings field: ``dt``, ``rtol``,
    ``atol``, ``solver``, ``max_steps``, ``dt0``) replace its values. Samples every ``dt`` seconds (or at
    ``ts``). A solve that leaves the model's domain stops there and is reported in ``Solution.divergence``;
    one that runs out of ``max_steps`` in ``Solution.result`` (``Solution.outcome`` "max_steps", not a
    divergence); nothing raises inside the solve.
    """
    s = Settings.build(settings, t_final=t_final, **options)
    if s.fixed:
        raise SettingsError("method", s.method, "simulate integrates with <method=adaptive>; rk4 is the sweep's "
                            "fixed-step map kernel")
    ts = s.sample_times() if ts is None else ts
    ts = jnp.asarray(ts, dtype=float)
    if ts.ndim != 1 or ts.size == 0 or bool(jnp.any(jnp.diff(ts) <= 0)) or float(ts[-1]) > s.t_final \
            or float(ts[0]) < 0:
        raise ValueError("ts must be a non-empty, strictly increasing 1-D grid within [0, t_final]")
    if y0 is None:
        y0 = initial_state(params, jnp)
    y0 = jnp.asarray(y0, dtype=float)
    n = ts.shape[0]
    t, y, t_end, div, res, nsteps = solve(traced(params), y0, padded_grid(ts), jnp.asarray(0.0),
                                          jnp.asarray(s.t_final), s)
    return Solution(params, t[:n], y[:n], t_end, div, res, nsteps)


# The shortest padded save grid: every run of up to this many samples shares one compiled solve. Saving is
# interpolation, so the padding costs little (a 3 s run at 0.1 s: 6.0 ms with 32 saved samples, 6.4 ms with 1024).
MIN_SAVED = 1024


def padded_grid(ts: jax.Array) -> jax.Array:
    """``ts`` with its last time repeated up to the next power of two of its length, at least ``MIN_SAVED``.

    The save grid's length is part of the compiled program, its values are not: padded, runs of different
    lengths or sampling steps share one compile per octave of length (an 80 s and a 70 s run at 0.01 s both
    save 8192 samples; every run of up to 1024 samples saves 1024). Saving is interpolation in the steps the
    solver takes anyway, so the first samples are the same numbers, and the repeats land in the last step."""
    n = ts.shape[0]
    size = max(MIN_SAVED, 1 << (n - 1).bit_length())
    return ts if size == n else jnp.concatenate([ts, jnp.full(size - n, ts[-1], dtype=ts.dtype)])
