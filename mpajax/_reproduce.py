"""`mpajax reproduce`: every figure of the paper and a report of claims C1-C9 (docs/claims.md).

Each product is cached under OUT by a key of what it depends on (parameters, grid, solver settings), so a
rerun reuses it; ``force`` recomputes. Sweeps run through the experiment modules (mpajax.experiments.fig6,
fig10, ...), whose chunk stores resume; the time series and claim measurements are computed here.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from ._claims import CLAIMS, RIG_CASES, claim_c9, claims_c1_c4, claims_table, run_features, sweep_claims
from ._dataset import load_sweep, map_settings
from ._io import atomic_path
from ._metrics import LLE_POSITIVE, LLE_RESOLUTION
from ._params import Params
from ._presets import preset
from ._settings import Settings
from ._simulate import simulate

__all__ = ["reproduce", "timeseries", "sweep_result", "stability_map", "boundaries_result", "lyapunov_map",
           "continuation_result", "rig_log", "rig_attempts", "rig_lines", "RigCaseDegraded",
           "quick_mode", "default_out", "CLAIMS"]



def quick_mode() -> bool:
    return os.environ.get("MPAJAX_QUICK", "0") not in ("", "0")


def default_out(quick: bool | None = None) -> Path:
    """The one results folder of ``mpajax reproduce``, the notebooks and ``mpajax.results``: MPAJAX_OUT if set,
    else ``results/reproduce`` (quick: ``results/reproduce-quick``, ``quick`` None: MPAJAX_QUICK) in the
    mpajax checkout that holds the current folder (the notebooks run in notebooks/, the command in the
    checkout's root: one folder), else in the current folder."""
    if os.environ.get("MPAJAX_OUT"):
        return Path(os.environ["MPAJAX_OUT"])
    quick = quick_mode() if quick is None else quick
    return _project_root() / "results" / ("reproduce-quick" if quick else "reproduce")


def _project_root() -> Path:
    """The nearest folder at or above the current one whose pyproject.toml is mpajax's, else the current
    folder (an install used outside a checkout)."""
    here = Path.cwd()
    for d in (here, *here.parents):
        try:
            text = (d / "pyproject.toml").read_text(encoding="utf-8", errors="replace")[:4096]
        except OSError:
            continue
        if re.search(r'^name\s*=\s*"mpajax"', text, re.MULTILINE):
            return d if d != here else Path(".")
    return Path(".")


def _key(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:12]


def timeseries(name: str, out: Path | None = None, *, base: Params | None = None,
               t_final: float | None = None) -> dict:
    """A preset's trajectory (dict of arrays + params), cached in OUT/cache by its parameters."""
    out = default_out() if out is None else Path(out)
    p, tf = preset(name, base)
    settings = Settings(t_final=tf if t_final is None else t_final)
    spec = {"params": p.to_dict(), "settings": settings.to_dict()}
    path = out / "cache" / f"{name}-{_key(spec)}.npz"
    if not path.exists():
        sol = simulate(p, settings=settings)
        sig = sol.signals()
        arrays = {"t": np.asarray(sol.t), "y": np.asarray(sol.y), "p1": np.asarray(sig["p1"]),
                  "p2": np.asarray(sig["p2"]), "f1": np.asarray(sig["f1"]), "f2": np.asarray(sig["f2"])}
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, **arrays, params_json=json.dumps(spec["params"]), cause=sol.cause)
    with np.load(path) as z:
        d = {k: z[k] for k in z.files}
    d["params"] = Params.from_dict(json.loads(str(d.pop("params_json"))))
    d["cause"] = str(d["cause"])
    return d


# The maps' integrator: the fixed-step RK4 path of `mpajax sweep` (mpajax/_fixedstep.py); "adaptive" is the
# reference solve of simulate (docs/sweep.md, "Fixed-step maps", for their agreement).
MAP_METHODS = ("rk4", "adaptive")
MAP_METHOD = MAP_METHODS[0]  # the maps' default: the fast path whose agreement with the reference is tested


def map_method_text(res: dict) -> str:
    """How a sweep file's cells were integrated, in words for the report."""
    return Settings.from_dict(map_settings(res)).describe()


