"""Calibration at scale: the best parameter sets re-scored against claims C1-C9 (issues 3 and 12).

    python experiments/calibrate_maps.py [--from results/cal_pm*.npz] [--grad results/calibration_grad.json]
                                         [--top 9] [--n 15] [--out-dir results/calibration_maps] [--quick]

Stage 1 (experiments/calibrate.py) screens sets on the fig5/fig7/fig9 runs (C1-C4) and four Fig. 6b
cells; stage 2 (experiments/calibrate_grad.py) refines the best by gradient. Here the current
defaults, the ``--top`` best distinct stage-1 sets and every stage-2 end point get the sweep claims too: for every
set, coarse Fig. 6 (phi0 = pi/2) and Fig. 10 (phi0 = 0, pi) maps on an n x n (omega, sigma) grid, all
sets and layers in one sweep call batched over the unknowns (braid angle, wall, C1, C2, gamma, A as
extra leaves), resumable through a chunk store. C1-C4 are re-measured for every set in the same run,
C5-C8 come from the maps with the same code as ``mpajax reproduce`` (mpajax._claims.sweep_claims), C9
from the four rig cases simulated on the set (mpajax._reproduce.rig_claim, judged by
mpajax._claims.claim_c9). ``--params`` adds parameter files.

Writes calibration_maps.json (per set: values, claims C1-C9 with measured values), calibration_maps.md
(the table) and calibration_maps.npz (the maps).
"""

from __future__ import annotations

import argparse
import glob
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

LEAVES = ("braid_deg", "A", "gamma", "wall", "C1", "C2")


def parse(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--from", dest="sources", nargs="*", default=None,
                    help="stage-1 calibration files (default results/cal_pm*.npz)")
    ap.add_argument("--grad", type=Path, default=Path("results/calibration_grad.json"),
                    help="stage-2 output whose end points are re-scored too (skipped if absent)")
    ap.add_argument("--top", type=int, default=9, help="best distinct sets to re-score (besides the defaults)")
    ap.add_argument("--n", type=int, default=None, help="grid points per map axis (default 15; quick 5)")
    ap.add_argument("--out-dir", type=Path, default=Path("results/calibration_maps"))
    ap.add_argument("--quick", action="store_true", help="2 sets on a 5 x 5 grid (also MPAJAX_QUICK=1)")
    ap.add_argument("--skip-defaults", action="store_true", help="leave the shipped defaults out")
    ap.add_argument("--params", nargs="*", default=[], help="parameter files (.json) to re-score too")
    ap.add_argument("--rescore", action="store_true", help="score OUT_DIR's stored runs and maps again (no solves)")
    ap.add_argument("--wide", nargs="*", default=[], help="experiments/calibrate_wide.py outputs (wide.npz): their "
                    "--top best sets are re-scored (instead of the stage-1 files)")
    ap.add_argument("--method", default="rk4", choices=["rk4", "adaptive"],
                    help="map solver (default rk4, mpajax/_fixedstep.py; adaptive: the Tsit5 reference)")
    ap.add_argument("--jobs", type=int, default=2, help="processes for the maps (with --method rk4)")
    ap.add_argument("--zero-n", type=int, default=None,
                    help="grid of the phi0 = 0 layer (C5; default --n): a pendulum at rest stays there, so "
                    "a coarser grid checks C5 as well at a fraction of the cost")
    ap.add_argument("--tension-model", default="linear", choices=["linear", "conservation"])
    a = ap.parse_args(argv)
    a.quick = a.quick or os.environ.get("MPAJAX_QUICK", "0") not in ("", "0")
    if a.n is None:
        a.n = 5 if a.quick else 15
    if a.quick:
        a.top, a.grad = min(a.top, 1), None
    if a.n < 2 or a.top < 0:
        ap.error("--n must be >= 2 and --top >= 0")
    if a.sources is None:
        a.sources = [] if a.wide else sorted(glob.glob("results/cal_pm*.npz"))
    if a.zero_n is None:
        a.zero_n = a.n
    return a


def wide_sets(paths, top: int) -> list[dict]:
    """The ``top`` best sets of calibrate_wide.py outputs by their rank (claims held, fewer diverged cells)."""
    rows = []
    for path in paths:
        with np.load(path) as z:
            r = json.loads(str(z["rows_json"]))
            vals = {k: np.asarray(z[k]) for k in LEAVES}
        for i, row in enumerate(r):
            rows.append((row["rank"], {k: float(vals[k][i]) for k in LEAVES}
                         | {"source": f"{Path(path).parent.name}[{i}]"}))
    rows.sort(key=lambda x: -x[0])
    return [s for _, s in rows[:top]]


