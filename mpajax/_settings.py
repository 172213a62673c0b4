"""How a run is integrated and measured: one immutable, validated settings object.

Every solver and window setting of ``simulate``, the batch and sweep engines, Lyapunov exponents and
``reproduce`` travels as one :class:`Settings` (as diffrax passes a ``PIDController`` or a ``SaveAt``):
its defaults are written here and nowhere else, it is validated once when built, and it gives the store
and cache keys. Plain Python (no JAX), so the command line builds and checks it before JAX is imported.
"""

from __future__ import annotations

import dataclasses
import math
import re
from typing import Any

import numpy as np

__all__ = ["Settings", "SettingsError", "FIELDS", "SOLVERS", "METHODS", "FIXED_STEP", "DEFAULT_WINDOW", "WINDOW_LENGTH"]

SOLVERS = ("tsit5", "dopri5", "dopri8", "kvaerno5")  # diffrax solvers by name (_simulate.make_solver)
METHODS = ("adaptive", "rk4")  # adaptive: the diffrax solve of simulate; rk4: the fixed-step map kernel
FIXED_STEP = 0.025  # s, rk4's default step (its accuracy: docs/sweep.md, "Fixed-step maps")
DEFAULT_WINDOW = (70.0, 80.0)  # s, the paper's steady-state window (Sec. 3.2)
WINDOW_LENGTH = 10.0  # s, the window of a run shorter than DEFAULT_WINDOW's end: its last 10 s
MAX_STEPS_LIMIT = 2**31 - 1  # diffrax counts steps in int32

FIELDS = ("t_final", "window", "dt", "method", "step", "solver", "rtol", "atol", "max_steps", "dt0", "two_phase")


class SettingsError(ValueError):
    """A setting out of its range: ``field`` names it, ``value`` is what was given and ``reason`` what is allowed.
    A reason may name another setting as ``<field=value>``; ``words(name, sep)`` renders the message with a
    function that names a setting and its value (the command line passes one that writes its flags)."""

    def __init__(self, field: str, value, reason: str):
        self.field, self.value, self.reason = field, value, reason
        super().__init__(self.words())

    def words(self, name=None, sep: str = " = ") -> str:
        name = name or (lambda field, value: f"{field} {value!r}")
        reason = re.sub(r"<(\w+)=(\w+)>", lambda m: name(m.group(1), m.group(2)), self.reason)
        if isinstance(self.value, bool):  # a switch: its name says it all
            return f"{name(self.field, None).split()[0]}: {reason}"
        return f"{name(self.field, None).split()[0]}{sep}{_show(self.value)}: {reason}"


def _show(value) -> str:
    if isinstance(value, float | np.floating):
        return f"{float(value):g}"
    if isinstance(value, tuple | list) and all(isinstance(v, int | float) for v in value):
        return "(" + ", ".join(f"{v:g}" for v in value) + ")"
    return repr(value)


def default_window(t_final: float) -> tuple[float, float]:
    """The paper's 70-80 s window, or the last WINDOW_LENGTH s of a run that ends before 80 s."""
    if t_final >= DEFAULT_WINDOW[1]:
        return DEFAULT_WINDOW
    return (max(0.0, t_final - WINDOW_LENGTH), float(t_final))


