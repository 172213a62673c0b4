"""Reverse-mode gradients through a vmapped batch of solves equal the per-cell gradients and finite differences.

A batch of cells that take different numbers of steps (one of them stopped early by the divergence event)
is solved in one vmap; the gradient of the summed loss, with respect to shared Params leaves and to a leaf
that carries the batch axis, must be the sum (resp. the list) of the gradients of each cell solved alone,
and the central difference of the same batched loss (docs/gradients.md).
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mpajax as mp
from mpajax._batch import simulate_batch
from mpajax._dynamics import initial_state
from mpajax._results import divergence_code
from mpajax._simulate import _solve, make_solver

PI = math.pi
T_FINAL = 1.5
TS = np.linspace(0.5, T_FINAL, 11)
TOL = {"rtol": 1e-9, "atol": 1e-10}
# (omega, sigma, A): a locked cell, a fast one, and one that goes over the top at ~0.97 s (event)
CELLS = np.array([[0.2 * PI, -0.075, 80e3], [1.4 * PI, 0.18, 80e3], [-2 * PI, 0.0, 300e3]])
BASE = mp.Params()


def _loss_per_cell(ys):
    """A smooth window loss of each cell; samples after a divergence event (inf) count as 0."""
    ys = jnp.where(jnp.isfinite(ys), ys, 0.0)
    return jnp.mean(ys[..., 0] ** 2, -1) + jnp.mean(jnp.cos(ys[..., 2] - ys[..., 3]), -1)


def _batch_params(x):
    """x = {"gain": shared scale of A, "gamma": shared damping, "sigma": (B,) per cell}."""
    n = len(CELLS)
    return BASE.replace(omega=jnp.asarray(CELLS[:, 0]), sigma=x["sigma"], A=x["gain"] * jnp.asarray(CELLS[:, 2]),
                        gamma=jnp.broadcast_to(x["gamma"], (n,)))


def _batched(x):
    _, ys, t_end, div, _, nsteps = simulate_batch(_batch_params(x), TS, T_FINAL, **TOL)
    return jnp.sum(_loss_per_cell(ys)), (t_end, div, nsteps)


@jax.jit
def _one_grad(x, i):
    """d loss_i / d x with cell i solved alone, the solve of mpajax.simulate (i traced: one compile for all)."""
    def one(x):
        c = jnp.asarray(CELLS)[i]
        p = BASE.replace(omega=c[0], sigma=x["sigma"][i], A=x["gain"] * c[2], gamma=x["gamma"])
        _, ys, *_ = _solve(p, initial_state(p, jnp), jnp.asarray(TS), jnp.asarray(0.0), jnp.asarray(T_FINAL),
                           make_solver("tsit5"), TOL["rtol"], TOL["atol"], jnp.asarray(1e-3), 2**20)
        return _loss_per_cell(ys)

    return jax.grad(one)(x)


@pytest.fixture(scope="module")
def x0():
    return {"gain": jnp.asarray(1.0), "gamma": jnp.asarray(float(BASE.mpa.gamma)),
            "sigma": jnp.asarray(CELLS[:, 1])}


def test_vmapped_reverse_gradient_equals_per_cell_and_finite_differences(x0):
    vg = jax.jit(jax.value_and_grad(_batched, has_aux=True))  # also serves the differences: one compile
    (val, (t_end, div, nsteps)), g = vg(x0)
    # the batch is what it is meant to be: two cells run to the end in different numbers of steps,
    # the third stops at its divergence event inside the window
    assert list(np.asarray(divergence_code(div)) != 0) == [False, False, True]
    assert TS[0] < float(t_end[2]) < TS[-1] and np.all(np.asarray(t_end[:2]) == T_FINAL)
    assert len(set(np.asarray(nsteps).tolist())) == 3

    per = [_one_grad(x0, i) for i in range(len(CELLS))]
    for k in ("gain", "gamma"):  # shared leaves: the batch's gradient is the sum over the cells
        np.testing.assert_allclose(float(g[k]), sum(float(p[k]) for p in per), rtol=1e-8)
    # a leaf with the batch axis: entry i is d loss_i / d sigma_i, the other cells do not leak into it
    np.testing.assert_allclose(np.asarray(g["sigma"]), [float(p["sigma"][i]) for i, p in enumerate(per)],
                               rtol=1e-8)
    for i, p in enumerate(per):
        assert all(float(p["sigma"][j]) == 0.0 for j in range(len(CELLS)) if j != i)
        assert float(p["gain"]) != 0.0 and float(p["sigma"][i]) != 0.0  # each cell moves the loss

    # central differences of the batched loss along a direction that moves every leaf (each scaled to
    # its size): two forward solves of the batch instead of one pair per leaf
    def f(x):
        return vg(x)[0][0]

    d = {"gain": jnp.asarray(0.7), "gamma": 0.4 * x0["gamma"], "sigma": jnp.asarray([0.05, -0.08, 0.06])}
    h = 1e-6
    fd = (float(f(jax.tree.map(lambda a, b: a + h * b, x0, d)))
          - float(f(jax.tree.map(lambda a, b: a - h * b, x0, d)))) / (2 * h)
    ad = sum(float(jnp.vdot(g[k], d[k])) for k in d)
    assert abs(fd) > 1e-6
    assert ad == pytest.approx(fd, rel=1e-5)


def test_vmapped_stability_rate_gradient_equals_finite_differences():
    """mpajax.stability's growth rate (the Floquet indicator of _boundaries for an orbit, the eigenvalue
    branch for an equilibrium, both evaluated and picked by jnp.where) differentiated in reverse mode
    through the vmapped variational solves: two periodic orbits of different periods (different step
    counts) and an equilibrium cell, each beside its own sigma +- h in the same batch."""
    from mpajax import _stability as st

    base = BASE.replace(omega=0.2 * PI)
    sig = np.array([-0.12, -0.05, 0.05])  # unstable orbit, stable orbit, equilibrium (docs/stability.md)
    h = 1e-6
    lanes = jnp.asarray((sig[:, None] + np.array([-h, 0.0, h])).ravel())

    def rates(s):
        r = jax.vmap(lambda x: st.stability(base.replace(sigma=x), rtol=1e-9, atol=1e-9).rate)(s)
        return jnp.sum(r), r

    g, r = jax.jit(jax.grad(rates, has_aux=True))(lanes)
    g, r = np.asarray(g).reshape(3, 3)[:, 1], np.asarray(r).reshape(3, 3)
    assert np.all(np.isfinite(g))  # the unpicked branch of each cell leaks no NaN into its gradient
    assert r[0, 1] > 0 > r[1, 1] and r[2, 1] < 0  # the cells are what the comment says
    fd = (r[:, 2] - r[:, 0]) / (2 * h)
    assert np.all(np.abs(fd) > 1e-3)
    np.testing.assert_allclose(g, fd, rtol=1e-5)