def defaults_set() -> dict:
    import mpajax as mp

    p = mp.Params()
    return {"braid_deg": math.degrees(float(p.mpa.braid_angle)), "A": float(p.controller.A),
            "gamma": -float(p.mpa.gamma), "wall": float(p.mpa.wall), "C1": float(p.mpa.C1), "C2": float(p.mpa.C2)}


def best_sets(sources, top: int) -> list[dict]:
    """The ``top`` best distinct stage-1 sets by claims held, scored again by the current claim code
    (calibrate.rank_key: C2 then C1 breaking ties, as stage 1)."""
    from calibrate import rank_key, score

    rows = []
    for path in sources:
        z = np.load(path)
        if "features_json" in z.files:
            claims = [score(f) for f in json.loads(str(z["features_json"]))]
        else:  # a file of claims alone (older format)
            claims = json.loads(str(z["claims_json"]))
        for i, c in enumerate(claims):
            rows.append((rank_key(c), {k: float(z[k][i]) for k in LEAVES}, f"{Path(path).stem}[{i}]"))
    rows.sort(key=lambda r: -r[0])
    out, seen = [], set()
    for _, s, src in rows:
        sig = tuple(round(math.log(abs(s[k])), 2) for k in LEAVES)
        if sig in seen:
            continue
        seen.add(sig)
        out.append(s | {"source": src})
        if len(out) == top:
            break
    return out


def leaf_values(s: dict) -> dict:
    return {"braid_angle": math.radians(s["braid_deg"]), "A": s["A"], "gamma": -s["gamma"], "wall": s["wall"],
            "C1": s["C1"], "C2": s["C2"]}


def run_maps(sets, n, store, progress=True, phi0=(np.pi / 2, 0.0, np.pi), model="linear", **kw):
    """One batched sweep: sets x layers (phi0, default pi/2, 0, pi) x omega x sigma."""
    import mpajax as mp
    from mpajax import sweep_cells

    omega, sigma = np.linspace(-2 * np.pi, 2 * np.pi, n), np.linspace(-0.2, 0.2, n)
    phi0 = np.asarray(phi0, dtype=float)
    K = len(sets)
    shape = (K, phi0.size, n, n)
    ks, P, O, S = np.meshgrid(np.arange(K), phi0, omega, sigma, indexing="ij")
    cells = {"phi0": P.ravel(), "omega": O.ravel(), "sigma": S.ravel()}
    vals = [leaf_values(s) for s in sets]
    for leaf in vals[0]:
        cells[leaf] = np.array([v[leaf] for v in vals])[ks.ravel()]
    if kw.get("method", "adaptive") == "adaptive" or not kw.get("jobs") or kw["jobs"] < 2:
        kw.pop("jobs", None)
    m = sweep_cells(cells, mp.Params().replace(tension_model=model), store=store, progress=progress, **kw)
    res = {k: v.reshape(shape) for k, v in m.items()}
    res.update(omega=omega, sigma=sigma, phi0=phi0)
    w = kw.get("window") or (kw.get("t_final", 80.0) - 10.0, kw.get("t_final", 80.0))
    return labelled(res, w[1] - w[0])


def labelled(res: dict, window_s: float) -> dict:
    """The sweep's labels from the metrics, as every sweep file has them (``mpajax.label_sweep``)."""
    import mpajax as mp

    return mp.label_sweep(res, window_s)


def layer(res, k, idx):
    """Set k's layers idx as a sweep result (every per-cell array: new metric keys flow through)."""
    K = res["mode"].shape[0]
    cells = {key: v[k][idx] for key, v in res.items() if isinstance(v, np.ndarray) and v.ndim == 4
             and v.shape[0] == K}
    rest = {key: v for key, v in res.items() if key not in cells and key not in ("phi0",)}
    return cells | rest | {"phi0": res["phi0"][idx]}


def grad_sets(path: Path) -> list[dict]:
    """End points of experiments/calibrate_grad.py runs."""
    if not path or not Path(path).exists():
        return []
    return [r["end"] for r in json.loads(Path(path).read_text())["runs"]]


CLAIM_NAMES = tuple(f"C{i}" for i in range(1, 10))
AMP_NAMES = ("amp_i", "amp_iii")