def sweep_result(script: str, out: Path | None = None, *, n: int | None = None, method: str = MAP_METHOD,
                 inprocess: bool | None = None) -> dict:
    """Arrays of mpajax.experiments.<script> at n x n (quick: 21, else 201), running it if needed.

    ``method``: the maps' integrator (MAP_METHODS); a cached file of the other method is recomputed.
    ``inprocess`` (default: for a quick-sized map, n < 101): run the experiment in this process."""
    if method not in MAP_METHODS:
        raise ValueError(f"method {method!r}: allowed {', '.join(MAP_METHODS)}")
    out = default_out() if out is None else Path(out)
    n = (21 if quick_mode() else 201) if n is None else n
    d = out / f"{script}_n{n}"
    path = d / f"{script}.npz"
    if path.exists():
        with np.load(path) as z:
            # a file without the paper's regions (an older version's), or of the other method: recompute
            stale = "region" not in z.files or map_settings(z)["method"] != method
        if stale:
            import shutil

            path.unlink()
            shutil.rmtree(d / f"{script}.chunks", ignore_errors=True)  # its store has the other spec
    if not path.exists():
        # a quick map is too small to repay a second process; the full maps on the idle cores (auto_jobs)
        if n < 101:
            jobs = 1
        else:
            from ._jobs import auto_jobs
            from ._sweep import FIXED_LANES

            jobs = auto_jobs(n * n * (2 if script == "fig10" else 1), FIXED_LANES, stream=sys.stderr)
        _script(script, d, ["--n", str(n), "--jobs", str(jobs), "--method", method],
                inprocess=n < 101 if inprocess is None else inprocess)
    return load_sweep(path) | {"png": d / f"{script}.png"}


def _fresh(path: Path, deps) -> bool:
    """``path`` exists and is not older than any of the files ``deps`` that exist (the sweeps it was drawn
    from: a map recomputed by the other method redraws what compares with it)."""
    if not path.exists():
        return False
    t = path.stat().st_mtime_ns
    return all(not Path(p).exists() or Path(p).stat().st_mtime_ns <= t for p in deps)


def stability_map(out: Path | None = None, *, n: int | None = None, inprocess: bool | None = None) -> dict:
    """Arrays of experiments/stability.py at n x n (quick: 21, else 201), compared with this OUT's sweeps."""
    out = default_out() if out is None else Path(out)
    n = (21 if quick_mode() else 201) if n is None else n
    d = out / f"stability_n{n}"
    path = d / "stability.npz"
    sweeps = [str(out / f"fig6_n{n}" / "fig6.npz"), str(out / f"fig10_n{n}" / "fig10.npz")]
    if not _fresh(path, sweeps):
        _script("stability", d, ["--n", str(n), "--sweep", *sweeps],
                inprocess=n < 101 if inprocess is None else inprocess)
    with np.load(path) as z:
        return {k: z[k] for k in z.files} | {"png": d / "stability.png"}


# -- claims C5-C9 from the arrays ----------------------------------------------------------------------

_INPROCESS = threading.Lock()  # one in-process experiment at a time: matplotlib is not thread-safe


def _script(script: str, d: Path, args: list[str], inprocess: bool = False) -> None:
    """Run the experiment mpajax.experiments.<script> (experiments/<script>.py in a checkout) in its own
    process: it ships with the package, so this works from an installed wheel too. The processes run at
    once on the cores (the full maps). ``inprocess``: call its ``main(argv)`` here instead (the quick
    products: no interpreter start, JAX import or compile per experiment; the quick maps share a compile),
    one at a time."""
    argv = ["--out-dir", str(d), *args]
    if not inprocess:
        subprocess.run([sys.executable, "-m", f"mpajax.experiments.{script}", *argv], check=True)
        return
    import importlib

    with _INPROCESS:
        try:
            rc = importlib.import_module(f"mpajax.experiments.{script}").main(argv)
        except SystemExit as e:  # argparse
            rc = e.code
    if rc not in (None, 0):
        raise RuntimeError(f"experiment {script} {' '.join(argv)} exited with {rc}")


