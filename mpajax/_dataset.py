"""A sweep file as a labelled data set: arrays on the (phi0, omega, sigma) grid with coordinates, units,
category names and the parameters that made it (``mpajax.load_sweep``).

``SweepData`` keeps the plain dict access the rest of the code uses (``res["mode"]``, ``"motion" in res``,
``res | {...}``) and adds attribute access, ``.to_xarray()`` and ``.to_dataframe()`` (optional extra
``mpajax[data]``: xarray, pandas).
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # optional extra `data`
    import pandas
    import xarray

__all__ = ["SweepData", "load_sweep", "DIMS"]

DIMS = ("phi0", "omega", "sigma")  # the array layout of every sweep file (mpajax._sweep.AXES)
_COORD_UNITS = {"phi0": "rad", "omega": "rad/s", "sigma": "rad s^-1 N^-1"}
_UNITS = {"phi_mean": "rad", "phi_mean_raw": "rad", "phi_bar": "rad", "phi_R": "1", "amplitude": "rad",
          "n_peaks": "1", "swing": "rad", "posture": "rad", "speed1": "rad/s", "speed2": "rad/s",
          "alternation": "1", "speed_cv": "1", "eq9_residual": "rad/s", "peak_spread": "1", "stopped": "bool",
          "t_end": "s", "divergence": "code", "result": "code", "num_steps": "1", "diverged": "bool",
          "mode": "code", "motion": "code", "region": "code"}
_DESCRIPTIONS = {
    "phi_mean": "the paper's average phase difference: plain mean of (phi1 - phi2) mod 2 pi over the window",
    "phi_mean_raw": "plain mean of (phi1 - phi2) mod 2 pi without the pin-at-0 rule",
    "phi_bar": "circular mean of phi1 - phi2 over the window",
    "phi_R": "resultant length of phi over the window (1: locked)",
    "amplitude": "mean of the local maxima of theta over the window",
    "swing": "(max - min) / 2 of theta over the window",
    "mode": "mode label (docs/sweep.md, mode rule)",
    "motion": "motion label of phi (docs/sweep.md, motion label)",
    "region": "the paper's region label",
    "divergence": "divergence cause code (cause_names)",
}
_INFO = ("params_json", "sweep_json", "summary_json")


class SweepData(Mapping):
    """One sweep (``mpajax sweep`` / ``mpajax.sweep`` file) with its labels.

    Attributes
    ----------
    coords : dict[str, ndarray]
        ``phi0`` (rad), ``omega`` (rad/s), ``sigma`` (rad s^-1 N^-1): the grid axes, in that order.
    data : dict[str, ndarray]
        Every array shaped (phi0, omega, sigma) or with more trailing axes: the window metrics
        (``phi_mean``, ``phi_bar``, ``amplitude``, ...), ``mode``, ``motion``, ``diverged``, ...
    categories : dict[str, list[str]]
        Names of the integer codes of ``mode``, ``motion`` (and any other ``X`` stored beside ``X_names``).
    units : dict[str, str]
        Unit of every coordinate and array ("1": dimensionless, "code": an index into ``categories``).
    params : dict
        The base parameters of every cell (``mpajax.Params.from_dict(ds.params)`` rebuilds them).
    settings : dict
        The solve and window settings (t_final, window, dt, solver, tolerances).

    ``ds["mode"]``, ``"phi_mean" in ds``, ``ds | {...}`` (a plain dict) work as on the dict the file holds;
    ``ds.phi_mean`` is ``ds["phi_mean"]``. ``ds.to_xarray()`` gives a labelled ``xarray.Dataset``, so
    ``ds.to_xarray().phi_mean.sel(phi0=np.pi / 2, method="nearest").plot()`` draws a map.
    """

    def __init__(self, arrays: Mapping[str, Any], path: str | Path | None = None):
        self._raw = dict(arrays)
        self.path = None if path is None else Path(path)
        missing = [d for d in DIMS if d not in self._raw]
        if missing:
            where = f"{self.path}: " if self.path else ""
            raise ValueError(f"{where}not a sweep file: no coordinate {', '.join(missing)} "
                             f"(a sweep file holds {', '.join(DIMS)} and arrays shaped by them)")
        self.coords = {d: np.asarray(self._raw[d], dtype=float) for d in DIMS}
        shape = tuple(c.size for c in self.coords.values())
        # X_names names the codes of X; the divergence codes are named by cause_names
        self.categories = {("divergence" if k == "cause_names" else k[:-6]): [str(x) for x in np.asarray(v).ravel()]
                           for k, v in self._raw.items() if k.endswith("_names")}
        self.data = {k: np.asarray(v) for k, v in self._raw.items()
                     if k not in DIMS and not k.endswith("_names") and k not in _INFO
                     and np.ndim(v) >= 3 and np.shape(v)[:3] == shape}
        self.params = json.loads(str(self._raw["params_json"])) if "params_json" in self._raw else {}
        info = json.loads(str(self._raw["sweep_json"])) if "sweep_json" in self._raw else {}
        self.settings = dict(info.get("settings", {}))
        self.units = {**_COORD_UNITS, **{k: _UNITS.get(k, "") for k in self.data}}

    # -- the dict the file holds ------------------------------------------------------------------------
    def __getitem__(self, key: str):
        return self._raw[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._raw)

    def __len__(self) -> int:
        return len(self._raw)

    def __or__(self, other: Mapping) -> dict:
        return {**self._raw, **other}

    def __getattr__(self, name: str):
        raw = self.__dict__.get("_raw")
        if raw is not None and name in raw:
            return raw[name]
        raise AttributeError(f"{type(self).__name__} has no array {name!r}; arrays: {', '.join(sorted(raw or {}))}")

    def __repr__(self) -> str:
        shape = " x ".join(f"{d} {c.size}" for d, c in self.coords.items())
        src = f" from {self.path}" if self.path else ""
        return f"<SweepData{src}: {shape}; arrays {', '.join(self.data)}>"

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(c.size for c in self.coords.values())

    def labels(self, key: str) -> np.ndarray:
        """The names of a categorical array's codes, e.g. ``ds.labels("mode")`` -> array of "IIIa", ...."""
        return np.asarray(self.categories[key], dtype=object)[self.data[key]]

    # -- labelled views ---------------------------------------------------------------------------------
    def to_xarray(self) -> xarray.Dataset:
        """An ``xarray.Dataset`` on dims (phi0, omega, sigma), units and descriptions in each variable's attrs;
        categorical codes carry ``flag_values`` / ``flag_meanings`` (CF), and the run's parameters and settings
        are JSON strings in the dataset attrs. Needs the ``data`` extra."""
        try:
            import xarray as xr
        except ImportError:
            raise ImportError("SweepData.to_xarray needs xarray: pip install 'mpajax[data]' "
                              "(or pip install xarray)") from None
        coords = {d: (d, c, {"units": _COORD_UNITS[d]}) for d, c in self.coords.items()}
        variables = {}
        for k, v in self.data.items():
            dims = DIMS + tuple(f"{k}_dim{i}" for i in range(v.ndim - 3))
            attrs = {"units": self.units.get(k, "")}
            if k in _DESCRIPTIONS:
                attrs["long_name"] = _DESCRIPTIONS[k]
            if k in self.categories:
                attrs["flag_values"] = list(range(len(self.categories[k])))
                attrs["flag_meanings"] = " ".join(self.categories[k])
            variables[k] = (dims, v, attrs)
        attrs = {"params_json": json.dumps(self.params), "settings_json": json.dumps(self.settings)}
        if self.path is not None:
            attrs["source"] = str(self.path)
        return xr.Dataset(variables, coords=coords, attrs=attrs)

    def to_dataframe(self) -> pandas.DataFrame:
        """A ``pandas.DataFrame`` with one row per cell: columns phi0, omega, sigma, every scalar per-cell array,
        and categorical columns ``mode`` / ``motion`` holding the names. Needs the ``data`` extra."""
        try:
            import pandas as pd
        except ImportError:
            raise ImportError("SweepData.to_dataframe needs pandas: pip install 'mpajax[data]' "
                              "(or pip install pandas)") from None
        grids = np.meshgrid(*self.coords.values(), indexing="ij")
        cols = {d: g.ravel() for d, g in zip(DIMS, grids, strict=True)}
        for k, v in self.data.items():
            if v.ndim != 3:
                continue  # a per-cell vector (e.g. multipliers) has no single column
            if k in self.categories:
                cols[k] = pd.Categorical.from_codes(v.ravel().astype(int), self.categories[k])
            else:
                cols[k] = v.ravel()
        return pd.DataFrame(cols)


def load_sweep(path: str | Path) -> SweepData:
    """Open a sweep file (``mpajax sweep --out FILE.npz``, ``mpajax.sweep(..., out=FILE.npz)``).

    Returns a :class:`SweepData`: the arrays shaped (phi0, omega, sigma), the coordinates, units, category
    names and the parameters, with dict access as before (``res["mode"]``) and ``.to_xarray()`` /
    ``.to_dataframe()`` when the ``data`` extra is installed. Files written before a metric or label existed
    get it derived where it can be (the motion label) and NaN where it cannot, with a warning.
    """
    from ._sweep import load_sweep as _load_raw

    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such sweep file")
    return SweepData(_load_raw(p), path=p)