def table_lines(rows, n) -> list[str]:
    """The claims table: per set its values, C1-C9 held, the Fig. 6b numbers and the measured values."""
    names = [c for c in CLAIM_NAMES if c in rows[0]["claims"]]
    lines = [f"Claims per parameter set ({n} x {n} maps per layer; C1-C4 from the fig5/7/9 runs; amp i / iii: the "
             "Fig. 6b cells of experiments/calibrate.py)", "",
             "| set | source | braid deg | A kPa | gamma N s/m | wall mm | C1 kPa | C2 kPa | " + " | ".join(names)
             + " | held | amp i | amp iii | held, circular measure |", "|" + "---|" * (12 + len(names))]
    for i, r in enumerate(rows):
        s = r["set"]
        amps = [" ".join(f"{r[c]['amplitude']:.2f}" if r[c]["amplitude"] is not None else "div" for c in r
                         if c.startswith(pre + "_")) + (" (yes)" if r["claims"].get(pre) else " (no)")
                for pre in AMP_NAMES]
        lines.append(f"| {i} | {s['source']} | {s['braid_deg']:.1f} | {s['A'] / 1e3:.1f} | "
                     f"{-s['gamma']:.0f} | {s['wall'] * 1e3:.2f} | {s['C1'] / 1e3:.0f} | {s['C2'] / 1e3:.1f} | "
                     + " | ".join("yes" if r["claims"][c] else "no" for c in names) + f" | {r['held']} | "
                     + " | ".join(amps) + " | "
                     + (" ".join(c for c, v in r.get("circular", {}).items() if v and c in names) or "none") + " |")
    lines += ["", "| set | fig5 phi_mean (circular, R) | fig5 amp | fig7 phi_mean (circular, R) | fig7 amp | "
              "fig7 alternation |", "|---|---|---|---|---|---|"]
    for i, r in enumerate(rows):
        f5, f7 = r["fig5"], r["fig7"]

        def g(f, k):
            return float("nan") if f.get(k) is None else f[k]
        lines.append(f"| {i} | {g(f5, 'phi_mean'):.2f} ({g(f5, 'phi_bar'):.2f}, {g(f5, 'phi_R'):.2f}) | "
                     f"{g(f5, 'amplitude'):.2f} | {g(f7, 'phi_mean'):.2f} ({g(f7, 'phi_bar'):.2f}, "
                     f"{g(f7, 'phi_R'):.2f}) | {g(f7, 'amplitude'):.2f} | {g(f7, 'alternation'):.2f} |")
    per = {c: sum(r["claims"][c] for r in rows) for c in names}
    lines += ["", "Sets holding each claim: " + ", ".join(f"{c} {v}/{len(rows)}" for c, v in per.items()),
              f"Best: {max(r['held'] for r in rows)} of {len(names)} (defaults: {rows[0]['held']})."]
    lines += ["", "Measured (sweep claims):"] + [f"- set {i}, {c}: {r['measured'][c]}" for i, r in enumerate(rows)
                                                 for c in r["measured"]]
    return lines


def score_rows(sets, feats, res, out_dir=None, res0=None, model="linear") -> list[dict]:
    """Per set: C1-C4 and the Fig. 6b numbers from its runs' features (calibrate.score: the current claim
    code), C5-C8 from its maps (mpajax._claims.sweep_claims), C9 from the rig cases simulated on the set
    (mpajax._reproduce.rig_claim, cached under out_dir), each under the paper's measure, the circular one beside it.

    ``res`` holds the layers phi0 = pi/2, 0, pi, or (with ``res0``, the phi0 = 0 layer on its own grid) pi/2, pi."""
    from calibrate import score, score_circular

    import mpajax as mp
    from mpajax import sweep_claims
    from mpajax.results import rig_claim

    rows = []
    q = ("phi_mean", "phi_bar", "phi_R", "amplitude", "alternation", "recurrence")
    for k, s in enumerate(sets):
        c58, circ = {}, {}
        for measure, dst in (("paper", c58), ("circular", circ)):
            if res0 is None:
                dst.update(sweep_claims(layer(res, k, [0]), layer(res, k, [1, 2]), measure=measure))
            else:  # C6-C8 from the pi/2 and pi layers, C5 from the phi0 = 0 layer's own grid
                got = sweep_claims(layer(res, k, [0]), layer(res, k, [1]), measure=measure)
                got["C5"] = sweep_claims(layer(res0, k, [0]), layer(res0, k, [0]), measure=measure)["C5"]
                dst.update({c: got[c] for c in ("C5", "C6", "C7", "C8")})
        if out_dir is not None:
            c58["C9"] = rig_claim(Path(out_dir) / "rig_cases",
                                  base=mp.Params().replace(**leaf_values(s), tension_model=model))
            circ["C9"] = c58["C9"]  # C9 reads the direction phi moved: the same under either measure
        claims = {name: bool(v) for name, v in score(feats[k]).items()} | {n: bool(v[0]) for n, v in c58.items()}
        circular = dict(score_circular(feats[k])) | {n: bool(v[0]) for n, v in circ.items()}
        rows.append({"set": s, "claims": claims, "held": int(sum(claims[c] for c in CLAIM_NAMES if c in claims)),
                     "circular": circular,
                     "held_circular": int(sum(bool(circular.get(c)) for c in CLAIM_NAMES)),
                     "measured": {name: v[1] for name, v in c58.items()},
                     "measured_circular": {name: v[1] for name, v in circ.items()},
                     "feats": feats[k],
                     **{cell: {x: feats[k][cell].get(x) for x in q} for cell in feats[k] if cell != "A"}})
    return rows