def _sweep_paths(out: Path, quick: bool) -> list[str]:
    n = 21 if quick else 201
    return [str(out / f"fig6_n{n}" / "fig6.npz"), str(out / f"fig10_n{n}" / "fig10.npz")]


def boundaries_result(out: Path | None = None, *, n: int | None = None, quick: bool | None = None) -> dict:
    """mpajax.experiments.boundaries on omega = 0.2 pi (n sigma points; quick: 41, else 201): arrays, json, png."""
    out = default_out() if out is None else Path(out)
    quick = quick_mode() if quick is None else quick
    n = (41 if quick else 201) if n is None else n
    d = out / f"boundaries_n{n}"
    if not _fresh(d / "boundaries.json", _sweep_paths(out, quick)):
        _script("boundaries", d, ["--n", str(n), *(["--quick"] if quick else []), "--sweep", *_sweep_paths(out, quick)],
                inprocess=quick)
    with np.load(d / "boundaries.npz") as z:
        res = {k: z[k] for k in z.files}
    return res | json.loads((d / "boundaries.json").read_text()) | {"png": d / "boundaries.png"}


def lyapunov_map(out: Path | None = None, *, n: int | None = None, quick: bool | None = None) -> dict:
    """mpajax.experiments.lyapunov at n x n, phi0 = pi/2 (quick: 6, every 4th point of the
    quick 21 x 21 maps; else 51), outlined with this OUT's Fig. 6."""
    out = default_out() if out is None else Path(out)
    quick = quick_mode() if quick is None else quick
    n = (6 if quick else 51) if n is None else n
    d = out / f"lyapunov_n{n}"
    if not _fresh(d / "lyapunov.npz", _sweep_paths(out, quick)[:1]):
        _script("lyapunov", d, ["--n", str(n), "--sweep", _sweep_paths(out, quick)[0]], inprocess=quick)
    with np.load(d / "lyapunov.npz") as z:
        return {k: z[k] for k in z.files} | {"png": d / "lyapunov.png"}


def beyond_paper_lines(bnd: dict, lya: dict, fig6: dict, cont: dict | None = None) -> list[str]:
    """The report's section on the project's own results (stability boundaries, Lyapunov, continuation)."""
    lines = ["## Beyond the paper", "",
             f"Boundaries of phi = 0 on omega = {bnd['omega'] / np.pi:.3g} pi located by gradient "
             "(docs/stability.md):", "", "| indicator | sigma, rad/(s N) | grid bracket | autodiff vs FD slope | "
             "shift when tolerances tighten |", "| --- | --- | --- | --- | --- |"]
    for b in bnd["boundaries"]:
        lines.append(f"| {b['kind']} | {b['value']:.10f} | [{b['start'][0]:.4f}, {b['start'][1]:.4f}] | "
                     f"rel. err. {b['slope_rel_err']:.1e} | {b['shift_tight']:.1e} |")
    lle = np.asarray(lya["lle"], dtype=float)
    fin = lle[np.isfinite(lle)]
    lines += ["", f"Largest Lyapunov exponent, phi0 = pi/2, {lle.shape[0]} x {lle.shape[1]} cells (docs/lyapunov.md): "
              f"max {fin.max():.3g} 1/s, {int((fin > LLE_POSITIVE).sum())} of {fin.size} finite cells above "
              f"{LLE_POSITIVE:g} 1/s (the 40 s fit window cannot tell |LLE| < ~{LLE_RESOLUTION:g} 1/s from 0), "
              f"{int((~np.isfinite(lle)).sum())} diverged."]
    io = np.abs(fig6["omega"][None, :] - lya["omega"][:, None]).argmin(1)
    js = np.abs(fig6["sigma"][None, :] - lya["sigma"][:, None]).argmin(1)
    if np.allclose(fig6["omega"][io], lya["omega"]) and np.allclose(fig6["sigma"][js], lya["sigma"]):
        names = [str(x) for x in fig6["mode_names"]]
        mode = fig6["mode"][0][np.ix_(io, js)]
        irr = lle[(mode == names.index("irregular")) & np.isfinite(lle)]
        if irr.size:
            lines[-1] += (f" On the {irr.size} cells the sweep labels irregular (where the paper puts its "
                          f"chaotic band) the exponent is at most {irr.max():.3g} 1/s (median "
                          f"{np.median(irr):.2g}): no positive exponent marks chaos there."
                          if irr.max() < LLE_RESOLUTION else
                          f" On the {irr.size} cells labelled irregular: max {irr.max():.3g} 1/s, median "
                          f"{np.median(irr):.2g}, {int((irr > LLE_RESOLUTION).sum())} above {LLE_RESOLUTION:g} 1/s "
                          "(what longer windows make of those: docs/lyapunov.md).")
    lines.append("")
    if cont is not None:
        lines += cont_lines(cont)
    return lines


