"""Measure claims C1-C4 for the current default parameters and print them, under the paper's measure (phi_mean) and
the circular one (phi_bar, phi_R).

    python experiments/check_claims.py [--tension-model conservation] [--json results/claims.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import mpajax as mp
from mpajax import MEASURES, claim_checks, run_features


def measure(base: mp.Params) -> dict:
    feats = {}
    for name in ("fig5", "fig7", "fig9"):
        p, _ = mp.preset(name, base)
        sol = mp.simulate(p, 80.0)
        feats[name] = run_features(sol.t, sol.y, p) | {"cause": sol.cause}
    A = float(base.controller.A)
    return {"features": feats,
            "claims": {m: claim_checks(feats["fig5"], feats["fig7"], feats["fig9"], A, m) for m in MEASURES}}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tension-model", default="linear", choices=["linear", "conservation"])
    ap.add_argument("--slack", action="store_true")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    base = mp.Params().replace(tension_model=a.tension_model, slack=a.slack)
    out = measure(base)
    for name, f in out["features"].items():
        keys = ("phi_mean", "phi_bar", "phi_R", "amplitude", "recurrence", "speed_cv", "alternation", "speed1", "swing",
                "p_min", "eq9_residual")
        print(name, f["cause"], ", ".join(f"{k}={f[k]:.4g}" for k in keys if k in f))
    for m, c in out["claims"].items():
        print(a.tension_model, "slack" if a.slack else "taut", f"{m} measure:", c)
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(out, indent=1, default=float))


if __name__ == "__main__":
    main()
