"""A sweep file as a labelled data set: arrays on the (phi0, omega, sigma) grid with coordinates, units,
category names and the parameters that made it (``mpajax.load_sweep``).

``mpajax.sweep`` returns one and ``mpajax.load_sweep`` opens one. ``SweepData`` keeps the dict access of the
dict a sweep used to return (``res["mode"]``, ``"motion" in res``, ``res["x"] = ...``, ``res | {...}``,
``np.savez(f, **res)``) and adds attribute access, ``.to_xarray()`` and ``.to_dataframe()`` (optional extra
``mpajax[data]``: xarray, pandas).

``read_sweep`` (the file's arrays as a dict, older files brought up to date) lives here, not in ``_sweep``, so
``_sweep`` can build a ``SweepData`` without an import cycle.

A sweep file is ``.npz`` (NumPy) or ``.nc`` (netCDF, through xarray: the ``data`` extra): :func:`write_sweep`
writes either from the suffix, :func:`read_arrays` reads either from the file's first bytes, and the two hold
the same arrays, dtypes and JSON records (:func:`to_netcdf`). A file that cannot be read (truncated, altered,
not a sweep file) is a :class:`SweepFileError` on one line.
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

__all__ = ["SweepData", "SweepFileError", "load_sweep", "read_sweep", "read_arrays", "write_sweep", "to_netcdf",
           "chunk_dir", "SWEEP_SUFFIXES", "DIMS"]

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
SWEEP_SUFFIXES = (".npz", ".nc")  # the sweep file formats, by the file name's suffix


class SweepFileError(ValueError):
    """A sweep or simulate file that cannot be read (one line naming the file and what is wrong)."""


def chunk_dir(out) -> Path:
    """The chunk store of the sweep file ``out``: FILE.chunks/ beside FILE.npz or FILE.nc."""
    out = Path(out)
    stem = out.name[: -len(out.suffix)] if out.suffix.lower() in SWEEP_SUFFIXES else out.name
    return out.with_name(stem + ".chunks")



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

    It is a mutable mapping, as the dict ``mpajax.sweep`` returned before: ``ds["speed_diff"] = a`` adds an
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
        """The names of a categorical array's codes, e.g. ``ds.labels("mode")`` -> array of "IIIa", ...."""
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
    """The arrays of a sweep file (.npz or .nc) as a plain dict (no checks of the layout). A file written before
    a metric or label existed gets it derived where it can be (the motion and region labels) and NaN where it
    cannot (phi_mean), with a warning. SweepFileError when the file cannot be read."""
    return upgrade(read_arrays(path), path)


def upgrade(res: dict, path) -> dict:
    """``res`` (a sweep file's arrays) with what a file written before a metric or label existed lacks."""
    from ._modes import (
        AMP_REGION_NAMES,
        MOTION_NAMES,
        REGION_NAMES,
        classify_amp_region,
        classify_motion,
        classify_region,
    )

    has_phi_mean = "phi_mean" in res
    if not has_phi_mean and "phi_bar" in res:
        # A file written before phi_mean (the paper's plain mean) cannot give it: it needs the window's
        # samples. NaN, never a stand-in such as phi_bar; rerun the sweep to fill it.
        warnings.warn(f"{path}: written before phi_mean existed; phi_mean and phi_mean_raw are NaN "
                      "(rerun the sweep to compute them)", stacklevel=3)
        for k in ("phi_mean", "phi_mean_raw"):
            res[k] = np.full(np.shape(res["phi_bar"]), np.nan)
    if "motion" not in res and "sweep_json" in res:  # a file written before the motion label: derive it
        w0, w1 = json.loads(res["sweep_json"])["settings"]["window"]
        res["motion"] = classify_motion(res, w1 - w0)
        res["motion_names"] = np.array(MOTION_NAMES)
    need = ("phi_mean", "alternation", "amplitude", "divergence", "result", "omega", "sigma")
    if "region" not in res and has_phi_mean and all(k in res for k in need):  # a file written before the region labels
        res["region"] = classify_region(res)
        res["amp_region"] = classify_amp_region(res, res["omega"], res["sigma"])
        res["region_names"], res["amp_region_names"] = np.array(REGION_NAMES), np.array(AMP_REGION_NAMES)
    return res


