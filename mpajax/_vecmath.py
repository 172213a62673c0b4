"""float64 sin and cos in plain jax.numpy arithmetic, so that XLA's CPU backend vectorises them.

XLA's CPU backend lowers float64 ``sin``/``cos`` to scalar libm calls (8-20 ns each, and a loop holding
a call is not vectorised). Here they are fdlibm's algorithm written in elementwise jax.numpy: Cody-Waite
argument reduction by a three-part pi/2 (fdlibm's ``__ieee754_rem_pio2`` medium path, every iteration
taken), then fdlibm's minimax polynomials ``__kernel_sin`` / ``__kernel_cos`` on the reduced argument
and its tail, and the quadrant's sign and swap as selects. No fast-math: IEEE float64 adds and
multiplies (a fused multiply-add where the compiler contracts one only makes a step more exact).
Within a few ulp of libm's correctly rounded results (tests/test_vecmath.py).

The reduction is exact for |x| < 2^20 pi/2 (n = round(2x/pi) fits 20 bits, so n times each 33-bit part
of pi/2 is exact). Beyond that (finite only: inf and NaN give NaN on either path, as ``jnp.sin`` does),
the whole call takes ``jnp.sin``/``jnp.cos`` (one ``lax.cond`` over the batch), so the result is right
for every input. On other backends (GPU, TPU) the native ``jnp.sin``/``jnp.cos`` are used, chosen when
the program is lowered (``lax.platform_dependent``).
"""

from __future__ import annotations

import types

import jax
import jax.numpy as jnp

__all__ = ["sin_cos", "sincos", "sin", "cos", "REDUCTION_LIMIT", "namespace", "Lanes", "once"]

# fdlibm e_rem_pio2.c: pi/2 in three 33-bit parts and their tails
_INVPIO2 = 6.36619772367581382433e-01
_PIO2_1 = 1.57079632673412561417e+00
_PIO2_1T = 6.07710050650619224932e-11
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_2T = 2.02226624879595063154e-21
_PIO2_3 = 2.02226624871116645580e-21
_PIO2_3T = 8.47842766036889956997e-32
# |x| below this: n has at most 20 bits, every n * _PIO2_k above is exact
REDUCTION_LIMIT = 2.0**20 * 1.57079632679489661923

# fdlibm k_sin.c / k_cos.c (FreeBSD msun): minimax on [-pi/4, pi/4], error < 2^-58
_S1, _S2, _S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04
_S4, _S5, _S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10
_C1, _C2, _C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05
_C4, _C5, _C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11


def _reduce(x):
    """(n mod 4, y0, y1): x = n pi/2 + y0 + y1 with |y0| <~ pi/4 and y1 the tail of y0 (fdlibm, three iterations)."""
    fn = jnp.round(x * _INVPIO2)
    r = x - fn * _PIO2_1  # exact
    # second and third iteration of fdlibm unconditionally (it takes them only near a multiple of pi/2)
    t = r
    w = fn * _PIO2_2
    r = t - w
    w = fn * _PIO2_2T - ((t - r) - w)
    t = r
    w = fn * _PIO2_3
    r = t - w
    w = fn * _PIO2_3T - ((t - r) - w)
    y0 = r - w
    y1 = (r - y0) - w
    q = fn - 4.0 * jnp.floor(fn * 0.25)  # n mod 4, exact
    return q, y0, y1


def _ksin(x, y):
    z = x * x
    w = z * z
    r = _S2 + z * (_S3 + z * _S4) + z * w * (_S5 + z * _S6)
    v = z * x
    return x - ((z * (0.5 * y - v * r) - y) - v * _S1)


def _kcos(x, y):
    z = x * x
    w = z * z
    r = z * (_C1 + z * (_C2 + z * _C3)) + w * w * (_C4 + z * (_C5 + z * _C6))
    hz = 0.5 * z
    w = 1.0 - hz
    return w + (((1.0 - w) - hz) + (z * r - x * y))


def _sincos_poly(x):
    q, y0, y1 = _reduce(x)
    s, c = _ksin(y0, y1), _kcos(y0, y1)
    sin = jnp.where(q == 0.0, s, jnp.where(q == 1.0, c, jnp.where(q == 2.0, -s, -c)))
    cos = jnp.where(q == 0.0, c, jnp.where(q == 1.0, -s, jnp.where(q == 2.0, -c, s)))
    return jnp.where(x == 0.0, x, sin), cos  # sin(-0) = -0


def _beyond(*xs):
    """Some finite element beyond the exact reduction (then the whole call takes libm)."""
    return jnp.any(jnp.stack([jnp.any((jnp.abs(x) >= REDUCTION_LIMIT) & (jnp.abs(x) < jnp.inf)) for x in xs]))


def _sin_cos_cpu(a, b, b_in_a=False):
    # flat, so that calls on one array in different shapes (theta and theta[None]) are one computation after
    # XLA's simplifier and CSE
    fa, fb = a.reshape(-1), b.reshape(-1)
    # a conditional's results are buffers: XLA then computes sin and cos once, where it would copy the
    # polynomial into every fusion that reads it (optimization_barrier does not stop that on the CPU)
    s, c = jax.lax.cond(_beyond(fa) if b_in_a else _beyond(fa, fb), lambda u, v: (jnp.sin(u), jnp.cos(v)),
                        lambda u, v: (_sincos_poly(u)[0], _sincos_poly(v)[1]), fa, fb)
    return s.reshape(a.shape), c.reshape(b.shape)


