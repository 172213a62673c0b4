"""A sweep file as a labelled data set: arrays on the (phi0, omega, sigma) grid with coordinates, units,
category names and the parameters that made it (``mpajax.load_sweep``).

``mpajax.sweep`` returns one and ``mpajax.load_sweep`` opens one. ``SweepData`` is a mapping of the file's
arrays (``res["region"]``, ``"motion" in res``, ``res["x"] = ...``, ``res | {...}``, ``np.savez(f, **res)``)
with attribute access, ``.to_xarray()`` and ``.to_dataframe()`` (optional extra ``mpajax[data]``: xarray,
pandas).

``read_sweep`` (the file's arrays as a dict, a file of an older version brought up to date) lives here, not in
``_sweep``, so ``_sweep`` can build a ``SweepData`` without an import cycle.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Iterator, Mapping, MutableMapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # optional extra `data`
    import pandas
    import xarray

__all__ = ["SweepData", "load_sweep", "read_sweep", "DIMS"]

DIMS = ("phi0", "omega", "sigma")  # the array layout of every sweep file (mpajax._sweep.AXES)
_COORD_UNITS = {"phi0": "rad", "omega": "rad/s", "sigma": "rad s^-1 N^-1"}
_UNITS = {"phi_mean": "rad", "phi_mean_raw": "rad", "phi_bar": "rad", "phi_R": "1", "amplitude": "rad",
          "n_peaks": "1", "swing": "rad", "posture": "rad", "speed1": "rad/s", "speed2": "rad/s",
          "alternation": "1", "speed_cv": "1", "eq9_residual": "rad/s", "peak_spread": "1", "stopped": "bool",
          "t_end": "s", "divergence": "code", "result": "code", "num_steps": "1", "diverged": "bool",
          "mode": "code", "motion": "code", "region": "code", "amp_region": "code"}
_DESCRIPTIONS = {
    "phi_mean": "the paper's average phase difference: plain mean of (phi1 - phi2) mod 2 pi over the window",
    "phi_mean_raw": "plain mean of (phi1 - phi2) mod 2 pi without the pin-at-0 rule",
    "phi_bar": "circular mean of phi1 - phi2 over the window",
    "phi_R": "resultant length of phi over the window (1: locked)",
    "amplitude": "mean of the local maxima of theta over the window",
    "swing": "(max - min) / 2 of theta over the window",
    "mode": "mode-rule label on the circular mean (docs/sweep.md, mode rule)",
    "motion": "motion label of phi (docs/sweep.md, motion label)",
    "region": "the paper's region label (Fig. 6a) on the plain mean phi_mean",
    "amp_region": "the paper's amplitude region (Fig. 6b)",
    "divergence": "divergence cause code (cause_names)",
}
_INFO = ("params_json", "sweep_json", "summary_json")



def map_settings(res) -> dict:
    """The solver settings a sweep file records (its ``sweep_json``): method ("adaptive" when the file names
    none), step (rk4) or rtol/atol (adaptive), t_final; {"method": "adaptive"} for a file that records none."""
    s = json.loads(str(res["sweep_json"]))["settings"] if "sweep_json" in res else {}
    return {"method": "adaptive"} | s

class SweepData(MutableMapping):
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

    It is a mutable mapping, as a dict of the file's arrays is: ``ds["speed_diff"] = a`` adds an
    array (shaped like the grid, it joins ``data`` and the xarray / pandas views); ``coords``, ``data``,
    ``categories``, ``params`` and ``settings`` are views of the arrays, recomputed on every access. A
    coordinate cannot be deleted, and one can only be replaced by an array of the same length.
    """

    def __init__(self, arrays: Mapping[str, Any], path: str | Path | None = None):
        self._raw = dict(arrays)
        self.path = None if path is None else Path(path)
        missing = [d for d in DIMS if d not in self._raw]
        if missing:
            raise ValueError(f"{self._where()}not a sweep file: no coordinate {', '.join(missing)} "
                             f"(a sweep file holds {', '.join(DIMS)} and arrays shaped by them)")

    def _where(self) -> str:
        return f"{self.path}: " if self.path else ""

    # -- views of the arrays ----------------------------------------------------------------------------
    @property
    def coords(self) -> dict[str, np.ndarray]:
        return {d: np.asarray(self._raw[d], dtype=float) for d in DIMS}

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(np.size(self._raw[d]) for d in DIMS)

    @property
    def categories(self) -> dict[str, list[str]]:
        # X_names names the codes of X; the divergence codes are named by cause_names
        return {("divergence" if k == "cause_names" else k[:-6]): [str(x) for x in np.asarray(v).ravel()]
                for k, v in self._raw.items() if k.endswith("_names")}

    @property
    def data(self) -> dict[str, np.ndarray]:
        shape = self.shape
        return {k: np.asarray(v) for k, v in self._raw.items()
                if k not in DIMS and not k.endswith("_names") and k not in _INFO
                and np.ndim(v) >= 3 and np.shape(v)[:3] == shape}

    @property
    def params(self) -> dict:
        return json.loads(str(self._raw["params_json"])) if "params_json" in self._raw else {}

    @property
    def settings(self) -> dict:
        info = json.loads(str(self._raw["sweep_json"])) if "sweep_json" in self._raw else {}
        return dict(info.get("settings", {}))

    @property
    def units(self) -> dict[str, str]:
        return {**_COORD_UNITS, **{k: _UNITS.get(k, "") for k in self.data}}

    # -- the dict the file holds ------------------------------------------------------------------------
    def __getitem__(self, key: str):
        return self._raw[key]

    def __setitem__(self, key: str, value) -> None:
        if key in DIMS and np.size(value) != np.size(self._raw[key]):
            raise ValueError(f"{self._where()}coordinate {key} has {np.size(self._raw[key])} values; "
                             f"a replacement needs as many, got {np.size(value)}")
        self._raw[key] = value

    def __delitem__(self, key: str) -> None:
        if key in DIMS:
            raise KeyError(f"{key} is a coordinate of the sweep ({', '.join(DIMS)}); it cannot be deleted")
        del self._raw[key]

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
        shape = " x ".join(f"{d} {n}" for d, n in zip(DIMS, self.shape, strict=True))
        src = f" from {self.path}" if self.path else ""
        return f"<SweepData{src}: {shape}; arrays {', '.join(self.data)}>"

    def labels(self, key: str) -> np.ndarray:
        """The names of a categorical array's codes, e.g. ``ds.labels("region")`` -> array of "IIIa", ...."""
        return np.asarray(self.categories[key], dtype=object)[np.asarray(self._raw[key])]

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


