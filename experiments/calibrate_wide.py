"""Wide calibration search under the paper's measure on the fixed-step RK4 path (issue 12, item 6).

    nice -n 15 python experiments/calibrate_wide.py [--n 2048] [--map 9] [--chunk 256] [--jobs 2]
                                                    [--tension-model linear] [--seed 0]
                                                    [--out-dir results/cal_wide] [--quick]

The unknowns (braid angle, A, gamma, wall, C1, C2) are drawn by a scrambled Sobol sequence (scipy.stats.qmc,
``--seed``) over the physical box of experiments/calibrate.py (``RANGES``: uniform in braid angle and wall,
uniform in the logarithm of A, |gamma|, C1, C2). Every set is scored

- on its seven runs (fig5, fig7, fig9 and the four Fig. 6b cells of calibrate.CELLS, 0-80 s, samples 60-80 s),
  integrated by the fixed-step RK4 of mpajax/_fixedstep.py (step FIXED_STEP) in one loop over all lanes:
  C1-C4 by mpajax._claims (paper's measure, the circular one beside it) and the two Fig. 6b amplitudes
  (calibrate.fig6b_checks);
- on small Fig. 6 / Fig. 10 maps, ``--map`` x ``--map`` (omega, sigma) cells at phi0 = pi/2 and pi, by
  ``sweep_cells(method="rk4")`` with the unknowns as cell leaves (one compile for every set): C6, C7, C8 by
  mpajax._claims.sweep_claims (paper's measure). C5 (phi0 = 0) and C9 (the rig cases) are not scored here:
  they are checked on the winners (experiments/calibrate_maps.py).

Sets go in chunks of ``--chunk``; each chunk's runs and maps are written to OUT_DIR (the maps through a chunk
store), so a killed search resumes where it stopped. Progress and an ETA go to stderr. Writes
OUT_DIR/wide.npz (values, features, claims of every finished set) and prints the best sets.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from calibrate import CELLS, RANGES, fig6b_checks, score_circular  # noqa: E402

import mpajax as mp  # noqa: E402  (float64 on import)

LEAVES = tuple(RANGES)
PI = math.pi
CLAIMS = ("C1", "C2", "C3", "C4", "C6", "C7", "C8")


def parse(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2048, help="parameter sets (Sobol points; a power of 2 balances best)")
    ap.add_argument("--map", type=int, default=9, help="grid points per map axis (omega, sigma)")
    ap.add_argument("--chunk", type=int, default=256, help="sets per checkpoint")
    ap.add_argument("--map-top", type=int, default=None,
                    help="maps only for this many best sets by their runs (C1-C4, Fig. 6b numbers); default all")
    ap.add_argument("--jobs", type=int, default=2, help="processes for the maps (mpajax sweep --jobs)")
    ap.add_argument("--seed", type=int, default=0, help="Sobol scramble seed")
    ap.add_argument("--tension-model", default="linear", choices=["linear", "conservation"])
    ap.add_argument("--out-dir", type=Path, default=None, help="default results/cal_wide_<model>")
    ap.add_argument("--quick", action="store_true", help="8 sets on 3 x 3 maps (also MPAJAX_QUICK=1)")
    ap.add_argument("--rescore", action="store_true", help="score OUT_DIR/wide.npz again (no solves)")
    a = ap.parse_args(argv)
    if a.quick or os.environ.get("MPAJAX_QUICK", "0") not in ("", "0"):
        a.n, a.map, a.chunk = min(a.n, 8), min(a.map, 3), min(a.chunk, 8)
    if a.n < 1 or a.chunk < 1 or a.map < 3 or a.jobs < 1:
        ap.error("--n and --chunk must be >= 1, --map >= 3, --jobs >= 1")
    if a.out_dir is None:
        a.out_dir = Path(f"results/cal_wide_{a.tension_model}" + ("_quick" if a.quick else ""))
    return a


def sobol_sets(n: int, seed: int) -> dict:
    """n scrambled Sobol points mapped into RANGES (log-uniform where the range is logarithmic)."""
    from scipy.stats import qmc

    u = qmc.Sobol(d=len(RANGES), scramble=True, seed=seed).random(n)
    out = {}
    for j, (k, (lo, hi, log)) in enumerate(RANGES.items()):
        out[k] = np.exp(np.log(lo) + u[:, j] * np.log(hi / lo)) if log else lo + u[:, j] * (hi - lo)
    return out


def leaves(c: dict) -> dict:
    """The unknowns as Params leaves (gamma is stored as a magnitude)."""
    return {"braid_angle": np.radians(c["braid_deg"]), "A": c["A"], "gamma": -c["gamma"], "wall": c["wall"],
            "C1": c["C1"], "C2": c["C2"]}


def base_params(model: str) -> mp.Params:
    return mp.Params().replace(tension_model=model)


_RUN_FN: dict = {}


def runs(c: dict, model: str, lanes: int = 128) -> list[dict]:
    """Features of each set's seven runs (fixed-step RK4, samples 60-80 s), as calibrate.evaluate gives them."""
    import jax
    import jax.numpy as jnp

    from mpajax import FIXED_STEP, fixed_batch, run_features, window_metrics

    base = base_params(model)
    ts = np.round(np.arange(6000, 8001) * 0.01, 10)
    k, m = len(CELLS), len(c["A"])
    cells = {name: np.repeat(v, k) for name, v in leaves(c).items()}
    cells["omega"] = np.tile([v[0] for v in CELLS.values()], m)
    cells["sigma"] = np.tile([v[1] for v in CELLS.values()], m)
    if model not in _RUN_FN:
        _RUN_FN[model] = jax.jit(lambda x: fixed_batch(x, base, ts, 80.0, FIXED_STEP)[:3])
    fn = _RUN_FN[model]
    n = m * k
    t0 = time.time()
    ys, div = np.zeros((n, ts.size, 4)), np.zeros(n, int)
    for s in range(0, n, lanes):
        idx = np.arange(s, min(s + lanes, n))
        pad = np.concatenate([idx, np.full(lanes - idx.size, idx[0])])
        y, _, d = fn({key: jnp.asarray(v[pad]) for key, v in cells.items()})
        ys[idx], div[idx] = np.asarray(y)[: idx.size], np.asarray(d)[: idx.size]
    t_solve = time.time() - t0
    feats = []
    for i in range(m):
        f = {"A": float(c["A"][i])}
        for j, (name, (om, sig)) in enumerate(CELLS.items()):
            y = ys[i * k + j]
            if name.startswith("amp"):  # the Fig. 6b cells need only the window's amplitude
                f[name] = ({"diverged": True} if not np.isfinite(y[:, 0]).all() else
                           {"diverged": False, **{q: float(v) for q, v in window_metrics(ts, y, (70.0, 80.0)).items()}})
            else:
                p = base.replace(**{key: float(v[i]) for key, v in leaves(c).items()}, omega=om, sigma=sig)
                f[name] = run_features(ts, y, p)
            f[name]["cause"] = mp.DIVERGENCE_CAUSES[int(div[i * k + j])]
        feats.append(f)
    print(f"calibrate_wide: {n} runs, solve {t_solve:.0f} s, features {time.time() - t0 - t_solve:.0f} s",
          file=sys.stderr, flush=True)
    return feats


