"""One loader for every parameter file and a rig log's parameters, and the precedence of a run's values.

Accepted files (JSON, or an ``.npz`` written by mpajax): a flat object of ``Params`` fields (what
``Params.to_dict`` writes, so an .npz's ``params_json``), or an object with a ``params`` object inside
(``mpajax identify --out``); a rig log's metadata line holds one under ``params``. Every value is checked:

- an unknown key is refused, naming the closest valid one (``omgea`` -> ``omega``);
- only a regular file of at most ``MAX_PARAMS_BYTES`` is read (not a folder, a device such as /dev/zero, a
  pipe), and JSON nested too deeply or with a number too large for a float is refused, not a crash;
- a number must be a JSON number (not a bool, string, list or object) and finite;
- ``S_fit`` is null or 4 numbers, ``tension_model`` one of the models, ``slack`` true or false;
- derived keys that ``to_dict`` writes (``I, b, n, Vr, L_tilde, S1..S4``) must equal what the other values
  give (they are outputs, not inputs: set ``S_fit`` to fix S1..S4);
- the values must lie in their physical ranges (``Params`` validation).

Precedence of a run's values, lowest first: built-in defaults < parameter file < preset < explicit flags.
A preset names a run of the paper (omega, sigma, phi0, A, duration) and a parameter file mostly the plant
(an identified MPA), so ``--params fitted.json --preset exp16`` runs the identified plant under the paper's
case; a flag always wins. A file that holds omega, sigma and phi0 is a whole run by itself.
"""

from __future__ import annotations

import difflib
import json
import math
from pathlib import Path

from ._params import MPA, TENSION_MODELS, Controller, ParameterError, Params, Pendulum

__all__ = ["ParamFileError", "FIELDS", "DERIVED", "check_mapping", "params_from_mapping", "load_params_file",
           "params_of_log", "resolve_run", "CONTROLLER_KEYS", "MAX_PARAMS_BYTES"]

FIELDS: tuple[str, ...] = (*Pendulum.__dataclass_fields__, *MPA.__dataclass_fields__,
                           *Controller.__dataclass_fields__)
DERIVED = ("I", "b", "n", "Vr", "L_tilde", "S1", "S2", "S3", "S4")
CONTROLLER_KEYS = ("omega", "sigma", "phi0")  # what a run needs beyond the plant
MAX_PARAMS_BYTES = 4 << 20  # a parameter file is a few kB (`identify --out` with its fit: tens of kB)
_SPECIAL = {"S_fit", "tension_model", "slack"}


class ParamFileError(ParameterError):
    """A parameter file or log that cannot be used (a ValueError; one line naming the file)."""


def _kind(v) -> str:
    return {bool: "a bool", str: "a string", list: "a list", dict: "an object", type(None): "null"}.get(
        type(v), type(v).__name__)


