"""The model's domain: where a solve must stop (the divergence event of ``simulate``) and why it stopped.

Shared by the adaptive solve (``_simulate``, through diffrax's event) and the fixed-step map kernel
(``_fixedstep``, checked at every step end), without importing diffrax: the map path loads no solver library.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp

from ._pendulum import mpa_lengths
from ._results import Divergence

if TYPE_CHECKING:
    from ._params import Params

__all__ = ["exits", "diverging", "exit_cause", "traced"]


def exits(y, params: Params, xp=None):
    """The ways out of the model's domain at state(s) ``y`` (the state on the first axis): over the top
    (|theta| > pi), an MPA stretched to its braid length (L >= b, where Eq. 16 is singular), a non-finite
    state. ``xp``: the array namespace (default jax.numpy; the fixed-step kernel passes its own, the sweep's
    bookkeeping NumPy)."""
    xp = xp or jnp
    L1, L2 = mpa_lengths(params.pendulum, y[0], xp)
    return xp.abs(y[0]) > xp.pi, xp.maximum(L1, L2) >= params.mpa.b, ~xp.all(xp.isfinite(xp.asarray(y)), axis=0)


def diverging(t, y, args, xp=None, **kw):
    """Event: leave the model's domain (any of ``exits``)."""
    over, stretched, nonfinite = exits(y, args, xp)
    return over | stretched | nonfinite


def exit_cause(y_end, params: Params, failed=False) -> Divergence:
    """The cause read from the state where a solve stopped (the checks of ``exits``, first match wins:
    non-finite, over the top, overstretched); ``failed`` (the solver failed) with the state still inside the
    domain is ``solver_failure``."""
    over, stretched, nonfinite = exits(y_end, params)
    D = Divergence
    cause = D.where(failed, D.solver_failure, D.none)
    cause = D.where(stretched, D.overstretched, cause)
    cause = D.where(over, D.over_the_top, cause)
    return D.where(nonfinite, D.non_finite, cause)


def traced(params: Params) -> Params:
    """Params with every numeric leaf a float64 array. ``eqx.filter_jit`` traces arrays but treats Python
    floats as static, so without this each new parameter value compiles a new program (~4 s of CPU for a
    simulate); the static fields (tension_model, slack) stay static."""
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype=float), params)
