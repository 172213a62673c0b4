"""Calibrate the parameters the paper leaves out against claims C1-C4 (docs/claims.md) and the Fig. 6b amplitudes.

Random search (log-uniform where a parameter spans decades), every candidate run at the fig5,
fig7 and fig9 settings and on four Fig. 6b cells (CELLS) in one vmapped call per chunk. C1-C4 are
scored by mpajax._claims (the paper's measure, phi_mean, with the circular one beside it); the
Fig. 6b numbers (amplitude about pi/3 in region i, about pi/6 in region iii, at omega > 0) by
``fig6b_checks``. Writes results/calibration.npz (every candidate, its features and claim
booleans) and prints the best sets. ``--rescore FILE`` scores a file's stored features again with
the current claim code (no runs).

    python experiments/calibrate.py --n 256 --seed 0 [--slack] [--tension-model linear]
    python experiments/calibrate.py --rescore results/cal_pm0.npz
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

import mpajax as mp
from mpajax import claim_checks, divergence_code, run_features, simulate_batch

RANGES = {  # name: (lo, hi, log?)
    "braid_deg": (15.0, 35.0, False),
    "A": (10e3, 300e3, True),
    "gamma": (10.0, 2000.0, True),  # magnitude; gamma = -value
    "wall": (0.5e-3, 3e-3, False),
    "C1": (30e3, 1e6, True),
    "C2": (1e3, 100e3, True),
}
PI = math.pi
# name: (omega rad/s, sigma rad/(s N)), all at phi0 = pi/2. fig5/7/9: the paper's runs (C1-C4). amp_*: Fig. 6b at
# omega > 0 (C7's numbers): region i (large positive sigma, amplitude about pi/3 in the paper) and region iii
# (= region II, small |sigma|, about pi/6) on two rows, inside the regions of the defaults' 31 x 31 map.
CELLS = {
    "fig5": (0.2 * PI, -0.075), "fig7": (0.2 * PI, -0.170), "fig9": (0.2 * PI, 0.050),
    "amp_i_0.8": (0.8 * PI, 0.170), "amp_i_1.4": (1.4 * PI, 0.180),
    "amp_iii_0.8": (0.8 * PI, -0.020), "amp_iii_1.4": (1.4 * PI, -0.020),
}
TARGET_AMP = {"amp_i": PI / 3, "amp_iii": PI / 6}
AMP_TOL = 0.3  # relative: the tolerance of C7's amplitude steps in mpajax._claims.sweep_claims


def fig6b_checks(f: dict) -> dict:
    """The Fig. 6b numbers on the amp_* cells: "i" and "iii" hold when every cell of the region is within
    AMP_TOL of its amplitude (a diverged cell fails)."""
    out = {}
    for pre, target in TARGET_AMP.items():
        vals = [f[c].get("amplitude", float("nan")) for c in f if c.startswith(pre + "_")]
        out[pre[4:]] = bool(vals) and all(abs(v - target) < AMP_TOL * target for v in vals)
    return out


def score(f: dict) -> dict:
    """C1-C4 (mpajax._claims.claim_checks, the paper's measure) and the Fig. 6b numbers of one candidate."""
    c = claim_checks(f["fig5"], f["fig7"], f["fig9"], float(f["A"]))
    return c | {f"amp_{k}": v for k, v in fig6b_checks(f).items()}


def score_circular(f: dict) -> dict:
    """C1-C4 read through the circular mean and phi_R (shown beside the paper's measure; {} if the claim code
    has no such measure)."""
    import inspect

    if "measure" not in inspect.signature(claim_checks).parameters:
        return {}
    return claim_checks(f["fig5"], f["fig7"], f["fig9"], float(f["A"]), measure="circular")


def sample(n, rng):
    out = {}
    for k, (lo, hi, log) in RANGES.items():
        u = rng.uniform(size=n)
        out[k] = np.exp(np.log(lo) + u * (np.log(hi) - np.log(lo))) if log else lo + u * (hi - lo)
    return out


def params_file_set(path) -> dict:
    """The six unknowns of a parameter file (experiments/params/*.json, params_json of an output)."""
    d = json.loads(Path(path).read_text())
    return {"braid_deg": math.degrees(d["braid_angle"]), "A": d["A"], "gamma": -d["gamma"], "wall": d["wall"],
            "C1": d["C1"], "C2": d["C2"]}


def centres(path) -> dict:
    """Sets to refine around: the best 12 of an earlier output (.npz), or the sets of parameter files (.json,
    several joined by commas; "defaults" for the shipped defaults)."""
    if str(path).endswith(".npz"):
        z = np.load(path)
        claims = [score(f) for f in json.loads(str(z["features_json"]))]
        best = np.argsort(-np.array([rank_key(c) for c in claims]))[:12]
        return {k: np.asarray(z[k])[best] for k in RANGES}
    sets = []
    for item in str(path).split(","):
        if item == "defaults":
            p = mp.Params()
            sets.append({"braid_deg": math.degrees(float(p.mpa.braid_angle)), "A": float(p.controller.A),
                         "gamma": -float(p.mpa.gamma), "wall": float(p.mpa.wall), "C1": float(p.mpa.C1),
                         "C2": float(p.mpa.C2)})
        else:
            sets.append(params_file_set(item))
    return {k: np.array([s[k] for s in sets]) for k in RANGES}


def sample_around(path, n, rng, spread=0.25):
    """Local refinement: perturb the centres (log-normal for log ranges, clipped)."""
    z = centres(path)
    pick = rng.integers(0, len(z["A"]), size=n)
    out = {}
    for k, (lo, hi, log) in RANGES.items():
        base = z[k][pick]
        if log:
            v = base * np.exp(spread * np.log(hi / lo) * 0.25 * rng.standard_normal(n))
        else:
            v = base + spread * (hi - lo) * 0.25 * rng.standard_normal(n)
        out[k] = np.clip(v, lo, hi)
    return out


def batched_params(c, model, slack):
    """One Params whose leaves are (k n,) arrays: each candidate at the k CELLS."""
    k = len(CELLS)
    rep = {name: np.repeat(v, k) for name, v in c.items()}
    om = np.tile(np.array([v[0] for v in CELLS.values()]), len(c["A"]))
    sig = np.tile(np.array([v[1] for v in CELLS.values()]), len(c["A"]))
    mpa = mp.MPA(braid_angle=jnp.asarray(np.radians(rep["braid_deg"])), wall=jnp.asarray(rep["wall"]),
                 C1=jnp.asarray(rep["C1"]), C2=jnp.asarray(rep["C2"]), gamma=jnp.asarray(-rep["gamma"]),
                 tension_model=model, slack=slack)
    ctrl = mp.Controller(omega=jnp.asarray(om), sigma=jnp.asarray(sig), A=jnp.asarray(rep["A"]), phi0=math.pi / 2)
    return mp.Params(mp.Pendulum(), mpa, ctrl)


def cell_params(c, i, omega, sigma, model, slack):
    return mp.Params().replace(braid_angle=math.radians(c["braid_deg"][i]), wall=c["wall"][i], C1=c["C1"][i],
                               C2=c["C2"][i], gamma=-c["gamma"][i], A=c["A"][i], omega=omega, sigma=sigma,
                               tension_model=model, slack=slack)


def evaluate(c, model, slack, chunk=48, rtol=1e-7, atol=1e-8):
    n = len(c["A"])
    ts = np.round(np.arange(6000, 8001) * 0.01, 10)  # 60-80 s
    feats, claims = [], []
    t0 = time.time()
    for s in range(0, n, chunk):
        sl = {k: v[s:s + chunk] for k, v in c.items()}
        m = len(sl["A"])
        _, ys, _, div, _, _ = simulate_batch(batched_params(sl, model, slack), ts, 80.0, rtol=rtol, atol=atol)
        ys, div = np.asarray(ys), np.asarray(divergence_code(div))  # Divergence items -> stored codes
        k = len(CELLS)
        for i in range(m):
            f = {"A": float(sl["A"][i])}
            for j, (name, (om, sig)) in enumerate(CELLS.items()):
                p = cell_params(sl, i, om, sig, model, slack)
                f[name] = run_features(ts, ys[i * k + j], p)
                f[name]["cause"] = mp.DIVERGENCE_CAUSES[int(div[i * k + j])]
            feats.append(f)
            claims.append(score(f))
        done = s + m
        rate = done / (time.time() - t0)
        print(f"  {done}/{n} sets, {rate:.2f} sets/s, ETA {(n - done) / rate:.0f} s", flush=True)
    return feats, claims


def rank_key(c: dict) -> float:
    """Order of the sets: claims and Fig. 6b numbers held, C2 then C1 breaking ties."""
    return sum(bool(v) for v in c.values()) + 0.5 * c.get("C2", False) + 0.25 * c.get("C1", False)


def load(path) -> dict:
    """A calibration file as {values..., feats, claims} (claims scored again by the current code)."""
    z = np.load(path)
    feats = json.loads(str(z["features_json"]))
    out = {k: np.asarray(z[k]) for k in RANGES}
    out["feats"] = feats
    out["claims"] = [score(f) for f in feats]
    out["config"] = json.loads(str(z["config_json"]))
    return out


def save(path, c, feats, claims, config):
    path.parent.mkdir(parents=True, exist_ok=True)
    n = len(feats)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, **{k: v[:n] for k, v in c.items()}, score=np.array([rank_key(x) for x in claims]),
             claims_json=json.dumps(claims), features_json=json.dumps(feats, default=float),
             config_json=json.dumps(config))
    tmp.replace(path)