def maps(c: dict, model: str, n: int, store: Path, jobs: int) -> dict:
    """Fig. 6 / Fig. 10 maps of every set (phi0 = pi/2, pi) by the rk4 sweep: {metric: (sets, 2, n, n)}."""
    from calibrate_maps import labelled

    from mpajax import sweep_cells

    omega, sigma = np.linspace(-2 * PI, 2 * PI, n), np.linspace(-0.2, 0.2, n)
    phi0 = np.array([PI / 2, PI])
    m = len(c["A"])
    ks, P, O, S = np.meshgrid(np.arange(m), phi0, omega, sigma, indexing="ij")
    cells = {"phi0": P.ravel(), "omega": O.ravel(), "sigma": S.ravel()}
    for leaf, v in leaves(c).items():
        cells[leaf] = np.asarray(v)[ks.ravel()]
    res = sweep_cells(cells, base_params(model), method="rk4", store=store, progress=True,
                      jobs=jobs if jobs > 1 else None)
    res = {k: v.reshape(m, 2, n, n) for k, v in res.items()}
    res.update(omega=omega, sigma=sigma, phi0=phi0)
    return labelled(res, 10.0)


def map_claims(res: dict, i: int) -> dict:
    """C6-C8 of set i's maps (sweep_claims, paper's measure): {claim: (holds, measured, why not)}."""
    from calibrate_maps import layer

    from mpajax import sweep_claims

    fig6 = layer(res, i, [0])
    fig10 = layer(res, i, [1])  # phi0 = pi only: sweep_claims' C5 (phi0 = 0) is then meaningless, dropped
    out = sweep_claims(fig6, fig10)
    return {k: out[k] for k in ("C6", "C7", "C8")}


