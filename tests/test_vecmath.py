"""The vectorisable float64 sin/cos of the fixed-step kernel (mpajax/_vecmath.py) against libm (NumPy)."""

from decimal import Decimal, getcontext
from fractions import Fraction

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mpajax import _vecmath as vm

ULP = 2  # measured: at most 2 ulp (1 on all but ~1 in 4e6 random arguments)


def _ulps(got, ref):
    got, ref = np.asarray(got), np.asarray(ref)
    return np.abs(got - ref) / np.spacing(np.abs(ref))


def _hard_cases():
    """Doubles closest to a multiple of pi/2 in each binade 2^-5 .. 2^21 (convergents of pi/2 scaled to 53-bit
    numerators): the arguments where the reduction cancels the most digits (down to 6e-19 from k pi/2)."""
    getcontext().prec = 80
    half_pi = Fraction(Decimal("3.1415926535897932384626433832795028841971693993751058209749445923078164") / 2)
    out = []
    for e in range(-5, 21):
        x = half_pi / Fraction(2) ** (e - 52)
        h0, h1, k0, k1 = 0, 1, 1, 0
        for _ in range(80):
            q = x.numerator // x.denominator
            h0, h1, k0, k1 = h1, q * h1 + h0, k1, q * k1 + k0
            if h1 >= 2**53:
                break
            if h1 >= 2**52:
                out.append(float(Fraction(h1) * Fraction(2) ** (e - 52)))
            if x == q:
                break
            x = 1 / (x - q)
    return np.array(sorted(set(out)))


@pytest.fixture(scope="module")
def poly():
    return jax.jit(vm._sincos_poly)


@pytest.mark.parametrize("hi", [1.0, 4.0, 1e2, 1e4, 1e6, vm.REDUCTION_LIMIT])
def test_dense_random_arguments(poly, hi):
    x = np.random.default_rng(int(np.log2(hi)) + 7).uniform(-hi, hi, 200_000)
    s, c = poly(x)
    assert _ulps(s, np.sin(x)).max() <= ULP and _ulps(c, np.cos(x)).max() <= ULP


def test_adversarial_arguments(poly):
    hard = _hard_cases()
    assert hard.size >= 5 and hard.min() < 2 and hard.max() > 1e6
    k = np.unique(np.concatenate([np.arange(-400, 401), np.geomspace(1, 2**20 - 1, 2000).round()]))
    near = k * (np.pi / 2)
    tiny = np.array([1e-300, -1e-300, 5e-324, -5e-324, 2.0**-1022, 1e-200, 2.0**-27, -2.0**-27, 1e-9])
    logu = np.exp(np.random.default_rng(1).uniform(np.log(1e-300), np.log(vm.REDUCTION_LIMIT), 100_000))
    x = np.concatenate([hard, near, np.nextafter(near, np.inf), np.nextafter(near, -np.inf), tiny, logu, -logu])
    x = x[np.abs(x) < vm.REDUCTION_LIMIT]
    s, c = poly(x)
    assert _ulps(s, np.sin(x)).max() <= ULP and _ulps(c, np.cos(x)).max() <= ULP


def test_every_input_through_the_public_function():
    """Signed zeros, inf and NaN as jnp.sin gives them; beyond the exact reduction (alone or in a batch with small
    arguments) the whole call takes libm, so the result is still right; Lanes serves the same values."""
    f = jax.jit(vm.sincos)
    with np.errstate(invalid="ignore"):
        special = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 1.0])
        s, c = map(np.asarray, f(special))
        np.testing.assert_array_equal(s, np.sin(special))
        np.testing.assert_array_equal(c, np.cos(special))
        assert np.signbit(s[1]) and not np.signbit(s[0])
        big = np.array([1e7, -1e20, 1e300, 2.0**20 * np.pi, 0.3, -2.5])
        for x in (big, big[:3], np.concatenate([big, special])):
            s, c = map(np.asarray, f(x))
            assert _ulps(s, np.sin(x))[np.isfinite(x)].max() <= 1
            assert _ulps(c, np.cos(x))[np.isfinite(x)].max() <= 1
    rng = np.random.default_rng(2)
    th, p1, p2 = (jnp.asarray(rng.uniform(-a, a, 64)) for a in (3.0, 400.0, 400.0))

    def lanes(th, p1, p2):
        xp = vm.Lanes(th, p1, p2, extra=p1 - p2)
        pair = xp.stack([p1, p2])
        return xp.sin(th), xp.cos(xp.expand_dims(th, 0))[0], xp.sin(pair), xp.cos(p1), xp.sin(p1 - p2)

    got = jax.jit(lanes)(th, p1, p2)
    want = (np.sin(th), np.cos(th), np.sin(np.stack([p1, p2])), np.cos(p1), np.sin(np.asarray(p1 - p2)))
    for g, w in zip(got, want, strict=True):
        assert _ulps(g, w).max() <= ULP