def _sqrt_once(go, x, cpu=None):
    def on_cpu(v):
        return jax.lax.cond(go, jnp.sqrt, jnp.sqrt, v)

    if cpu is not None:
        return on_cpu(x) if cpu else jnp.sqrt(x)
    return jax.lax.platform_dependent(x, cpu=on_cpu, default=jnp.sqrt)


def _sin_cos_native(a, b):
    return jnp.sin(a), jnp.cos(b)


def sin_cos(a, b, b_in_a=False, cpu=None) -> tuple[jax.Array, jax.Array]:
    """(sin a, cos b) of float64 arrays in one computation: the polynomial form on the CPU, ``jnp.sin``/``jnp.cos``
    elsewhere (chosen when lowered, or by ``cpu``). ``b_in_a``: b's values are among a's (no range check of its
    own)."""
    a, b = jnp.asarray(a, dtype=float), jnp.asarray(b, dtype=float)
    if cpu is not None:
        return _sin_cos_cpu(a, b, b_in_a) if cpu else _sin_cos_native(a, b)
    return jax.lax.platform_dependent(a, b, cpu=lambda u, v: _sin_cos_cpu(u, v, b_in_a), default=_sin_cos_native)


def sincos(x) -> tuple[jax.Array, jax.Array]:
    """(sin x, cos x) of a float64 array (see :func:`sin_cos`)."""
    return sin_cos(x, x)


def sin(x) -> jax.Array:
    """sin x (see :func:`sin_cos`)."""
    return sin_cos(x, jnp.zeros(()))[0]


def cos(x) -> jax.Array:
    """cos x (see :func:`sin_cos`)."""
    return sin_cos(jnp.zeros(()), x)[1]


def once(fn, pred, *args, zeros=None, cpu=None):
    """``fn(*args)`` with its results in buffers: on the CPU the true branch of a ``lax.cond`` on ``pred`` (zeros
    where it is False: nothing to compute), so XLA computes them once instead of copying the computation into
    each fusion that reads them; elsewhere the plain call. ``zeros``: a function of ``args`` giving zeros shaped
    as fn's results (default: from fn's shapes, which traces it once more); ``cpu``: whether the program runs on
    the CPU (default: decided when it is lowered, which traces both forms)."""

    def on_cpu(*a):
        z = zeros or (lambda *b: jax.tree.map(lambda v: jnp.zeros(v.shape, v.dtype), jax.eval_shape(fn, *b)))
        return jax.lax.cond(pred, fn, z, *a)

    if cpu is None:
        return jax.lax.platform_dependent(*args, cpu=on_cpu, default=fn)
    return on_cpu(*args) if cpu else fn(*args)


class _Namespace(types.SimpleNamespace):
    """jax.numpy with this module's sin and cos: the array namespace the layer-1 physics takes as ``xp``."""

    def __getattr__(self, name):
        return getattr(jnp, name)


namespace = _Namespace(sin=sin, cos=cos, __name__="mpajax._vecmath.namespace")


class Lanes(_Namespace):
    """``namespace`` for one evaluation of the closed loop at (theta, phi1, phi2): sin theta, cos theta, sin phi1
    and sin phi2 are computed together, once (one conditional), when it is made; ``sin``/``cos`` of these very
    arrays, of ``stack([phi1, phi2])`` and of ``expand_dims(theta, 0)`` made through it, return them. Any other
    argument is computed as ``namespace`` does."""

    def __init__(self, theta, phi1, phi2, extra=None, cpu=None):
        super().__init__(__name__="mpajax._vecmath.Lanes")
        self._cpu = cpu  # the program runs on the CPU (None: decided when lowered)
        rows = [theta, phi1, phi2] + ([] if extra is None else [extra])
        s, c = sin_cos(jnp.stack(rows), theta if extra is None else jnp.stack([theta, extra]), b_in_a=True, cpu=cpu)
        self._known = {}
        self._remember(theta, s[0], c if extra is None else c[0])
        self._remember(phi1, s[1], None)
        self._remember(phi2, s[2], None)
        if extra is not None:  # ``extra``: one more array whose sin and cos are wanted (same shape as theta)
            self._remember(extra, s[3], c[1])
        self._pairs = {(id(phi1), id(phi2)): (s[1:3], None)}
        flat = c.reshape(-1)
        self._go = flat[0] == flat[0]  # True but for a NaN: a predicate XLA cannot fold

    def sqrt(self, x):
        """sqrt, its result a buffer (``once``, both branches the square root): XLA would otherwise rewrite each
        a / sqrt(b) into a * rsqrt(b) and copy that into every fusion that divides by it."""
        return _sqrt_once(self._go, x, self._cpu)

    def _remember(self, x, s, c):
        self._known[id(x)] = (x, s, c)  # x kept: an id is only unique while its object lives

    def _lookup(self, x, i):
        hit = self._known.get(id(x))
        if hit is not None and hit[0] is x and hit[i] is not None:
            return hit[i]
        return (sin, cos)[i - 1](x)

    def sin(self, x):
        return self._lookup(x, 1)

    def cos(self, x):
        return self._lookup(x, 2)

    def stack(self, arrays, axis=0):
        out = jnp.stack(arrays, axis)
        if axis == 0 and len(arrays) == 2:
            pair = self._pairs.get((id(arrays[0]), id(arrays[1])))
            if pair is not None:
                self._remember(out, *pair)
        return out

    def expand_dims(self, a, axis):
        out = jnp.expand_dims(a, axis)
        hit = self._known.get(id(a))
        if axis == 0 and hit is not None and hit[0] is a:
            self._remember(out, *(None if v is None else jnp.expand_dims(v, 0) for v in hit[1:]))
        return out