def _real(field: str, value, what: str) -> float:
    """``value`` as a finite float, or a SettingsError saying it must be ``what``."""
    if isinstance(value, bool | str | bytes) or np.ndim(value) != 0:
        raise SettingsError(field, value, f"must be {what}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise SettingsError(field, value, f"must be {what}") from None
    if not math.isfinite(v):
        raise SettingsError(field, value, f"must be {what}")
    return v


@dataclasses.dataclass(frozen=True, eq=True)
class Settings:
    """Solver and window settings of a run (immutable; validated when built).

    t_final    duration, s (> 0)
    window     (start, end) of the steady-state metrics, s, 0 <= start < end <= t_final; default the paper's
               70-80 s, or the last 10 s of a shorter run
    dt         sample interval of a trajectory and of the window, s, in (0, t_final]
    method     "adaptive" (the diffrax solve of ``simulate``: ``solver``, ``rtol``, ``atol``, ``dt0``,
               ``max_steps``) or "rk4" (the sweep's fixed-step kernel, steps of ``step`` s)
    step       rk4's step, s, in (0, t_final]; default FIXED_STEP; only with method "rk4"
    solver     diffrax solver name (SOLVERS)
    rtol/atol  tolerances of the adaptive step controller, in (0, 1) (atol in the state's units)
    max_steps  most steps of one solve (an integer >= 1)
    dt0        the adaptive solve's first step, s, in (0, t_final]
    two_phase  adaptive sweeps only: solve to the window start saving nothing, then the window (faster; not
               bit-equal to ``simulate``: docs/sweep.md); ignored when the window starts at 0

    ``replace(**changes)`` derives a new object from the values given (so ``Settings(t_final=20)
    .replace(t_final=30)`` moves a default window with it); ``to_dict()`` is the form recorded in files and
    store keys, ``from_dict`` reads it back.
    """

    t_final: float = 80.0
    window: tuple[float, float] | None = None
    dt: float = 0.01
    method: str = "adaptive"
    step: float | None = None
    solver: str = "tsit5"
    rtol: float = 1e-8
    atol: float = 1e-9
    max_steps: int = 2**20
    dt0: float = 1e-3
    two_phase: bool = False
    _given: tuple = dataclasses.field(default=(), repr=False, compare=False)

    def __post_init__(self):
        given = {f: getattr(self, f) for f in FIELDS}
        if not self._given:
            object.__setattr__(self, "_given", tuple(sorted(given.items(), key=lambda kv: FIELDS.index(kv[0]))))
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 - frozen: normalise in place once
        seconds = "a finite number of seconds > 0"
        t_final = _real("t_final", self.t_final, seconds)
        if not t_final > 0:
            raise SettingsError("t_final", self.t_final, f"must be {seconds}")
        set_("t_final", t_final)
        window = default_window(t_final) if self.window is None else self.window
        try:
            w0, w1 = window
        except (TypeError, ValueError):
            raise SettingsError("window", window, "must be (start, end) in seconds") from None
        w0, w1 = _real("window", w0, "(start, end) in seconds"), _real("window", w1, "(start, end) in seconds")
        if not 0 <= w0 < w1 <= t_final:
            raise SettingsError("window", (w0, w1), f"need 0 <= start < end <= t_final = {t_final:g} s")
        set_("window", (w0, w1))
        for name in ("dt", "dt0"):
            v = _real(name, getattr(self, name), seconds)
            if not 0 < v <= t_final:
                raise SettingsError(name, v, f"must be in (0, t_final = {t_final:g}] s")
            set_(name, v)
        method = str(self.method).lower()
        if method not in METHODS:
            raise SettingsError("method", self.method, f"not a method: allowed {', '.join(METHODS)}")
        set_("method", method)
        solver = str(self.solver).lower()
        if solver not in SOLVERS:
            raise SettingsError("solver", self.solver, f"not a solver: allowed {', '.join(SOLVERS)}")
        set_("solver", solver)
        for name in ("rtol", "atol"):
            tol = _real(name, getattr(self, name), "a number in (0, 1)")
            if not 0 < tol < 1:
                raise SettingsError(name, tol, "must be in (0, 1)")
            set_(name, tol)
        ms = self.max_steps
        if isinstance(ms, bool) or not isinstance(ms, int | np.integer) or not 1 <= ms <= MAX_STEPS_LIMIT:
            raise SettingsError("max_steps", ms, f"must be an integer in [1, {MAX_STEPS_LIMIT}]")
        set_("max_steps", int(ms))
        if method == "adaptive":
            if self.step is not None:
                raise SettingsError("step", self.step, "only with <method=rk4> (the adaptive method sets its own "
                                    "steps)")
        else:
            step = FIXED_STEP if self.step is None else _real("step", self.step, seconds)
            if not 0 < step <= t_final:
                raise SettingsError("step", step, f"must be in (0, t_final = {t_final:g}] s")
            set_("step", step)
            if self.two_phase:
                raise SettingsError("two_phase", True, "an option of <method=adaptive> only")
        set_("two_phase", bool(self.two_phase) and w0 > 0)

    # -- deriving ---------------------------------------------------------------------------------------------
    @property
    def given(self) -> dict[str, Any]:
        """The values this object was built from (None where a default was taken)."""
        return dict(self._given)

    def replace(self, **changes) -> Settings:
        """A new Settings from the values given to this one, updated by ``changes`` (None: the default)."""
        unknown = sorted(set(changes) - set(FIELDS))
        if unknown:
            raise SettingsError(unknown[0], changes[unknown[0]], f"not a setting: allowed {', '.join(FIELDS)}")
        given = self.given | changes
        defaults = {f.name: f.default for f in dataclasses.fields(Settings) if f.name in FIELDS}
        return Settings(**{k: defaults[k] if v is None and defaults[k] is not None else v
                           for k, v in given.items()})

    @classmethod
    def build(cls, settings: Settings | None = None, **changes) -> Settings:
        """``settings`` (default ``Settings()``) with the changes that are not None: the one way a function's
        convenience keywords (``simulate(p, t_final=10, rtol=1e-10)``) become settings."""
        base = cls() if settings is None else settings
        if not isinstance(base, Settings):
            raise TypeError(f"settings must be a mpajax.Settings, not {type(base).__name__}")
        changes = {k: v for k, v in changes.items() if v is not None}
        return base.replace(**changes) if changes else base

    # -- what it means ----------------------------------------------------------------------------------------
    @property
    def fixed(self) -> bool:
        """Whether the run takes fixed steps (the rk4 map kernel) rather than the adaptive solve."""
        return self.method != "adaptive"

    def sample_times(self) -> np.ndarray:
        """The sample grid of a trajectory: 0, dt, 2 dt, ... <= t_final (the last one clipped to t_final)."""
        n = int(round(self.t_final / self.dt))
        ts = np.linspace(0.0, n * self.dt, n + 1)
        return np.minimum(ts[ts <= self.t_final * (1 + 1e-12)], self.t_final)

    def window_times(self) -> np.ndarray:
        """The samples of the trajectory grid inside the window (at least 3): the entries of
        ``sample_times()`` there, bit for bit, built from the window's indices alone (a long run's whole grid
        would not fit in memory)."""
        n = int(round(self.t_final / self.dt))
        stop = n * self.dt
        step = stop / n  # as np.linspace(0, stop, n + 1) spaces its points; its last one is stop itself
        w0, w1 = self.window
        i0, i1 = max(0, math.ceil(w0 / step) - 1), min(n, math.floor(w1 / step) + 1)
        ts = np.arange(i0, i1 + 1, dtype=float) * step
        if i1 == n:
            ts[-1] = stop
        ts = ts[(ts <= self.t_final * (1 + 1e-12)) & (ts >= w0) & (ts <= w1)]
        if ts.size < 3:
            raise SettingsError("window", self.window, f"holds {ts.size} samples at dt = {self.dt:g} s: need at "
                                "least 3")
        return ts

    def n_samples(self) -> int:
        """Samples of a trajectory (``sample_times().size``) without building them."""
        n = int(round(self.t_final / self.dt))
        return n + 1 if n * self.dt <= self.t_final * (1 + 1e-12) else n

    def n_window_samples(self) -> int:
        """Samples in the window, without building them (within one of ``window_times().size``)."""
        return int(math.floor((self.window[1] - self.window[0]) / self.dt + 1e-9)) + 1

    def n_steps(self) -> int:
        """Steps of one fixed-step run (of the largest step <= ``step`` that divides t_final); for the adaptive
        method, the most it may take (``max_steps``)."""
        if not self.fixed:
            return self.max_steps
        return int(math.ceil(self.t_final / self.step - 1e-9))

    # -- files and keys ---------------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form recorded in sweep files and store specs. Optional entries appear only when set, so
        the keys of default runs do not change when an option is added."""
        out = {"t_final": self.t_final, "window": list(self.window), "dt": self.dt, "solver": self.solver,
               "rtol": self.rtol, "atol": self.atol, "max_steps": self.max_steps}
        if self.two_phase:
            out["two_phase"] = True
        if self.fixed:
            out.update(method=self.method, step=self.step)
        if self.dt0 != Settings.dt0:
            out["dt0"] = self.dt0
        return out

    @classmethod
    def from_dict(cls, d: dict) -> Settings:
        """The inverse of ``to_dict`` (a file's recorded settings)."""
        d = dict(d)
        if "window" in d and d["window"] is not None:
            d["window"] = tuple(d["window"])
        unknown = sorted(set(d) - set(FIELDS))
        if unknown:
            raise SettingsError(unknown[0], d[unknown[0]], f"not a setting: allowed {', '.join(FIELDS)}")
        return cls(**d)

    def describe(self) -> str:
        """How the cells were integrated, in words (for reports and figure notes)."""
        if self.fixed:
            return f"fixed-step {self.method.upper()} (step {self.step:g} s)"
        return f"adaptive {self.solver.capitalize()} (rtol {self.rtol:g}, atol {self.atol:g})"