def summary(c, feats, claims, top=8) -> list[str]:
    names = list(claims[0]) if claims else []
    held = np.array([sum(cl.values()) for cl in claims])
    counts = {k: int(sum(cl[k] for cl in claims)) for k in names}
    lines = [f"{len(claims)} sets; claims held per set: {np.bincount(held, minlength=len(names) + 1).tolist()} "
             f"(sets with 0..{len(names)}); per claim: {counts}"]
    g = {k: float("nan") for k in ("phi_mean", "phi_bar", "phi_R", "amplitude")}
    for i in sorted(range(len(claims)), key=lambda i: -rank_key(claims[i]))[:top]:
        desc = ", ".join(f"{k}={c[k][i]:.4g}" for k in RANGES)
        f5, f7 = g | feats[i]["fig5"], g | feats[i]["fig7"]
        amps = " ".join(f"{k[4:]}={feats[i][k].get('amplitude', float('nan')):.2f}" for k in CELLS
                        if k.startswith("amp"))
        lines.append(f"  {held[i]} {[k for k, v in claims[i].items() if v]} {desc} | fig5 "
                     f"phi_mean={f5['phi_mean']:.2f} R={f5['phi_R']:.2f} amp={f5['amplitude']:.2f} | fig7 "
                     f"phi_mean={f7['phi_mean']:.2f} "
                     f"(circ {f7['phi_bar']:.2f}, R {f7['phi_R']:.2f}) amp={f7['amplitude']:.2f} | {amps}")
    return lines


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=128)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--slack", action="store_true")
    ap.add_argument("--tension-model", default="linear", choices=["linear", "conservation"])
    ap.add_argument("--chunk", type=int, default=48)
    ap.add_argument("--out", type=Path, default=Path("results/calibration.npz"))
    ap.add_argument("--around", help="refine around the best sets of an earlier output (.npz) or around parameter "
                    "files (.json, comma-separated; 'defaults' for the shipped defaults)")
    ap.add_argument("--spread", type=float, default=0.25)
    ap.add_argument("--rescore", type=Path, help="score this file's stored features again and print (no runs)")
    ap.add_argument("--quick", action="store_true", help="4 sets in one chunk (also MPAJAX_QUICK=1)")
    a = ap.parse_args(argv)
    if a.rescore:
        d = load(a.rescore)
        print("\n".join(summary(d, d["feats"], d["claims"])))
        return 0
    if os.environ.get("MPAJAX_QUICK", "0") not in ("", "0") or a.quick:
        a.n, a.chunk = min(a.n, 4), min(a.chunk, 4)
    if a.n < 1 or a.chunk < 1:
        ap.error("--n and --chunk must be >= 1")
    rng = np.random.default_rng(a.seed)
    c = sample_around(a.around, a.n, rng, spread=a.spread) if a.around else sample(a.n, rng)
    config = {"model": a.tension_model, "slack": a.slack, "seed": a.seed, "n": a.n, "cells": CELLS,
              "around": str(a.around) if a.around else None, "spread": a.spread}
    feats, claims = [], []
    if a.out.exists():  # resumable: the sample is fixed by the seed; finished chunks are kept
        d = load(a.out)
        if d["config"] == json.loads(json.dumps(config)):
            feats, claims = d["feats"], d["claims"]
            print(f"  resuming: {len(feats)}/{a.n} sets done", flush=True)
    for s in range(len(feats), a.n, a.chunk):
        sl = {k: v[s:s + a.chunk] for k, v in c.items()}
        f, cl = evaluate(sl, a.tension_model, a.slack, a.chunk)
        feats += f
        claims += cl
        save(a.out, c, feats, claims, config)
        print(f"  {len(feats)}/{a.n} sets saved to {a.out}", flush=True)
    print(f"{a.tension_model}, slack={a.slack}: " + "\n".join(summary(c, feats, claims)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
