"""Parameter validation: a clear error naming the field and what is allowed."""

import math

import pytest

import mpajax as mp


@pytest.mark.parametrize("make,field,allowed", [
    (lambda: mp.Pendulum(l0=-0.5), "Pendulum.l0", "(0, inf]"),
    (lambda: mp.Pendulum(m=float("nan")), "Pendulum.m", "(0, inf]"),
    (lambda: mp.MPA(L0=0.0), "MPA.L0", "(0, inf]"),
    (lambda: mp.MPA(braid_angle=math.radians(60)), "MPA.braid_angle", "54.7"),
    (lambda: mp.MPA(braid_angle=0.0), "MPA.braid_angle", "(0, 0.955"),  # b = L0: L0 < b fails
    (lambda: mp.MPA(wall=0.01), "MPA.wall", "D0/2"),
    (lambda: mp.MPA(C1=-1.0), "MPA.C1", "[0, inf]"),
    (lambda: mp.MPA(gamma=50.0), "MPA.gamma", "gamma <= 0"),
    (lambda: mp.Controller(A=0.6e6), "Controller.A", "0.9 MPa"),
    (lambda: mp.Controller(omega=float("inf")), "Controller.omega", "[-1000, 1000]"),
])
def test_out_of_range_names_field_and_range(make, field, allowed):
    with pytest.raises(mp.ParameterError) as e:
        make()
    msg = str(e.value)
    assert field in msg and allowed in msg and "allowed" in msg


def test_geometry_must_leave_positive_mpa_length():
    with pytest.raises(mp.ParameterError, match="l3 - l1 must exceed lw1"):
        mp.Pendulum(lw1=0.48)


def test_unknown_tension_model_and_field():
    with pytest.raises(mp.ParameterError, match="allowed linear, conservation"):
        mp.MPA(tension_model="hill")
    with pytest.raises(mp.ParameterError, match="unknown parameter 'omgea'"):
        mp.Params().replace(omgea=1.0)


def test_braid_guarantees_L0_below_b():
    for deg in (5, 25, 50):
        a = mp.MPA(braid_angle=math.radians(deg))
        assert a.L0 < a.b


def test_round_trip_dict():
    p = mp.Params().replace(sigma=-0.17, gamma=-321.0, tension_model="conservation", slack=True)
    d = p.to_dict()
    q = mp.Params.from_dict(d)
    assert q.to_dict() == d
    keys = "l0 m g l1 l2 l3 lw1 lw2 I L0 D0 b n Vr C1 C2 L_tilde S1 S2 S3 S4 gamma A omega sigma phi0 " \
           "tension_model slack"
    assert set(keys.split()) <= set(d)


def test_inertia_is_uniform_rod_about_end():
    p = mp.Pendulum()
    assert p.I == pytest.approx(1.0 * 0.55**2 / 3, rel=1e-15)


def test_identified_coefficients_override_and_round_trip():
    p = mp.Params().replace(S_fit=[1e-3, 1e-2, 5e3, -1e3])
    assert [float(s) for s in mp.linear_coefficients(p.mpa)] == [1e-3, 1e-2, 5e3, -1e3]
    assert mp.Params.from_dict(p.to_dict()).mpa.S_fit == (1e-3, 1e-2, 5e3, -1e3)
    with pytest.raises(mp.ParameterError, match="allowed None or 4 finite numbers"):
        mp.Params().replace(S_fit=[1.0, 2.0])
    with pytest.raises(mp.ParameterError, match="allowed None or 4 finite numbers"):
        mp.Params().replace(S_fit=[1.0, 2.0, float("nan"), 4.0])


def test_to_dict_of_new_values_compiles_at_most_one_program(caplog):
    """S1..S4 (in every store and cache key) come from one compiled program, not from op-by-op JAX, which compiles
    each of its ~20 operations on first use (seconds of every process's start)."""
    import jax

    p = mp.Params().replace(L0=0.31, C1=2.9e5)  # values no earlier call has seen
    with jax.log_compiles(True), caplog.at_level("WARNING"):
        d = p.to_dict()
    compiles = [r.getMessage() for r in caplog.records if r.getMessage().startswith("Compiling ")]
    assert len(compiles) <= 1, compiles
    assert d["S3"] > 0 and d["S1"] == float(mp.linear_coefficients(p.mpa)[0])