def _number(source: str, key: str, v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        shown = f" {v!r}" if isinstance(v, (str, bool)) and len(repr(v)) < 40 else ""
        raise ParamFileError(f"{source}: {key} must be a number (SI units), got {_kind(v)}{shown}")
    try:
        x = float(v)
    except OverflowError:  # a JSON integer beyond any float
        raise ParamFileError(f"{source}: {key} = a {len(str(abs(v)))}-digit integer must be a finite number "
                             "(SI units)") from None
    if not math.isfinite(x):
        raise ParamFileError(f"{source}: {key} = {v!r} must be a finite number")
    return x


def _suggest(key: str) -> str:
    close = difflib.get_close_matches(key, (*FIELDS, *DERIVED), n=1, cutoff=0.6)
    if not close:
        close = difflib.get_close_matches(key.lower(), [f.lower() for f in FIELDS], n=1, cutoff=0.6)
        close = [f for f in FIELDS if close and f.lower() == close[0]]
    return f" (did you mean {close[0]!r}?)" if close else ""


def check_mapping(d, source: str) -> dict:
    """The validated {field: value} of a flat parameter object (derived keys checked later, dropped)."""
    if not isinstance(d, dict):
        raise ParamFileError(f"{source}: expected a JSON object of parameters, got {_kind(d)}")
    unknown = [k for k in d if k not in FIELDS and k not in DERIVED]
    if unknown:
        named = ", ".join(f"{k!r}{_suggest(str(k))}" for k in unknown)
        raise ParamFileError(f"{source}: unknown parameter{'s' if len(unknown) > 1 else ''} {named}; allowed: "
                             f"{', '.join(FIELDS)} (SI units)")
    out = {}
    for key, v in d.items():
        if key in DERIVED:
            continue
        if key == "tension_model":
            if v not in TENSION_MODELS:
                raise ParamFileError(f"{source}: tension_model = {v!r}: allowed {', '.join(TENSION_MODELS)}")
            out[key] = v
        elif key == "slack":
            if not isinstance(v, bool):
                raise ParamFileError(f"{source}: slack must be true or false, got {_kind(v)}")
            out[key] = v
        elif key == "S_fit":
            if v is not None and not (isinstance(v, list) and len(v) == 4):
                raise ParamFileError(f"{source}: S_fit must be null or a list of 4 numbers S1..S4 "
                                     f"(m^2, m, N/m, N), got {_kind(v)}")
            out[key] = None if v is None else tuple(_number(source, f"S_fit[{i}]", x) for i, x in enumerate(v))
        else:
            out[key] = _number(source, key, v)
    return out


def params_from_mapping(d, source: str, base: Params | None = None) -> Params:
    """``base`` (default parameters) with the values of a flat parameter object, every rule checked."""
    vals = check_mapping(d, source)
    try:
        p = (base or Params()).replace(**vals)
    except ParameterError as e:
        raise ParamFileError(f"{source}: {e}") from None
    given = [k for k in DERIVED if k in d]
    if given:
        derived = p.to_dict()
        for k in given:
            v = _number(source, k, d[k])
            if not math.isclose(v, derived[k], rel_tol=1e-9, abs_tol=1e-300):
                hint = "; set S_fit to fix S1..S4" if k.startswith("S") else ""
                raise ParamFileError(f"{source}: {k} = {v:g} is derived from the other values, which give "
                                     f"{derived[k]:g}: leave it out{hint}")
    return p


def _read(path: Path, source: str):
    from ._io import check_input, read_input

    if path.suffix.lower() == ".npz":
        import numpy as np

        check_input(path, source, ParamFileError)  # np.load would wait forever on a pipe
        try:
            with np.load(path, allow_pickle=False) as z:
                if "params_json" not in z.files:
                    raise ParamFileError(f"{source}: this .npz holds no params_json (not written by mpajax?)")
                text = str(z["params_json"])
        except ParamFileError:
            raise
        except Exception as e:  # noqa: BLE001 - any unreadable archive gets one line
            raise ParamFileError(f"{source}: not a readable .npz ({type(e).__name__}: {e})") from None
    else:
        raw = read_input(path, source, MAX_PARAMS_BYTES, ParamFileError)
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError:
            raise ParamFileError(f"{source}: not a text (JSON) file") from None
    try:
        return json.loads(text, parse_constant=lambda c: _bad_constant(source, c))
    except json.JSONDecodeError as e:
        raise ParamFileError(f"{source}: not valid JSON ({e})") from None
    except ParamFileError:
        raise
    except RecursionError:
        raise ParamFileError(f"{source}: JSON nested too deeply (a parameter file is one flat object)") from None
    except ValueError as e:  # an integer of more digits than Python converts (sys.get_int_max_str_digits)
        raise ParamFileError(f"{source}: not a usable JSON number ({e.args[0].split(';')[0]})") from None


def _bad_constant(source, c):
    raise ParamFileError(f"{source}: {c} is not a number in strict JSON (use a finite number)")


def load_params_file(path, source: str | None = None) -> tuple[Params, frozenset[str]]:
    """(Params, the fields the file set) of a parameter file; ParamFileError (one line) when it is bad.

    ``source`` names the file in errors (default: the path)."""
    path = Path(path)
    source = source or str(path)
    d = _read(path, source)
    if isinstance(d, dict) and "params" in d:
        if not isinstance(d["params"], dict):
            raise ParamFileError(f"{source}: 'params' must be an object of parameters, got {_kind(d['params'])}")
        inside = [k for k in d if k in FIELDS]
        if inside:
            raise ParamFileError(f"{source}: {inside[0]!r} is beside 'params', not inside it: move it into 'params'")
        d = d["params"]
    p = params_from_mapping(d, source)
    return p, frozenset(k for k in d if k in FIELDS)


def params_of_log(meta: dict, source: str) -> Params:
    """The parameters a rig log was run with (its metadata's ``params``), every rule checked.

    A log without them is refused rather than read against the defaults."""
    if not isinstance(meta, dict) or "params" not in meta:
        raise ParamFileError(f"{source}: the log's metadata holds no 'params' (not written by `mpajax rig`?): "
                             "give the parameters it ran with, --params FILE")
    return params_from_mapping(meta["params"], f"{source}: metadata 'params'")


def resolve_run(*, file: tuple[Params, frozenset] | None = None, preset: str | None = None,
                flags: dict | None = None, need_controller: bool = True,
                flag_names: str = "--omega, --sigma and --phi0") -> tuple[Params, float | None]:
    """A run's Params and duration from its layers, lowest first: defaults < ``file`` (from
    :func:`load_params_file`) < ``preset`` < ``flags`` ({field: value}, None entries ignored).

    ``need_controller``: omega, sigma and phi0 must each come from the file, the preset or a flag
    (ParamFileError naming what is missing otherwise). Returns (params, the preset's t_final or None).
    """
    from ._presets import PRESETS

    params, given = (Params(), frozenset()) if file is None else file
    t_final = None
    if preset is not None:
        if preset not in PRESETS:
            raise ParamFileError(f"unknown preset {preset!r}: allowed {', '.join(PRESETS)}")
        spec = dict(PRESETS[preset])
        t_final = spec.pop("t_final")
        params = params.replace(**spec)
        given = given | set(spec)
    flags = {k: v for k, v in (flags or {}).items() if v is not None}
    if need_controller:
        missing = [k for k in CONTROLLER_KEYS if k not in given and k not in flags]
        if missing:
            raise ParamFileError(f"give --preset NAME, a --params file that holds omega, sigma and phi0, or all "
                                 f"of {flag_names} (missing: {', '.join(missing)})")
    return params.replace(**flags), t_final
