"""Many trajectories in one compiled call: vmap of the single-run solve over batched parameter leaves."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from ._dynamics import initial_state
from ._params import Params
from ._settings import Settings
from ._simulate import solve

__all__ = ["simulate_batch"]


def simulate_batch(params: Params, ts, t_final: float | None = None, *, settings: Settings | None = None,
                   **options):
    """Solve every cell of a batch: array leaves of ``params`` carry a leading batch axis.

    ``settings``, ``t_final`` and ``options`` as in :func:`mpajax.simulate`. Returns (ts, ys (B, T, 4), t_end (B,),
    divergence (B,), result (B,), num_steps (B,)), the same per cell as :func:`mpajax.simulate` on that cell's
    parameters.
    """
    s = Settings.build(settings, t_final=t_final, **options)
    ts = jnp.asarray(ts, dtype=float)

    def one(p):
        return solve(p, initial_state(p, jnp), ts, jnp.asarray(0.0), jnp.asarray(s.t_final), s)

    return eqx.filter_jit(eqx.filter_vmap(one))(params)
