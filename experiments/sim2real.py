"""Sim-to-real report on a virtual "real rig" whose actuators differ from the simulator's defaults.

    python experiments/sim2real.py [--out-dir results/sim2real] [--preset fig5] [--duration 30] [--seed 1]
                                   [--split 0.5] [--horizon 1.5] [--pty]

The real rig: the virtual rig (``mpajax.rig.virtual``: the plant of Eqs. 1-5 in float64 NumPy with a 50 ms
regulator lag at 1 kHz, the firmware, sensors quantised with noise) under the bridge's control loop, run with
``REAL``: the conservation-law tension model (Eq. 14) with a braid angle of 31.5 deg (default 28.5),
C1 = 0.39 MPa (0.30) and gamma = -80 N s/m (-150). By default it is stepped in this process with a 2 ms
command latency (``mpajax.rig.virtual_log``: deterministic, independent of the machine's load); with
``--pty`` it runs as ``mpajax virtual-rig`` + ``mpajax rig`` over a pseudo-terminal at 5x speed
(``mpajax._reproduce.rig_log``), where a loaded machine delays commands and can trip the firmware's 200 ms
watchdog (vented stretches are left out of the scores).

The simulator's "before" is the default Params (linear Eq. 18 model, calibrated defaults) with the log's
controller settings. "after": the static fits of the first ``split`` of the log, linear (S1..S4, gamma) and
conservation (braid angle, C1, C2, gamma). ``true``: the real rig's own parameters in the simulator, the
floor that parameter identification alone can reach.

Writes sim2real.png (before vs after linear), sim2real.json, sim2real.md and the log, real_rig.csv (which
``mpajax identify OUT/real_rig.csv --report DIR`` takes too). About 40 s on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import warnings
from pathlib import Path

REAL = {"tension_model": "conservation", "braid_angle": math.radians(31.5), "C1": 0.39e6, "gamma": -80.0}


def parse(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out-dir", type=Path, default=Path("results/sim2real"))
    ap.add_argument("--preset", default="fig5", help="the experiment the rig runs (default fig5)")
    ap.add_argument("--duration", type=float, default=30.0, help="rig time, s (default 30)")
    ap.add_argument("--speed", type=float, default=5.0, help="virtual rig speed-up (default 5)")
    ap.add_argument("--seed", type=int, default=1, help="sensor-noise seed of the virtual rig")
    ap.add_argument("--split", type=float, default=0.5, help="identification fraction of the log")
    ap.add_argument("--horizon", type=float, default=1.5, help="prediction horizon per restart, s")
    ap.add_argument("--pty", action="store_true", help="run the rig over a pty (mpajax virtual-rig + mpajax rig)")
    return ap.parse_args(argv)


def real_params(real: dict | None = None):
    from mpajax import Params

    return Params().replace(**(REAL if real is None else real))


def compute(out_dir: Path | str = "results/sim2real", *, preset: str = "fig5", duration: float = 30.0,
            speed: float = 5.0, seed: int = 1, split: float = 0.5, horizon: float = 1.5,
            real: dict | None = None, pty: bool = False) -> dict:
    """Make the real-rig log, fit both models on its first ``split``, score every set on the rest."""

    from mpajax import Params
    from mpajax import preset as named
    from mpajax.identify import identify_split, sim_to_real, virtual_log, with_log_controller
    from mpajax.results import rig_log
    from mpajax.rig.runlog import copy_log, load_log

    t0 = time.time()
    truth = real_params(real)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "real_rig.csv"
    if pty:  # cached by its settings under OUT/cache, copied to OUT/real_rig.csv
        copy_log(rig_log(preset, out, duration=duration, speed=speed, seed=seed, base=truth), path)
        log = load_log(path)
    else:
        log = virtual_log(named(preset, truth)[0], duration, seed=seed, path=path, preset=preset)
    before = with_log_controller(Params(), log)
    fits = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # NaN rows: none in a complete virtual-rig log
        for model in ("linear", "conservation"):
            fits[model] = identify_split(log, before, model=model, split=split)
    res = sim_to_real(log, before, fits["linear"][0], split=split, horizon=horizon,
                      extra={"after_conservation": fits["conservation"][0], "true": truth})
    res["fits"] = {m: f.to_dict() for m, (_, f, _) in fits.items()}
    res["real_rig"] = {k: (v if isinstance(v, str) else float(v)) for k, v in (REAL if real is None else real).items()}
    res["log"] = {"path": str(path), "preset": preset, "duration": duration, "seed": seed, "samples": len(log),
                  "source": f"pty at {speed:g}x" if pty else "in-process, 2 ms latency",
                  "missed": int(log.data["missed"][-1])}
    res["seconds"] = time.time() - t0
    return res


def notes(res: dict) -> list[str]:
    r, f = res["real_rig"], res["fits"]
    lin, con = f["linear"]["values"], f["conservation"]["values"]
    return [
        f"Real rig (virtual): {r['tension_model']} model, braid angle {math.degrees(r['braid_angle']):.1f} deg, "
        f"C1 {r['C1'] / 1e6:.3g} MPa, gamma {r['gamma']:g} N s/m; the simulator's defaults: linear model, 28.5 deg, "
        f"0.3 MPa, -150 N s/m. Log: {res['log']['preset']}, {res['log']['duration']:g} s "
        f"({res['log']['source']}), seed {res['log']['seed']}, {res['log']['samples']} samples.",
        f"Linear fit (after): S1..S4 = {lin['S1']:.4g}, {lin['S2']:.4g}, {lin['S3']:.4g}, {lin['S4']:.4g}, "
        f"gamma {lin['gamma']:.4g}; residual RMS {f['linear']['rms']:.3g} N. Conservation fit (after_conservation): "
        f"braid {math.degrees(con['braid_angle']):.2f} deg, C1 {con['C1'] / 1e6:.4g} MPa, "
        f"C2 {con['C2'] / 1e6:.4g} MPa, gamma {con['gamma']:.4g}; residual RMS {f['conservation']['rms']:.3g} N.",
        "true: the real rig's parameters in the simulator. What is left there is what parameters cannot fix: the "
        "closed-loop simulator has no regulator lag (50 ms on the rig) and no command latency.",
    ]


def plot(res: dict, path: Path | str) -> None:
    from mpajax.identify import plot_sim_to_real

    c = res["controller"]
    plot_sim_to_real(res, path, title=(
        f"sim-to-real, virtual real rig ({res['log']['preset']}: omega {c['omega'] / math.pi:.2g}pi rad/s, "
        f"sigma {c['sigma']:g}): before = defaults, after = linear fit of {res['t_split']:.0f} s; held-out "
        f"{res['t_split']:.0f}-{res['t_end']:.0f} s"))


def write(res: dict, out_dir: Path | str) -> list[Path]:
    from mpajax import atomic_path
    from mpajax.identify import report_markdown, to_json

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "sim2real.png", out / "sim2real.json", out / "sim2real.md"]
    plot(res, paths[0])
    with atomic_path(paths[1]) as tmp:
        Path(tmp).write_text(json.dumps(to_json(res), indent=1))
    with atomic_path(paths[2]) as tmp:
        Path(tmp).write_text(report_markdown(res, "Sim-to-real report: virtual real rig", notes(res)))
    return paths


def main(argv=None) -> int:
    a = parse(sys.argv[1:] if argv is None else argv)
    res = compute(a.out_dir, preset=a.preset, duration=a.duration, speed=a.speed, seed=a.seed, split=a.split,
                  horizon=a.horizon, pty=a.pty)
    for p in write(res, a.out_dir):
        print(p)
    s = res["summary"]
    for k in ("pred_theta_rms", "pred_phi_rms", "pred_open_loop_theta_rms", "replay_theta_rms"):
        print(f"{k:26s} " + "  ".join(f"{n} {s[n][k]:.4g}" for n in s))
    print(f"{res['seconds']:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
