"""The variational (tangent) equation of Eqs. 1-8, written once for the monodromy (``_stability``), the
shooting Jacobians (``_periodic``) and the Lyapunov exponent (``_lyapunov``).

Along y' = F(t, y, p) a tangent V (one vector, or the columns of a matrix) obeys
V' = dF/dy(t, y, p) V + dF/dp(t, y, p) dp, with dp the parameter tangent of each column (none: 0). Each
column is one forward-mode ``jax.jvp`` of F: the Jacobian is never formed.
"""

from __future__ import annotations

import jax

__all__ = ["variational_rhs"]


def variational_rhs(F, t, y, V, p, dp=None):
    """(F(t, y, p), dF/dy V + dF/dp dp) for a tangent V of shape (n,) or (n, k); ``dp``: a scalar per
    column ((k,), or a scalar for a vector V) with p a scalar, or None for no parameter tangent."""
    if dp is None:
        def one(v):
            return jax.jvp(lambda x: F(t, x, p), (y,), (v,))
    else:
        def one(v, d):
            return jax.jvp(lambda x, q: F(t, x, q), (y, p), (v, d))
    if V.ndim == 1:
        return one(V) if dp is None else one(V, dp)
    if dp is None:
        return jax.vmap(one, in_axes=1, out_axes=(None, 1))(V)
    return jax.vmap(one, in_axes=(1, 0), out_axes=(None, 1))(V, dp)