def read_sweep(path: str | Path) -> dict:
    """The arrays of a sweep file as a plain dict (no checks of the layout). A file of an older version that lacks
    a metric or label gets it derived where it can be (the motion and region labels) and NaN where it cannot
    (phi_mean), with a warning; its mode-rule names are read as today's (``_modes.mode_names_of``)."""
    from ._modes import (
        AMP_REGION_NAMES,
        MOTION_NAMES,
        REGION_NAMES,
        classify_amp_region,
        classify_motion,
        classify_region,
        mode_names_of,
    )

    with np.load(path, allow_pickle=False) as z:
        res = {k: (str(z[k]) if z[k].dtype.kind == "U" and z[k].ndim == 0 else z[k]) for k in z.files}
    if "mode_names" in res:  # the mode rule's names of mpajax 0.1.0 (the paper's numerals) read as today's
        res["mode_names"] = np.array(mode_names_of(res["mode_names"]))
    has_phi_mean = "phi_mean" in res
    if not has_phi_mean and "phi_bar" in res:
        # A file without phi_mean (the paper's plain mean) cannot give it: it needs the window's samples.
        # NaN, never a stand-in such as phi_bar; rerun the sweep to fill it.
        warnings.warn(f"{path}: written before phi_mean existed; phi_mean and phi_mean_raw are NaN "
                      "(rerun the sweep to compute them)", stacklevel=3)
        for k in ("phi_mean", "phi_mean_raw"):
            res[k] = np.full(np.shape(res["phi_bar"]), np.nan)
    if "motion" not in res and "sweep_json" in res:  # a file without the motion label: derive it
        w0, w1 = json.loads(res["sweep_json"])["settings"]["window"]
        res["motion"] = classify_motion(res, w1 - w0)
        res["motion_names"] = np.array(MOTION_NAMES)
    need = ("phi_mean", "alternation", "amplitude", "divergence", "result", "omega", "sigma")
    if "region" not in res and has_phi_mean and all(k in res for k in need):  # a file without the region labels
        res["region"] = classify_region(res)
        res["amp_region"] = classify_amp_region(res, res["omega"], res["sigma"])
        res["region_names"], res["amp_region_names"] = np.array(REGION_NAMES), np.array(AMP_REGION_NAMES)
    return res


def load_sweep(path: str | Path) -> SweepData:
    """Open a sweep file (``mpajax sweep --out FILE.npz``, ``mpajax.sweep(..., out=FILE.npz)``).

    Returns a :class:`SweepData`, the same object ``mpajax.sweep`` returns: the arrays shaped (phi0, omega,
    sigma), the coordinates, units, category names and the parameters, with dict access (``res["mode"]``)
    and ``.to_xarray()`` / ``.to_dataframe()`` when the ``data`` extra is installed. A file of an older version
    that lacks a metric or label gets it derived where it can be (the motion and region labels) and NaN where it
    cannot, with a warning.
    """
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such sweep file")
    return SweepData(read_sweep(p), path=p)