def continuation_result(out: Path | None = None, *, quick: bool | None = None) -> dict:
    """mpajax.experiments.continuation on omega = 0.2 pi (quick: one seed, short branches), with this OUT's sweeps."""
    out = default_out() if out is None else Path(out)
    quick = quick_mode() if quick is None else quick
    d = out / ("continuation_quick" if quick else "continuation")
    if not _fresh(d / "continuation.npz", _sweep_paths(out, quick)):
        _script("continuation", d, (["--quick", "--seeds", "-0.07"] if quick else [])
                + ["--sweep", *reversed(_sweep_paths(out, quick))], inprocess=quick)
    with np.load(d / "continuation.npz") as z:
        return {k: z[k] for k in z.files} | {"png": d / "continuation.png", "txt": d / "continuation.txt"}


def cont_lines(cont: dict) -> list[str]:
    """Detected points of the continued anti-phase orbit (docs/continuation.md)."""
    n = len(cont["sigma"])
    lines = [f"Continuation of the anti-phase orbit on omega = {float(cont['omega']) / np.pi:.3g} pi in sigma "
             f"(docs/continuation.md): {n} orbits, max periodicity residual {np.max(cont['residual']):.1e}, "
             f"{len(cont['point_sigma'])} stability changes:", ""]
    lines += [f"- {t} at sigma = {s:+.9f} (bracket {w:.1e}), T = {T:.5g} s" for t, s, w, T in
              zip(cont["point_type"], cont["point_sigma"], cont["point_tol"], cont["point_T"], strict=True)]
    lines += [f"- branch end at sigma = {s:+.6f}: {r}" for s, r in
              zip(cont["branch_end_sigma"], cont["branch_stop"], strict=True)]
    return lines + [""]




def rig_claim(out: Path, base: Params | None = None) -> tuple[bool, str, str]:
    """C9 on the model (``_claims.claim_c9``): exp13-16 simulated on ``base`` (default the shipped defaults)
    under OUT. Returns (holds, the measurements, why not where it fails)."""
    runs = {}
    for name in RIG_CASES:
        d = timeseries(name, out, base=base)
        runs[name] = (d["t"], d["y"], d["params"])
    return claim_c9(runs)


def single_run_claims(out: Path, measure: str = "paper") -> dict:
    """C1-C4 (``_claims.claims_c1_c4``) from the fig5, fig7, fig9 runs under OUT: {claim: (holds, measured,
    why not)}."""
    feats = {}
    for name in ("fig5", "fig7", "fig9"):
        d = timeseries(name, out, t_final=80.0)
        feats[name] = run_features(d["t"], d["y"], d["params"])
    return claims_c1_c4(feats, measure)




class RigCaseDegraded(RuntimeError):
    """A virtual-rig case stayed degraded (too many watchdog vents) in every attempt: it is not drawn."""


