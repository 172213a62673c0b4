"""Array-namespace dispatch: one physics for JAX (simulator) and NumPy (rig, virtual rig)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, TypeAlias

import numpy as np

# What the physics functions return: a JAX array under jit/vmap/grad, a NumPy array or a float on
# the rig's NumPy path (the namespace follows the arguments). Spelled out for type checkers only, so
# importing this module does not import jax.
if TYPE_CHECKING:
    import jax

    Array: TypeAlias = jax.Array | np.ndarray | float
else:
    Array = Any


class _Scalar:
    """The functions the plant's physics calls, on Python floats: the rig's per-sample path, without NumPy's
    per-call dispatch (about 1 us a call; the plant's step is 8x faster). The same float64 operations as on
    NumPy arrays but for powers: Python takes ``x**2`` by C pow, within an ulp of NumPy's multiply."""

    sin, cos, sqrt = staticmethod(math.sin), staticmethod(math.cos), staticmethod(math.sqrt)

    @staticmethod
    def maximum(a: float, b: float) -> float:
        return a if a != a or a >= b else b  # NaN propagates, as np.maximum


SCALAR = _Scalar()


def scalar_namespace(*xs):
    """``SCALAR`` if every argument is a Python float, else None (then ``namespace`` decides)."""
    return SCALAR if all(type(x) is float for x in xs) else None


def namespace(*xs):  # -> the jax.numpy or numpy module
    """Return ``jax.numpy`` if any argument is a JAX array or tracer, else ``numpy``.

    Python scalars and NumPy arrays select NumPy, so the rig's float64 path never
    touches JAX at run time.
    """
    for x in xs:
        if type(x).__module__.startswith("jax") or _is_jax(x):
            import jax.numpy as jnp

            return jnp
    return np


def _is_jax(x) -> bool:
    try:
        import jax
    except ImportError:  # pragma: no cover - jax is a hard dependency
        return False
    return isinstance(x, jax.Array | jax.core.Tracer)
