"""Many trajectories in one compiled call: vmap of the single-run solve over batched parameter leaves."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from ._dynamics import initial_state
from ._params import Params
from ._simulate import _solve, make_solver

__all__ = ["simulate_batch"]


def simulate_batch(params: Params, ts, t_final: float, *, solver="tsit5", rtol=1e-8, atol=1e-9,
                   max_steps=2**20):
    """Solve every cell of a batch: array leaves of ``params`` carry a leading batch axis.

    Returns (ts, ys (B, T, 4), t_end (B,), divergence (B,), result (B,), num_steps (B,)), the same per
    cell as :func:`mpajax.simulate` on that cell's parameters.
    """
    ts = jnp.asarray(ts, dtype=float)
    solver = make_solver(solver) if isinstance(solver, str) else solver

    def one(p):
        return _solve(p, initial_state(p, jnp), ts, jnp.asarray(0.0), jnp.asarray(float(t_final)), solver,
                      rtol, atol, jnp.asarray(1e-3), max_steps)

    return eqx.filter_jit(eqx.filter_vmap(one))(params)