def score_set(f: dict, mc: dict) -> dict:
    from mpajax import claim_checks

    c = {k: bool(v) for k, v in claim_checks(f["fig5"], f["fig7"], f["fig9"], float(f["A"])).items()}
    c |= {k: bool(v[0]) for k, v in mc.items()}
    c |= {f"amp_{k}": bool(v) for k, v in fig6b_checks(f).items()}
    return c


def map_summary(res: dict, i: int) -> dict:
    """Per set: diverged cells at phi0 = pi/2 and the region counts (for the ranking's tie-breaks)."""
    from mpajax import REGION_NAMES

    reg = res["region"][i, 0]
    out = {"diverged": int(res["diverged"][i, 0].sum())}
    for j, nm in enumerate(REGION_NAMES):
        out[str(nm)] = int((reg == j).sum())
    return out


def rank(c: dict, ms: dict, cells: int) -> float:
    """Claims C1-C4, C6-C8 held plus the two Fig. 6b numbers; fewer diverged map cells break ties."""
    return sum(c.get(k, False) for k in CLAIMS) + sum(c.get(k, False) for k in ("amp_i", "amp_iii")) \
        - 0.5 * ms["diverged"] / max(cells, 1)


def save(path: Path, sets: dict, rows: list[dict], config: dict) -> None:
    m = len(rows)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, **{k: v[:m] for k, v in sets.items()}, rows_json=json.dumps(rows, default=float),
             config_json=json.dumps(config))
    tmp.replace(path)


def summary(sets: dict, rows: list[dict], top: int = 12) -> list[str]:
    names = list(CLAIMS) + ["amp_i", "amp_iii"]
    mapped = [r for r in rows if r["maps"] is not None]
    per = {k: sum(r["claims"].get(k, False) for r in rows) for k in names}
    held = np.array([sum(r["claims"].get(k, False) for k in CLAIMS[:4]) for r in rows], int)
    held_m = np.array([sum(r["claims"].get(k, False) for k in CLAIMS) for r in mapped], int)
    lines = [f"{len(rows)} sets run; C1-C4 held per set (0..4): {np.bincount(held, minlength=5).tolist()}",
             f"{len(mapped)} sets mapped; C1-C4, C6-C8 held per mapped set (0..7): "
             f"{np.bincount(held_m, minlength=8).tolist()}",
             "sets holding each check: " + ", ".join(f"{k} {v}" for k, v in per.items())]
    order = sorted(range(len(rows)), key=lambda i: -rows[i]["rank"])
    for i in order[:top]:
        r = rows[i]
        desc = ", ".join(f"{k}={sets[k][i]:.4g}" for k in LEAVES)
        amps = " ".join(f"{k[4:]}={r['amps'][k]:.2f}" for k in r["amps"])
        div = r["maps"]["diverged"] if r["maps"] else "-"
        lines.append(f"  #{i} held {sum(r['claims'].get(k, False) for k in CLAIMS)} "
                     f"{[k for k, v in r['claims'].items() if v]} | {desc} | div {div} | {amps}")
    return lines


def row_of(f: dict) -> dict:
    """A set's row from its runs: C1-C4 and the Fig. 6b numbers (maps come later, map_update)."""
    claims = score_set(f, {})
    amps = {k: (f[k].get("amplitude", float("nan")) if not f[k].get("diverged") else float("nan"))
            for k in CELLS if k.startswith("amp")}
    short = {cell: {x: f[cell].get(x) for x in ("phi_mean", "phi_bar", "phi_R", "amplitude", "alternation",
                                                  "recurrence", "speed_cv", "diverged")} for cell in CELLS}
    return {"claims": claims, "circular": score_circular(f), "maps": None, "amps": amps, "runs": short,
            "measured": {}, "rank": rank(claims, {"diverged": 0}, 1)}


