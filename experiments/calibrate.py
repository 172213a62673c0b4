"""Calibrate the parameters the paper leaves out against claims C1-C4 (design.md section 4).

Random search (log-uniform where a parameter spans decades), every candidate run at the fig5,
fig7 and fig9 settings in one vmapped call per chunk. Writes results/calibration.npz (every
candidate, its features and claim booleans) and prints the best sets.

    python experiments/calibrate.py --n 256 --seed 0 [--slack] [--tension-model linear]
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

import mpajax as mp
from mpajax._batch import simulate_batch
from mpajax._claims import claim_checks, run_features

RANGES = {  # name: (lo, hi, log?)
    "braid_deg": (15.0, 35.0, False),
    "A": (10e3, 300e3, True),
    "gamma": (10.0, 2000.0, True),  # magnitude; gamma = -value
    "wall": (0.5e-3, 3e-3, False),
    "C1": (30e3, 1e6, True),
    "C2": (1e3, 100e3, True),
}
SIGMAS = {"fig5": -0.075, "fig7": -0.170, "fig9": 0.050}


def sample(n, rng):
    out = {}
    for k, (lo, hi, log) in RANGES.items():
        u = rng.uniform(size=n)
        out[k] = np.exp(np.log(lo) + u * (np.log(hi) - np.log(lo))) if log else lo + u * (hi - lo)
    return out


def sample_around(path, n, rng, top=12, spread=0.25):
    """Local refinement: perturb the best sets of an earlier run (log-normal for log ranges, clipped)."""
    z = np.load(path)
    claims = json.loads(str(z["claims_json"]))
    key = np.array([sum(c.values()) + 0.5 * c["C1"] + 0.25 * c["C2"] for c in claims])
    best = np.argsort(-key)[:top]
    pick = rng.choice(best, size=n)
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
    """One Params whose leaves are (3 n,) arrays: each candidate at the three sigmas."""
    k = len(SIGMAS)
    rep = {name: np.repeat(v, k) for name, v in c.items()}
    sig = np.tile(np.array(list(SIGMAS.values())), len(c["A"]))
    mpa = mp.MPA(braid_angle=jnp.asarray(np.radians(rep["braid_deg"])), wall=jnp.asarray(rep["wall"]),
                 C1=jnp.asarray(rep["C1"]), C2=jnp.asarray(rep["C2"]), gamma=jnp.asarray(-rep["gamma"]),
                 tension_model=model, slack=slack)
    ctrl = mp.Controller(omega=0.2 * math.pi, sigma=jnp.asarray(sig), A=jnp.asarray(rep["A"]), phi0=math.pi / 2)
    return mp.Params(mp.Pendulum(), mpa, ctrl)


def cell_params(c, i, sigma, model, slack):
    return mp.Params().replace(braid_angle=math.radians(c["braid_deg"][i]), wall=c["wall"][i], C1=c["C1"][i],
                               C2=c["C2"][i], gamma=-c["gamma"][i], A=c["A"][i], sigma=sigma,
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
        ys = np.asarray(ys)
        for i in range(m):
            f = {}
            for j, (name, sig) in enumerate(SIGMAS.items()):
                p = cell_params(sl, i, sig, model, slack)
                f[name] = run_features(ts, ys[i * 3 + j], p)
                f[name]["cause"] = mp.DIVERGENCE_CAUSES[int(div[i * 3 + j])]
            feats.append(f)
            claims.append(claim_checks(f["fig5"], f["fig7"], f["fig9"], float(sl["A"][i])))
        done = s + m
        rate = done / (time.time() - t0)
        print(f"  {done}/{n} sets, {rate:.2f} sets/s, ETA {(n - done) / rate:.0f} s", flush=True)
    return feats, claims


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=128)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--slack", action="store_true")
    ap.add_argument("--tension-model", default="linear", choices=["linear", "conservation"])
    ap.add_argument("--chunk", type=int, default=48)
    ap.add_argument("--out", type=Path, default=Path("results/calibration.npz"))
    ap.add_argument("--around", type=Path, help="refine around the best sets of an earlier output")
    ap.add_argument("--spread", type=float, default=0.25)
    a = ap.parse_args(argv)
    rng = np.random.default_rng(a.seed)
    c = sample_around(a.around, a.n, rng, spread=a.spread) if a.around else sample(a.n, rng)
    feats, claims = evaluate(c, a.tension_model, a.slack, a.chunk)
    score = np.array([sum(cl.values()) for cl in claims])
    counts = {k: int(sum(cl[k] for cl in claims)) for k in ("C1", "C2", "C3", "C4")}
    print(f"{a.tension_model}, slack={a.slack}: claims held per set: {np.bincount(score, minlength=5).tolist()} "
          f"(sets with 0..4); per claim: {counts}")
    for i in np.argsort(-score)[:8]:
        desc = ", ".join(f"{k}={c[k][i]:.4g}" for k in c)
        f5, f7 = feats[i]["fig5"], feats[i]["fig7"]
        print(f"  {score[i]} {claims[i]} {desc} | fig5 phi_bar={f5.get('phi_bar', float('nan')):.2f} "
              f"amp={f5.get('amplitude', float('nan')):.2f} | fig7 phi_bar={f7.get('phi_bar', float('nan')):.2f} "
              f"amp={f7.get('amplitude', float('nan')):.2f} {f7.get('cause')}")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez(a.out, **{k: v for k, v in c.items()}, score=score,
             claims_json=json.dumps(claims), features_json=json.dumps(feats, default=float),
             config_json=json.dumps({"model": a.tension_model, "slack": a.slack, "seed": a.seed,
                                     "around": str(a.around) if a.around else None, "spread": a.spread}))


if __name__ == "__main__":
    main()