def main(argv=None) -> int:
    a = parse(argv)
    from calibrate import evaluate, params_file_set

    import mpajax  # noqa: F401  (float64)

    t0 = time.time()
    res0 = None
    if a.rescore:  # the stored runs and maps, scored again by the current claim code (no solves)
        with np.load(a.out_dir / "calibration_maps.npz") as z:
            res = {k: z[k] for k in z.files if not k.endswith("_names") and not k.startswith("zero_")}
            zero = {k[5:]: z[k] for k in z.files if k.startswith("zero_") and not k.endswith("_names")}
        old = json.loads((a.out_dir / "calibration_maps.json").read_text())
        sets, feats = [r["set"] for r in old["rows"]], [r["feats"] for r in old["rows"]]
        res = labelled(res, 10.0)
        res0 = labelled(zero, 10.0) if zero else None
        a.n, a.zero_n = old["n"], old.get("zero_n", old["n"])
        a.tension_model = old.get("model", "linear")
        rows = score_rows(sets, feats, res, a.out_dir, res0, a.tension_model)
    else:
        sets = ([] if a.skip_defaults else [defaults_set() | {"source": "defaults"}]) \
            + (wide_sets(a.wide, a.top) if a.wide else best_sets(a.sources, a.top)) \
            + grad_sets(a.grad) + [params_file_set(f) | {"source": Path(f).stem} for f in a.params]
        print(f"calibrate_maps: {len(sets)} sets, C1-C4 runs ({a.tension_model})", file=sys.stderr)
        c = {k: np.array([s[k] for s in sets]) for k in LEAVES}
        feats, _ = evaluate(c, a.tension_model, False, chunk=len(sets))
        a.out_dir.mkdir(parents=True, exist_ok=True)
        kw = {"method": a.method, "jobs": a.jobs, "model": a.tension_model}
        if a.zero_n == a.n:
            print(f"calibrate_maps: maps {a.n} x {a.n} x 3 layers x {len(sets)} sets, {a.method} "
                  f"[{time.time() - t0:.0f} s]", file=sys.stderr)
            res = run_maps(sets, a.n, a.out_dir / f"maps_n{a.n}.chunks", **kw)
        else:
            print(f"calibrate_maps: maps {a.n} x {a.n} x 2 layers (phi0 = pi/2, pi) and {a.zero_n} x {a.zero_n} "
                  f"(phi0 = 0) x {len(sets)} sets, {a.method} [{time.time() - t0:.0f} s]", file=sys.stderr)
            res = run_maps(sets, a.n, a.out_dir / f"maps_n{a.n}_half_pi.chunks", phi0=(np.pi / 2, np.pi), **kw)
            res0 = run_maps(sets, a.zero_n, a.out_dir / f"maps_n{a.zero_n}_zero.chunks", phi0=(0.0,), **kw)
        t_maps = time.time() - t0
        rows = score_rows(sets, feats, res, a.out_dir, res0, a.tension_model)
        extra = {f"zero_{k}": v for k, v in res0.items()} if res0 is not None else {}
        np.savez(a.out_dir / "calibration_maps.npz", **{k: v for k, v in res.items()}, **extra,
                 sets_json=json.dumps(sets))
        print(f"calibrate_maps: runs and maps {t_maps:.0f} s, load {os.getloadavg()[0]:.1f}", file=sys.stderr)
    (a.out_dir / "calibration_maps.json").write_text(json.dumps(
        {"n": a.n, "zero_n": a.zero_n, "model": a.tension_model, "seconds": time.time() - t0, "rows": rows},
        indent=1, default=float))
    lines = table_lines(rows, a.n) + [f"Wall time {time.time() - t0:.0f} s."]
    (a.out_dir / "calibration_maps.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