# -- files ------------------------------------------------------------------------------------------------
_NPZ, _NC3, _HDF5 = b"PK", b"CDF", b"\x89HDF\r\n\x1a\n"  # a zip archive; netCDF classic; netCDF-4 (HDF5)


def read_arrays(path: str | Path) -> dict:
    """Every array of an ``.npz`` or netCDF file written by mpajax (the format from the file's first bytes,
    not its name), 0-d strings as ``str``; SweepFileError (one line) for a file that is missing, not a
    regular file, truncated, altered or of another format."""
    from ._io import InputError, check_input

    path = Path(path)
    try:
        check_input(path, str(path))
        with open(path, "rb") as fh:
            head = fh.read(8)
    except InputError as e:
        raise SweepFileError(str(e)) from None
    except OSError as e:
        raise SweepFileError(f"{path}: cannot be read ({e.strerror or type(e).__name__})") from None
    if head.startswith(_NC3) or head.startswith(_HDF5):
        return _read_netcdf(path)
    if not head.startswith(_NPZ):
        raise SweepFileError(f"{path}: not a readable .npz or netCDF file ({'empty' if not head else 'unknown format'}"
                             "): give a file of `mpajax sweep --out` or `mpajax simulate --out`")
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: (str(z[k]) if z[k].dtype.kind == "U" and z[k].ndim == 0 else z[k]) for k in z.files}
    except Exception as e:  # noqa: BLE001 - truncated, a flipped byte (BadZipFile, zlib.error, a bad header): one line
        raise SweepFileError(f"{path}: not a readable .npz, truncated or altered ({type(e).__name__}: "
                             f"{_first_line(e)})") from None


def _first_line(e: Exception) -> str:
    text = str(e).strip()
    return text.splitlines()[0][:200] if text else "no detail"


def write_sweep(path, res: Mapping) -> None:
    """Write a sweep's arrays to ``path`` atomically (whole or not at all): netCDF for a ``.nc`` name
    (:func:`to_netcdf`), else ``.npz``."""
    from ._io import atomic_path

    arrays = {k: np.asarray(v) for k, v in res.items()}
    if Path(path).suffix.lower() == ".nc":
        ds = to_netcdf(arrays)  # before the temporary exists: a missing xarray leaves nothing
        with atomic_path(path) as tmp:
            ds.to_netcdf(tmp, engine="scipy", format="NETCDF3_64BIT")
        return
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)


def _xarray(what: str):
    try:
        import xarray as xr
    except ImportError:
        raise SweepFileError(f"{what} needs xarray: pip install 'mpajax[data]' (or pip install xarray)") from None
    return xr


# netCDF classic (what scipy writes, so no library beyond xarray is needed) has no bool, int64 or unsigned
# type and no string arrays: those are stored as the nearest type that holds them, with the original dtype in
# the variable's "mpajax_dtype" attribute, and string arrays as JSON in the file's "mpajax_strings".
_NC_TYPES = {"b": "int8", "i1": "int8", "i2": "int16", "i4": "int32", "u1": "int16", "u2": "int32"}