def map_update(row: dict, mc: dict, ms: dict, cells: int) -> None:
    row["claims"] |= {k: bool(v[0]) for k, v in mc.items()}
    row["maps"], row["measured"] = ms, {k: v[1] for k, v in mc.items()}
    row["rank"] = rank(row["claims"], ms, cells)


def screen_rank(row: dict) -> float:
    """Order for the maps: C1-C4 and the Fig. 6b numbers held (C2 then C1 breaking ties, as calibrate.rank_key)."""
    c = row["claims"]
    return sum(c.get(k, False) for k in ("C1", "C2", "C3", "C4", "amp_i", "amp_iii")) + 0.5 * c["C2"] + 0.25 * c["C1"]


def main(argv=None) -> int:
    a = parse(argv)
    a.out_dir.mkdir(parents=True, exist_ok=True)
    out = a.out_dir / "wide.npz"
    sets = sobol_sets(a.n, a.seed)
    config = {"n": a.n, "map": a.map, "seed": a.seed, "model": a.tension_model, "ranges": RANGES, "cells": CELLS,
              "design": "scrambled Sobol (scipy.stats.qmc), log-uniform where the range is logarithmic"}
    rows: list[dict] = []
    if out.exists():
        with np.load(out) as z:
            stored = json.loads(str(z["config_json"]))
            # a Sobol sequence's first points do not depend on how many are drawn: a longer or shorter
            # search over the same design resumes from the sets done (and stops at its own n)
            if {k: v for k, v in stored.items() if k != "n"} == {k: v for k, v in json.loads(
                    json.dumps(config)).items() if k != "n"}:
                rows = json.loads(str(z["rows_json"]))
                sets = sobol_sets(max(a.n, len(rows)), a.seed)
                print(f"calibrate_wide: resuming, {len(rows)}/{a.n} sets run, "
                      f"{sum(r['maps'] is not None for r in rows)} mapped", file=sys.stderr)
    if a.rescore:
        print("\n".join(summary(sets, rows)))
        return 0
    t0, done0 = time.time(), len(rows)
    for s in range(len(rows), a.n, a.chunk):  # phase 1: every set's seven runs
        c = {k: v[s:s + a.chunk] for k, v in sets.items()}
        rows += [row_of(f) for f in runs(c, a.tension_model)]
        save(out, sets, rows, config)
        rate = (len(rows) - done0) / (time.time() - t0)
        print(f"calibrate_wide: runs {len(rows)}/{a.n} sets saved; {rate * 60:.1f} sets/min, "
              f"ETA {(a.n - len(rows)) / rate / 60:.1f} min (load {os.getloadavg()[0]:.1f})",
              file=sys.stderr, flush=True)
    t1 = time.time()
    top = a.n if a.map_top is None else min(a.map_top, a.n)
    order = sorted(range(min(len(rows), a.n)), key=lambda i: (-screen_rank(rows[i]), i))[:top]
    todo = [i for i in order if rows[i]["maps"] is None]
    print(f"calibrate_wide: maps {a.map} x {a.map} x 2 layers for {top} sets ({len(todo)} to do)", file=sys.stderr)
    for s in range(0, len(todo), a.chunk):  # phase 2: maps of the best `top` sets by their runs
        idx = np.array(todo[s:s + a.chunk])
        c = {k: v[idx] for k, v in sets.items()}
        res = maps(c, a.tension_model, a.map, a.out_dir / f"maps_{idx[0]}_{idx.size}.chunks", a.jobs)
        for j, i in enumerate(idx):
            map_update(rows[i], map_claims(res, j), map_summary(res, j), a.map * a.map)
        save(out, sets, rows, config)
        done = s + idx.size
        rate = done / (time.time() - t1)
        print(f"calibrate_wide: maps {done}/{len(todo)} sets saved; {rate * 60:.1f} sets/min, "
              f"ETA {(len(todo) - done) / rate / 60:.1f} min (load {os.getloadavg()[0]:.1f})",
              file=sys.stderr, flush=True)
    lines = summary(sets, rows[: a.n]) + [f"wall {time.time() - t0:.0f} s this call; load {os.getloadavg()[0]:.1f}"]
    (a.out_dir / "wide.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
