"""The gradient calibration's smooth loss: its reverse-mode gradient through the solve, and its surrogates."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest


@pytest.fixture(scope="module")
def cg():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "experiments" / "calibrate_grad.py"
    spec = importlib.util.spec_from_file_location("experiment_calibrate_grad", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_loss_gradient_matches_finite_differences_on_one_cell(cg):
    """fig5's cell over 0-12 s (window 10-12 s): jax.grad through the checkpointed diffrax solve against
    central differences of the same loss, in every one of the six unknowns."""
    _, loss = cg.make_loss({"fig5": cg.CELLS["fig5"]}, t_final=12.0, window=(10.0, 12.0), rtol=1e-10, atol=1e-11)
    z0 = jnp.asarray(cg.from_values({"braid_deg": 28.5, "A": 80e3, "gamma": 150.0, "wall": 2e-3, "C1": 300e3,
                                     "C2": 45e3}))
    vg = jax.jit(jax.value_and_grad(loss))  # one compile serves the gradient and the differences

    def f(z):
        return float(vg(z)[0])

    val, g = vg(z0)
    assert np.isfinite(float(val)) and float(val) > 0
    h = 1e-4
    fd = np.array([(f(z0.at[i].add(h)) - f(z0.at[i].add(-h))) / (2 * h) for i in range(z0.size)])
    g = np.asarray(g)
    assert np.all(np.abs(fd) > 1e-6)  # every unknown moves this loss: the comparison is not 0 = 0
    np.testing.assert_allclose(g, fd, rtol=2e-3, atol=1e-6 * np.abs(fd).max())


def test_value_map_is_inverted_and_stays_in_the_box(cg):
    s = {"braid_deg": 28.5, "A": 80e3, "gamma": 150.0, "wall": 2e-3, "C1": 300e3, "C2": 45e3}
    back = {k: float(v) for k, v in cg.to_values(jnp.asarray(cg.from_values(s))).items()}
    for k in s:
        assert math.isclose(back[k], s[k], rel_tol=1e-9)
    edge = {k: float(v) for k, v in cg.to_values(jnp.full(6, 40.0)).items()}
    for k, (lo, hi, _) in cg.ranges().items():
        assert lo <= edge[k] <= hi * (1 + 1e-12)


def test_soft_mod_is_the_plain_mod_away_from_the_wrap(cg):
    x = jnp.linspace(0.8, 2 * np.pi - 0.8, 201) + 4 * np.pi  # several turns up: mod, not the raw angle
    np.testing.assert_allclose(np.asarray(cg.soft_mod2pi(x)), np.mod(np.asarray(x), 2 * np.pi), atol=0.03)
    # a phase held at pi reads pi; one swinging evenly over the whole circle reads pi on average too
    assert abs(float(jnp.mean(cg.soft_mod2pi(jnp.linspace(0, 2 * np.pi, 1000, endpoint=False)))) - np.pi) < 1e-9


def test_fig6b_numbers_need_every_cell_of_the_region_within_tolerance(cg):
    import calibrate

    base = {"amp_i_0.8": {"amplitude": np.pi / 3}, "amp_i_1.4": {"amplitude": 1.2 * np.pi / 3},
            "amp_iii_0.8": {"amplitude": np.pi / 6}, "amp_iii_1.4": {"amplitude": 0.65 * np.pi / 6}}
    assert calibrate.fig6b_checks(base) == {"i": True, "iii": False}  # 0.65: outside the 30 % of C7's rule
    div = base | {"amp_i_1.4": {"diverged": True}}
    assert calibrate.fig6b_checks(div)["i"] is False  # a diverged cell has no amplitude: the number fails
