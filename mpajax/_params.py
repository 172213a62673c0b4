"""Parameter PyTrees: the pendulum (paper Table 1), the MPA, the controller.

Every numeric field is a PyTree leaf, so a sweep can batch any of them. Construction
validates concrete values (NaN, sign, physical range) and names the field and the
allowed range in the error; traced values (inside jit/vmap) are not checked.
All values are SI: m, kg, s, rad, Pa, N.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import equinox as eqx
import jax
import numpy as np

__all__ = ["Pendulum", "MPA", "Controller", "Params", "TENSION_MODELS", "MAGIC_ANGLE"]

TENSION_MODELS = ("linear", "conservation")
# Braid angle at which dV_b/dL = 0: above it an MPA extends under pressure instead of contracting.
MAGIC_ANGLE = math.atan(math.sqrt(2.0))
P_REGULATOR_MAX = 0.9e6  # Pa, SMC ITV1050 full scale
# Bounds on the controller that keep a run meaningful: a drive period 2pi/|omega| of a few ms is below
# what the regulators follow and near the solver's first step (1 ms); |sigma| f stays a phase rate the
# solver resolves for tensions of ~100 N; a phase beyond ~1000 rad loses its digits to rounding.
OMEGA_MAX = 1000.0  # rad/s: period 6.3 ms
SIGMA_MAX = 10.0  # rad/(s N)
PHI0_MAX = 1000.0  # rad


class ParameterError(ValueError):
    """A parameter outside its physical range (a ValueError, so callers may catch either)."""


def _concrete(x) -> np.ndarray | None:
    try:
        return np.asarray(x, dtype=float)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError, TypeError):
        return None


def _check(owner: str, name: str, value, lo=-math.inf, hi=math.inf, *, lo_open=False, hi_open=False,
           unit: str = "", why: str = "") -> None:
    a = _concrete(value)
    if a is None:
        return
    lo_s = "(" if lo_open else "["
    hi_s = ")" if hi_open else "]"
    allowed = f"{lo_s}{lo:g}, {hi:g}{hi_s}{(' ' + unit) if unit else ''}"
    bad = ~np.isfinite(a) | (a <= lo if lo_open else a < lo) | (a >= hi if hi_open else a > hi)
    if np.any(bad):
        shown = a[bad].flat[0] if a.ndim else a
        msg = f"{owner}.{name} = {float(shown):g} is out of range: allowed {allowed}"
        raise ParameterError(msg + (f" ({why})" if why else ""))


class Pendulum(eqx.Module):
    """Rigid rod pendulum and attachment geometry (paper Table 1, Fig. 2b)."""

    l0: Any = 0.550  # rod length, m
    m: Any = 1.0  # rod mass, kg
    g: Any = 9.80665  # m/s^2
    l1: Any = 0.030  # pivot to upper attachment of MPA1, m
    l2: Any = 0.030  # pivot to upper attachment of MPA2, m
    l3: Any = 0.500  # pivot to MPA attachment on the rod, m
    lw1: Any = 0.2009  # wire length in series with MPA1, m
    lw2: Any = 0.2009  # wire length in series with MPA2, m

    def __check_init__(self):
        for name in ("l0", "m", "l1", "l2", "l3", "lw1", "lw2"):
            _check("Pendulum", name, getattr(self, name), 0.0, lo_open=True, unit="(SI)",
                   why="must be positive")
        _check("Pendulum", "g", self.g, 0.0, unit="m/s^2")
        for i in (1, 2):
            li, lw = _concrete(getattr(self, f"l{i}")), _concrete(getattr(self, f"lw{i}"))
            l3 = _concrete(self.l3)
            if li is not None and lw is not None and l3 is not None and np.any(l3 - li <= lw):
                raise ParameterError(
                    f"Pendulum geometry: l3 - l{i} must exceed lw{i} so MPA{i} keeps a positive length "
                    f"at every angle (got l3={float(np.max(l3)):g}, l{i}={float(np.max(li)):g}, "
                    f"lw{i}={float(np.max(lw)):g} m)")

    @property
    def I(self) -> Any:  # noqa: E743 - the paper's symbol
        """Moment of inertia of a uniform rod about its end, m l0^2 / 3 (paper: constant density)."""
        return self.m * self.l0**2 / 3.0


class MPA(eqx.Module):
    """A McKibben actuator (both are identical, as in the paper).

    The braid is given by its rest angle (thread to axis) so that b^2 = L0^2 + (n pi D0)^2 holds by
    construction: the rubber is unstrained at L0 and G2(L0) = 0. The rubber volume comes from the
    tube wall thickness, V_r = pi L0 wall (D0 - wall).
    """

    L0: Any = 0.300  # natural length, m (Table 1)
    D0: Any = 0.015  # natural diameter, m (Table 1)
    braid_angle: Any = math.radians(28.5)  # rest braid angle, rad (calibrated; docs/calibration.md)
    wall: Any = 2.0e-3  # rubber tube wall thickness, m (calibrated)
    C1: Any = 0.30e6  # Mooney-Rivlin C10, Pa (calibrated)
    C2: Any = 0.045e6  # Mooney-Rivlin C01, Pa (calibrated)
    gamma: Any = -150.0  # velocity coefficient f_v = gamma v, N s/m (calibrated)
    # Identified S1..S4 of Eq. 18 (m^2, m, N/m, N), e.g. from `mpajax identify`; None: derived from the
    # braid and rubber by autodiff (the paper's route).
    S_fit: Any = eqx.field(default=None, converter=lambda s: None if s is None else tuple(s))
    tension_model: str = eqx.field(default="linear", static=True)
    slack: bool = eqx.field(default=False, static=True)

    def __check_init__(self):
        if self.S_fit is not None:
            vals = [_concrete(x) for x in self.S_fit]
            if len(vals) != 4 or any(v is not None and not np.all(np.isfinite(v)) for v in vals):
                raise ParameterError(f"MPA.S_fit = {self.S_fit!r}: allowed None or 4 finite numbers S1..S4 "
                                     "(m^2, m, N/m, N)")
        if self.tension_model not in TENSION_MODELS:
            raise ParameterError(
                f"MPA.tension_model = {self.tension_model!r} is not known: allowed {', '.join(TENSION_MODELS)}")
        if not isinstance(self.slack, bool):
            raise ParameterError(f"MPA.slack = {self.slack!r} must be True or False")
        _check("MPA", "L0", self.L0, 0.0, lo_open=True, unit="m")
        _check("MPA", "D0", self.D0, 0.0, lo_open=True, unit="m")
        _check("MPA", "braid_angle", self.braid_angle, 0.0, MAGIC_ANGLE, lo_open=True, hi_open=True, unit="rad",
               why="above arctan(sqrt 2) = 54.7 deg an MPA lengthens under pressure")
        d0 = _concrete(self.D0)
        _check("MPA", "wall", self.wall, 0.0, float(np.min(d0)) / 2 if d0 is not None else math.inf,
               lo_open=True, hi_open=True, unit="m", why="0 < wall < D0/2")
        _check("MPA", "C1", self.C1, 0.0, unit="Pa", why="Mooney-Rivlin stability needs C1, C2 >= 0")
        _check("MPA", "C2", self.C2, 0.0, unit="Pa", why="Mooney-Rivlin stability needs C1, C2 >= 0")
        _check("MPA", "gamma", self.gamma, hi=0.0, unit="N s/m",
               why="v is the contraction velocity; damping lowers tension while contracting, so gamma <= 0")

    @property
    def b(self) -> Any:
        """Braid thread length, m: L0 = b cos(braid_angle)."""
        return self.L0 / _cos(self.braid_angle)

    @property
    def n(self) -> Any:
        """Number of braid turns: n pi D0 = b sin(braid_angle)."""
        return self.L0 * _tan(self.braid_angle) / (math.pi * self.D0)

    @property
    def Vr(self) -> Any:
        """Rubber volume, m^3: a tube of outer diameter D0 and wall thickness `wall`."""
        return math.pi * self.L0 * self.wall * (self.D0 - self.wall)

    @property
    def L_tilde(self) -> Any:
        """Expansion length of the linear model; the paper takes the natural length L0."""
        return self.L0


class Controller(eqx.Module):
    """Tension-feedback phase oscillators (Eqs. 6-7) and the initial phase difference."""

    omega: Any = 0.2 * math.pi  # intrinsic angular velocity, rad/s
    sigma: Any = -0.075  # feedback gain, rad/(s N)
    A: Any = 0.08e6  # pressure amplitude, Pa: P = A (1 - sin phi) in [0, 2A] (calibrated)
    phi0: Any = math.pi / 2  # initial phase difference phi1 - phi2, rad

    def __check_init__(self):
        _check("Controller", "omega", self.omega, -OMEGA_MAX, OMEGA_MAX, unit="rad/s",
               why="a drive period 2pi/|omega| below 6.3 ms is beyond the regulators and the solver's step")
        _check("Controller", "sigma", self.sigma, -SIGMA_MAX, SIGMA_MAX, unit="rad/(s N)",
               why="sigma f is a phase rate; the paper's range is |sigma| <= 0.2")
        _check("Controller", "phi0", self.phi0, -PHI0_MAX, PHI0_MAX, unit="rad",
               why="a phase; give it within a few turns")
        _check("Controller", "A", self.A, 0.0, P_REGULATOR_MAX / 2, unit="Pa",
               why="the peak pressure 2A must stay within the 0.9 MPa regulator range")


class Params(eqx.Module):
    pendulum: Pendulum = Pendulum()
    mpa: MPA = MPA()
    controller: Controller = Controller()

    def replace(self, **kw) -> Params:
        """Return a copy with flat fields replaced, e.g. ``p.replace(sigma=-0.17, gamma=-50.0)``."""
        out = self
        for key, val in kw.items():
            owner = _owner_of(key)
            sub = getattr(out, owner)
            fields = {f: getattr(sub, f) for f in sub.__dataclass_fields__}
            fields[key] = val
            out = eqx.tree_at(lambda p, o=owner: getattr(p, o), out, type(sub)(**fields))
        return out

    def to_dict(self) -> dict:
        """Flat, JSON-ready dict of inputs and derived quantities (the params_json keys of docs/cli.md)."""
        p, a, c = self.pendulum, self.mpa, self.controller
        S1, S2, S3, S4 = _linear_coefficients_of(a)
        d = {k: float(getattr(p, k)) for k in Pendulum.__dataclass_fields__}
        d["I"] = float(p.I)
        for k in ("L0", "D0", "braid_angle", "wall", "C1", "C2", "gamma"):
            d[k] = float(getattr(a, k))
        d.update(b=float(a.b), n=float(a.n), Vr=float(a.Vr), L_tilde=float(a.L_tilde),
                 S1=S1, S2=S2, S3=S3, S4=S4, tension_model=a.tension_model, slack=a.slack,
                 S_fit=None if a.S_fit is None else [float(x) for x in a.S_fit])
        for k in Controller.__dataclass_fields__:
            d[k] = float(getattr(c, k))
        return d

    @classmethod
    def from_dict(cls, d: dict) -> Params:
        """Inverse of :meth:`to_dict`; derived keys (I, b, n, Vr, S1..S4, ...) are ignored."""
        def pick(mod):
            return {k: d[k] for k in mod.__dataclass_fields__ if k in d}

        return cls(Pendulum(**pick(Pendulum)), MPA(**pick(MPA)), Controller(**pick(Controller)))


def _linear_coefficients_of(a: MPA) -> tuple[float, float, float, float]:
    """S1..S4 of ``a`` as floats, memoised by the MPA's values (a pure function: each call of the compiled
    ``linear_coefficients`` is a device round trip, and to_dict runs on every sweep call for its store key)."""
    return _coefficients_for(tuple(float(getattr(a, f)) for f in _MPA_VALUES),
                             None if a.S_fit is None else tuple(float(x) for x in a.S_fit), a.tension_model, a.slack)


def host_params(p: Params) -> tuple[Params, tuple[float, float, float, float]]:
    """``p`` with every numeric leaf a Python float, and its S1..S4: what the physics functions need to compute
    in NumPy on the host (as the rig does), with no JAX operation per call."""
    host = Params.from_dict(p.to_dict())
    return host, _linear_coefficients_of(host.mpa)


_MPA_VALUES = ("L0", "D0", "braid_angle", "wall", "C1", "C2", "gamma")


@functools.lru_cache(maxsize=256)
def _coefficients_for(values, S_fit, tension_model, slack):
    from ._tension import linear_coefficients

    a = MPA(**dict(zip(_MPA_VALUES, values, strict=True)), S_fit=S_fit, tension_model=tension_model, slack=slack)
    return tuple(float(x) for x in linear_coefficients(a))


def _owner_of(key: str) -> str:
    for owner, mod in (("pendulum", Pendulum), ("mpa", MPA), ("controller", Controller)):
        if key in mod.__dataclass_fields__:
            return owner
    allowed = sorted(set(Pendulum.__dataclass_fields__) | set(MPA.__dataclass_fields__)
                     | set(Controller.__dataclass_fields__))
    import difflib

    close = difflib.get_close_matches(str(key), allowed, n=1, cutoff=0.6)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    raise ParameterError(f"unknown parameter {key!r}{hint}: allowed {', '.join(allowed)}")


def _cos(x):
    from ._xp import namespace

    return namespace(x).cos(x)


def _tan(x):
    from ._xp import namespace

    return namespace(x).tan(x)