def to_netcdf(res: Mapping):
    """The ``xarray.Dataset`` that a ``.nc`` sweep file holds: every array of ``res`` (grid arrays on dims
    phi0, omega, sigma with units, descriptions and CF ``flag_values`` / ``flag_meanings`` for the labels;
    any other array on its own dims), the JSON records as file attributes; :func:`read_arrays` gives ``res``
    back, dtypes included."""
    xr = _xarray("a netCDF sweep file")
    res = {k: np.asarray(v) for k, v in res.items()}
    missing = [d for d in DIMS if d not in res]
    if missing:
        raise ValueError(f"not a sweep: no coordinate {', '.join(missing)}")
    grid = tuple(res[d].size for d in DIMS)
    names = {k[:-6] if k != "cause_names" else "divergence": [str(x) for x in v.ravel()]
             for k, v in res.items() if k.endswith("_names") and v.dtype.kind in "US"}
    variables, strings, attrs = {}, {}, {"Conventions": "CF-1.8", "source": "mpajax sweep"}
    coords = {d: (d, res[d].astype(float), {"units": _COORD_UNITS[d]}) for d in DIMS}
    for k, v in res.items():
        if k in DIMS:
            continue
        if v.dtype.kind in "US":
            if v.ndim == 0:
                attrs[k] = str(v)
            else:
                strings[k] = {"shape": list(v.shape), "values": [str(x) for x in v.ravel()]}
            continue
        if v.dtype.kind not in "biuf":
            raise ValueError(f"{k}: a {v.dtype} array has no netCDF form")
        stored, a = _nc_dtype(k, v)
        on_grid = v.ndim >= 3 and v.shape[:3] == grid
        dims = (DIMS if on_grid else ()) + tuple(f"{k}_dim{i}" for i in range(3 if on_grid else 0, v.ndim))
        va = {"mpajax_dtype": v.dtype.str}
        if on_grid:
            va["units"] = _UNITS.get(k, "")
            if k in _DESCRIPTIONS:
                va["long_name"] = _DESCRIPTIONS[k]
            if k in names:
                va["flag_values"] = np.arange(len(names[k]), dtype=stored)
                va["flag_meanings"] = " ".join(n.replace(" ", "_") for n in names[k])
        variables[k] = (dims, a.astype(stored), va)
    attrs["mpajax_strings"] = json.dumps(strings)
    ds = xr.Dataset(variables, coords=coords, attrs=attrs)
    for var in ds.variables.values():
        var.encoding["_FillValue"] = None  # the values as they are: NaN stays NaN, no masking on read
    return ds


def _nc_dtype(k: str, v: np.ndarray):
    """(netCDF classic dtype, the array to store) for ``v``."""
    if v.dtype.kind == "f":
        return ("float32" if v.dtype.itemsize == 4 else "float64"), v.astype(np.float64 if v.dtype.itemsize != 4
                                                                           else np.float32)
    code = "b" if v.dtype.kind == "b" else f"{v.dtype.kind}{v.dtype.itemsize}"
    if code in _NC_TYPES:
        return _NC_TYPES[code], v
    if v.size == 0 or (v.min() >= np.iinfo(np.int32).min and v.max() <= np.iinfo(np.int32).max):
        return "int32", v  # int64 and wider unsigned counts that fit
    return "float64", v  # beyond int32: exact up to 2^53


def _read_netcdf(path: Path) -> dict:
    xr = _xarray(f"{path}: reading netCDF")
    try:
        with xr.open_dataset(path, decode_cf=False, mask_and_scale=False, decode_times=False) as ds:
            ds.load()
            out = {}
            for k, var in ds.variables.items():
                a = np.asarray(var.values)
                dt = var.attrs.get("mpajax_dtype")
                out[str(k)] = a.astype(np.dtype(dt)) if dt else a
            strings = json.loads(ds.attrs.get("mpajax_strings", "{}"))
            for k, a in ds.attrs.items():
                if k not in ("Conventions", "source", "mpajax_strings") and isinstance(a, str):
                    out[k] = a
    except SweepFileError:
        raise
    except Exception as e:  # noqa: BLE001 - truncated, altered, a format no installed engine reads: one line
        hint = " (netCDF-4 files need netCDF4 or h5netcdf: pip install h5netcdf)" if "backend" in str(e) else ""
        raise SweepFileError(f"{path}: not a readable netCDF file ({type(e).__name__}: {_first_line(e)}){hint}") \
            from None
    for k, spec in strings.items():
        out[k] = np.array(spec["values"]).reshape(spec["shape"])
    return out


def load_sweep(path: str | Path) -> SweepData:
    """Open a sweep file (``mpajax sweep --out FILE.npz``, ``mpajax.sweep(..., out=FILE.npz)``).

    Returns a :class:`SweepData`, the same object ``mpajax.sweep`` returns: the arrays shaped (phi0, omega,
    sigma), the coordinates, units, category names and the parameters, with dict access (``res["mode"]``)
    and ``.to_xarray()`` / ``.to_dataframe()`` when the ``data`` extra is installed. Files written before a
    metric or label existed get it derived where it can be (the motion label) and NaN where it cannot, with
    a warning.
    """
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such sweep file")
    return SweepData(read_sweep(p), path=p)
