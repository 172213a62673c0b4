"""One controller step, two backends: the JAX scan the simulator uses and the rig's float64 NumPy path
agree to 1e-12 on a recorded sensor sequence; the safety rules around it."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mpajax
from mpajax.rig.bridge import RigController
from mpajax.rig.config import make_config
from mpajax.rig.protocol import Sensor
from mpajax.rig.sample import sensor_fault, setpoint_code
from mpajax.rig.virtual import Plant


def _recorded_sequence(n=300, seed=0):
    """A closed-loop sensor record from the virtual rig's plant (exp16), with noise and jittered dt."""
    params, _ = mpajax.preset("exp16")
    plant = Plant(params, tau=0.05, rate=1000.0)
    ctl = RigController(params.controller)
    rng = np.random.default_rng(seed)
    rows = []
    for _ in range(n):
        f1, f2 = plant.tensions()
        theta = plant.y[0] + rng.normal(0, 1e-3)
        f1, f2 = f1 + rng.normal(0, 0.5), f2 + rng.normal(0, 0.5)
        dt = 0.01 + rng.normal(0, 2e-4)
        _, _, P1, P2 = ctl.step(f1, f2, theta, dt)
        for _ in range(10):
            plant.step(float(P1), float(P2))
        rows.append((f1, f2, theta, dt))
    return params, np.array(rows)


def test_jax_scan_and_numpy_rig_path_agree_to_1e12():
    params, rec = _recorded_sequence()
    ctrl = params.controller
    assert np.ptp(rec[:, 2]) > 0.1  # the pendulum actually swings in the record

    # NumPy, as the bridge runs it (float64, one sample at a time).
    ctl = RigController(ctrl)
    out_np = np.array([[float(v) for v in ctl.step(*row)] for row in rec])
    assert isinstance(ctl.phi1, np.float64)

    # JAX, as the simulator side runs it: lax.scan over the same controller_step.
    def body(carry, x):
        phi1, phi2, P1, P2 = mpajax.controller_step(ctrl, carry[0], carry[1], x[0], x[1], x[2], x[3])
        return (phi1, phi2), jnp.stack([phi1, phi2, P1, P2])

    init = (jnp.asarray(ctrl.phi0, dtype=jnp.float64), jnp.asarray(0.0, dtype=jnp.float64))
    _, out_jax = jax.jit(lambda xs: jax.lax.scan(body, init, xs))(jnp.asarray(rec))
    out_jax = np.asarray(out_jax)
    assert out_jax.dtype == np.float64
    np.testing.assert_allclose(out_jax[:, :2], out_np[:, :2], rtol=0, atol=1e-12)  # phases, rad
    np.testing.assert_allclose(out_jax[:, 2:], out_np[:, 2:], rtol=1e-12, atol=1e-12 * ctrl.A)  # Pa
    assert np.abs(out_np[-1, 0] - out_np[-1, 1] - ctrl.phi0) > 1e-3  # the phases did move apart


def test_rig_controller_is_eq6_eq7():
    ctrl = mpajax.Controller(omega=2.0, sigma=-0.01, A=75e3, phi0=0.5)
    ctl = RigController(ctrl)
    phi1, phi2, P1, P2 = ctl.step(100.0, 50.0, 0.2, 0.01)
    assert phi1 == pytest.approx(0.5 + 0.01 * (2.0 + 0.01 * 100.0 * math.cos(0.2)), abs=1e-15)
    assert phi2 == pytest.approx(0.0 + 0.01 * (2.0 + 0.01 * 50.0 * math.cos(0.2)), abs=1e-15)
    assert P1 == pytest.approx(75e3 * (1 - math.sin(phi1))) and P2 == pytest.approx(75e3 * (1 - math.sin(phi2)))


def test_setpoint_code_and_sensor_fault():
    cfg = make_config()
    q = cfg.pressure_for(1)  # one DAC code, Pa
    assert setpoint_code(0.1e6, cfg) == (round(0.1e6 / q), None)
    assert setpoint_code(-5.0, cfg) == (0, None) and setpoint_code(0.5e6, cfg) == (cfg.p_max_code, None)
    for bad in (math.nan, math.inf, -math.inf):
        code, why = setpoint_code(bad, cfg)
        assert code == 0 and "not finite" in why
    ok = Sensor(0, 2100, 2200, 2048, 800, 800)
    assert sensor_fault(ok, cfg, cfg.tension(1, 2100), cfg.tension(2, 2200), 0.0) is None
    assert "outside the safe range" in sensor_fault(ok, cfg, 10.0, 10.0, 1.5)
    assert sensor_fault(ok, cfg, 10.0, 10.0, math.nan) is not None


def test_virtual_plant_snapshot_gives_bit_identical_physics():
    from mpajax.rig.virtual import attribute_snapshot

    params, _ = mpajax.preset("exp16")
    params = params.replace(slack=True)
    coeffs = tuple(float(c) for c in mpajax.linear_coefficients(params.mpa))
    snap = attribute_snapshot(params)
    rng = np.random.default_rng(5)
    for theta, theta_dot, P1, P2 in rng.uniform([-1, -3, 0, 0], [1, 3, 0.3e6, 0.3e6], size=(50, 4)):
        a = mpajax.plant_vector_field(theta, theta_dot, P1, P2, params, coeffs)
        b = mpajax.plant_vector_field(theta, theta_dot, P1, P2, snap, coeffs)
        assert [float(x) for x in a] == [float(x) for x in b]