def rig_log(name: str, out: Path | None = None, *, duration: float = 20.0, speed: float = 1.0, seed: int = 1,
            base: Params | None = None, attempts: int = 3, pty: bool | None = None) -> Path:
    """A virtual-rig run of a Sec. 4.2 preset (on ``base``) through the real bridge over a pty, cached by its
    settings. Plant and controller share the parameters.

    The sensor watchdog is relaxed to 1 s here: these runs make figures and test data, and a loaded machine
    must not cut them short (the watchdog's own tests use the built-in 100 ms). The firmware's 200 ms
    command watchdog is not relaxed: a run whose bridge was starved for it is degraded (docs/rig.md) and is
    rerun, up to ``attempts`` times in all, then refused (RigCaseDegraded). At ``speed`` 1 that watchdog has
    the real rig's 200 ms of wall time; faster speeds shorten it, and vent on a loaded machine (docs/rig.md,
    "Virtual-rig runs in mpajax reproduce"). Each attempt's vent count is kept beside the log (``rig_attempts``).

    ``pty=False`` (the default in quick mode, MPAJAX_QUICK=1, as the quick reproduce): the same case made in
    rig time in this process by ``mpajax.rig.virtual_log`` (the virtual rig's plant and firmware under the
    bridge's own per-sample step, commands 2 ms after their frame; no processes, no wall clock, so never
    degraded and ``speed`` unused).
    """
    from .rig.replay import log_vents
    from .rig.runlog import load_log, replace_log

    out = default_out() if out is None else Path(out)
    pty = not quick_mode() if pty is None else pty
    p, _ = preset(name, base)
    spec = {"params": p.to_dict(), "duration": duration, "speed": speed, "seed": seed} | ({} if pty else {"pty": False})
    path = out / "cache" / f"rig_{name}-{_key(spec)}.csv"
    if path.exists() and not log_vents(load_log(path))["degraded"]:
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    if not pty:
        from .rig.harness import virtual_log

        tmp = path.with_suffix(".partial.csv")
        v = log_vents(virtual_log(p, duration, seed=seed, path=tmp, preset=name))
        path.with_suffix(".attempts.json").write_text(json.dumps([_vent_counts(v)]))
        replace_log(tmp, path)  # and its metadata file
        return path
    cfg, pj = path.with_suffix(".toml"), path.with_suffix(".json")
    cfg.write_text("[serial]\nhello_request_after = 0.05\n[timing]\nsensor_timeout = 1.0\n")
    pj.write_text(json.dumps((base or Params()).to_dict()))
    common = ["--config", str(cfg), "--params", str(pj), "--preset", name]
    cli = [sys.executable, "-m", "mpajax.cli"]
    tmp = path.with_suffix(".partial.csv")
    tried = []
    for _ in range(max(1, attempts)):
        vr = subprocess.Popen([*cli, "virtual-rig", "--speed", str(speed), "--seed", str(seed), *common],
                              stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        try:
            port = vr.stdout.readline().strip()
            r = subprocess.run([*cli, "rig", "--port", port, *common, "--duration", str(duration), "--log",
                                str(tmp), "--quiet"], capture_output=True, text=True, timeout=600)
        finally:
            vr.terminate()
            vr.wait(timeout=10)
        if r.returncode != 0:  # a fault stop (e.g. a starved virtual rig's sensor timeout): a failed attempt
            why = (r.stderr.strip().splitlines() or [f"exit {r.returncode}"])[-1]
            tried.append({"failed": why, "exit": r.returncode, "degraded": True})
        else:
            v = log_vents(load_log(tmp))
            why = v["degraded_why"]
            tried.append(_vent_counts(v))
        path.with_suffix(".attempts.json").write_text(json.dumps(tried))
        if not tried[-1]["degraded"]:
            replace_log(tmp, path)  # and its metadata file
            return path
    raise RigCaseDegraded(f"rig case {name}: failed or degraded in all {len(tried)} runs (last: {why}); not drawn")


def _vent_counts(v: dict) -> dict:
    """What ``rig_attempts`` keeps of a run's ``log_vents``."""
    return {k: v[k] for k in ("vented", "vent_events", "vented_share", "degraded")}


def rig_attempts(path: Path) -> list[dict]:
    """The vent counts of each run ``rig_log`` made for a cached log (a fault stop as {"failed": its line};
    empty for a log cached without them)."""
    f = Path(path).with_suffix(".attempts.json")
    return json.loads(f.read_text()) if f.exists() else []


def rig_lines(cases: dict, pty: bool = True) -> list[str]:
    """The report's section on the virtual-rig cases: samples, vents, reruns; a refused case says why."""
    from .rig.replay import log_vents
    from .rig.runlog import load_log

    how = ("Each Sec. 4.2 case through the real bridge over a pseudo-terminal (docs/rig.md). " if pty else
           "Quick: each Sec. 4.2 case in rig time in this process (`mpajax.rig.virtual_log`: the virtual rig's "
           "plant and firmware under the bridge's own per-sample step, no pseudo-terminal; the full reproduce "
           "runs them through the real bridge over one, docs/rig.md). ")
    lines = ["## Virtual-rig runs", "", how + "A run with more than 1 % of its samples vented by the firmware's "
             "200 ms command watchdog is degraded, and a run the bridge stopped on a fault failed: either is rerun, "
             "and a case is drawn only from a run that is neither.", "",
             "| case | samples | vented samples | watchdog vents | runs (vented samples each) | drawn |",
             "| --- | --- | --- | --- | --- | --- |"]
    for name, res in cases.items():
        if isinstance(res, Exception):
            lines.append(f"| {name} | | | | | **no**: {res} |")
            continue
        log = load_log(res)
        v, runs = log_vents(log), rig_attempts(res)
        tries = ", ".join(str(a["vented"]) if "vented" in a else "fault stop" for a in runs) or "cached"
        lines.append(f"| {name} | {len(log)} | {v['vented']} ({100 * v['vented_share']:.2f} %) | {v['vent_events']} | "
                     f"{len(runs) or 1} ({tries}) | yes |")
    return lines + [""]


# -- figures ------------------------------------------------------------------------------------------

# The paper figure each single-run figure stands for, and the windows it shows (mpajax._style.PAPER_WINDOWS).
TIMESERIES_FIGURES = {
    "fig5": ("Figs. 4/5", [(0.0, 3.0), (67.0, 70.0)]),
    "fig7": ("Fig. 7", [(0.0, 3.0), (67.0, 70.0)]),
    "fig9": ("Fig. 9", [(0.0, 100.0)]),
    "exp13": ("Fig. 13, simulated", [(0.0, 3.0), (60.0, 70.0)]),
    "exp14": ("Fig. 14, simulated", [(0.0, 3.0), (60.0, 70.0)]),
    "exp15": ("Fig. 15, simulated", [(0.0, 3.0), (60.0, 70.0)]),
    "exp16": ("Fig. 16, simulated", [(0.0, 3.0), (60.0, 70.0)]),
}


def timeseries_figures(out: Path) -> list[Path]:
    from . import _style as st
    from ._plot import plot_timeseries

    figs = []
    for name, (paper, windows) in TIMESERIES_FIGURES.items():
        # fig5/fig7 run the 80 s protocol the claims use; fig9 its preset's 100 s, the span of the paper's Fig. 9
        d = timeseries(name, out, t_final=80.0 if name in ("fig5", "fig7") else None)
        path = out / f"{name}.png"
        if not path.exists():
            plot_timeseries(d["t"], d["y"][:, 0], d["y"][:, 2] - d["y"][:, 3], d["p1"], d["p2"], path,
                            title=st.run_title(d["params"].controller, name=f"{name} (paper {paper})"),
                            windows=windows)
        figs.append(path)
    path = out / "fig8.png"
    if not path.exists():
        fig8_speeds(out, path)
    figs.append(path)
    return figs


def fig8_speeds(out: Path, path: Path | None = None):
    """Paper Fig. 8: the oscillators' angular velocities (Eq. 6) over 67-70 s at sigma -0.075 and -0.170.
    Returns the Figure (drawn without pyplot)."""
    from . import _style as st
    from ._dynamics import vector_field

    a, b = st.PAPER_WINDOWS["fig8"]
    fig = st.figure((11, 4.2))
    axs = fig.subplots(1, 2, sharey=True)
    for ax, name, tag in zip(axs, ("fig5", "fig7"), "ab", strict=True):
        d = timeseries(name, out, t_final=80.0)
        sel = (d["t"] >= a) & (d["t"] <= b)
        w = np.asarray(vector_field(0.0, d["y"][sel], d["params"]))
        ax.plot(d["t"][sel], w[:, 2], label="φ₁′ (MPA1)", color=st.CHANNEL_COLORS[1])
        ax.plot(d["t"][sel], w[:, 3], label="φ₂′ (MPA2)", color=st.CHANNEL_COLORS[2], ls="--")
        ax.set(xlabel=st.LABELS["t"], xlim=(a, b))
        sigma = st.num(float(d["params"].controller.sigma), ".3f")
        ax.set_title(f"({tag}) σ = {sigma} rad/(s·N), {a:.0f}-{b:.0f} s", fontsize=10)
        st.style_axes(ax)
    axs[0].set_ylabel(st.LABELS["speed"])
    fig.legend(*axs[0].get_legend_handles_labels(), loc="outside lower center", ncol=2, fontsize=9)
    c = d["params"].controller
    fig.suptitle(f"fig8 (paper Fig. 8): oscillator speeds, ω = {st.pi_multiple(float(c.omega))} rad/s, "
                 f"φ₀ = {st.pi_fraction(float(c.phi0))}")
    return st.save(fig, path)


# -- the report ---------------------------------------------------------------------------------------

# Seconds of each virtual-rig case in a quick reproduce (the full one runs the paper's 70 s). Not shorter, so that
# a quick run over a pty (rig_pty=True) keeps the degraded rule (over 1 % of the samples vented) judgeable: in a
# shorter case a couple of watchdog vents under load are already over 1 % (docs/rig.md, "Virtual-rig runs").
RIG_QUICK_S = 20.0

GALLERY = ("fig5", "fig7", "fig8", "fig9", "fig6", "fig10", "fig10_extras", "stability", "boundaries", "lyapunov",
           "continuation", "rig_exp16")


def _fig10_extras(png: Path) -> Path:
    """The figure of what Fig. 10 does not show, beside fig10.png; drawn from the cached arrays when a map
    cached before it had a file of its own lacks it."""
    from .experiments import fig10

    path = fig10.extras_path(png)
    if not path.exists():
        fig10.plot(load_sweep(png.with_suffix(".npz")), png, path)
    return path


def reproduce(out: Path | None = None, *, quick: bool = False, force: bool = False, gallery: Path | None = None,
              log=print, method: str = MAP_METHOD, rig_duration: float | None = None,
              rig_pty: bool | None = None) -> Path:
    """Run everything (cached), write OUT/report.md, return its path; copy the key figures to ``gallery``.

    ``method``: the integrator of the Fig. 6 / Fig. 10 maps (MAP_METHODS: "rk4", the fixed-step path of
    `mpajax sweep`, or "adaptive", the reference solve); the report names it. ``rig_duration``: seconds of
    each virtual-rig case (default 70, the paper's; quick: RIG_QUICK_S). ``rig_pty``: run them through the
    real bridge over a pty at 1x (default; quick: False, in rig time in this process, ``rig_log``)."""
    if method not in MAP_METHODS:
        raise ValueError(f"method {method!r}: allowed {', '.join(MAP_METHODS)}")
    import shutil

    out = default_out(quick) if out is None else Path(out)
    if force and out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    n = 21 if quick else 201
    t0 = time.time()
    from concurrent.futures import ThreadPoolExecutor

    # The work runs as separate processes wherever it can (processes scale on the CPU, in-process threads and
    # host devices do not: benchmarks/README.md, docs/parallel.md); threads here only wait on them.
    # The virtual-rig runs (rig and bridge processes, rig-time paced) go on beside everything else; their
    # plots are drawn at the end in this thread (matplotlib is not thread-safe).
    rig_names = ("exp13", "exp14", "exp15", "exp16")
    if rig_duration is None:
        rig_duration = RIG_QUICK_S if quick else 70.0
    rig_pty = not quick if rig_pty is None else rig_pty

    def rig_case(nm):  # a path, or the refusal of a case that stayed degraded
        try:
            return rig_log(nm, out, duration=rig_duration, pty=rig_pty)
        except RigCaseDegraded as e:
            return e

    with ThreadPoolExecutor(1) as rig_pool:
        rig_logs = rig_pool.submit(lambda: {nm: rig_case(nm) for nm in rig_names})
        log(f"reproduce: time series and claims C1-C4, virtual-rig runs of Sec. 4.2 beside them ({out})")
        figs = timeseries_figures(out)
        claims = {m: single_run_claims(out, m) for m in ("paper", "circular")}
        log(f"reproduce: sweeps {n} x {n} (Fig. 6, Fig. 10, in parallel) [{time.time() - t0:.0f} s]")
        with ThreadPoolExecutor(2) as pool:
            fig6, fig10 = pool.map(lambda s: sweep_result(s, out, n=n, method=method), ("fig6", "fig10"))
        map_pngs = [fig6["png"], fig10["png"], _fig10_extras(fig10["png"])]
        c9 = rig_claim(out)  # the direction phi moves: the same under either measure
        for m in claims:
            claims[m] |= sweep_claims(fig6, fig10, m) | {"C9": c9}
        log(f"reproduce: stability map [{time.time() - t0:.0f} s]")
        extra = [stability_map(out, n=n)["png"]]
        log(f"reproduce: boundaries by gradient, Lyapunov map, continuation (in parallel) [{time.time() - t0:.0f} s]")
        with ThreadPoolExecutor(3) as pool:
            jobs = [pool.submit(f, out, quick=quick) for f in (boundaries_result, lyapunov_map, continuation_result)]
            bnd, lya, cont = (j.result() for j in jobs)
        extra += [bnd["png"], lya["png"], cont["png"]]
        log(f"reproduce: virtual-rig plots [{time.time() - t0:.0f} s]")
        rig_cases = rig_logs.result()
    for name in rig_names:
        path = out / f"rig_{name}.png"
        if isinstance(rig_cases[name], Exception):  # refused: not drawn, the report says why
            continue
        if not path.exists() or path.stat().st_mtime < Path(rig_cases[name]).stat().st_mtime:
            from .rig.replay import replay

            replay(rig_cases[name], plot=path)
        extra.append(path)
    report = out / "report.md"
    flags = (" --quick" if quick else "") + ("" if method == "rk4" else f" --method {method}")
    maps = {map_method_text(fig6), map_method_text(fig10)}
    lines = [f"# mpajax reproduction report ({'quick, ' if quick else ''}{n} x {n} sweeps, {method})", "",
             f"Generated {time.strftime('%Y-%m-%d %H:%M')} by `mpajax reproduce{flags}`. "
             f"The Fig. 6 and Fig. 10 maps (claims C5-C8) are integrated by {' / '.join(sorted(maps))}; "
             "`--method adaptive` gives the reference solve of the single runs (docs/sweep.md). "
             "Claim tests are defined in mpajax/_claims.py and mpajax/_reproduce.py; thresholds in "
             "docs/calibration.md and docs/labels.md. Each claim is judged under the paper's measure (its average "
             "phase difference phi_mean, the plain mean of phi mod 2 pi, and its regions) and, beside it, under the "
             "circular one (phi_bar, phi_R, the mode rule).", "", *claims_table(claims["paper"], claims["circular"])]
    lines += ["", "Where a claim does not hold, the measured column says what the model does instead; "
              "docs/calibration.md (C1-C4), docs/maps.md (C5-C8) and docs/rig.md (C9) discuss why.", ""]
    lines += beyond_paper_lines(bnd, lya, fig6, cont)
    lines += rig_lines(rig_cases, rig_pty)
    lines += ["## Figures", ""]
    for p in [*figs, *map_pngs, *extra]:
        rel = os.path.relpath(p, out)
        lines += [f"![{Path(rel).stem}]({rel})", ""]
    with atomic_path(report) as tmp:
        Path(tmp).write_text("\n".join(lines) + "\n")
    if gallery is not None:
        import shutil

        gallery.mkdir(parents=True, exist_ok=True)
        by_stem = {Path(p).stem: Path(p) for p in [*figs, *map_pngs, *extra]}
        for stem in (s for s in GALLERY if s in by_stem):  # a refused rig case has no figure
            shutil.copyfile(by_stem[stem], gallery / f"{stem}.png")
    log(f"reproduce: wrote {report} [{time.time() - t0:.0f} s]")
    return report
