"""How the fixed-step kernel's speed depends on XLA's CPU threads and on processes versus host devices.

    python benchmarks/threads.py [--lanes 1024] [--steps 400] [--rounds 2]

Each configuration is a fresh process (or two) running the sweep's own pool and window programs
(``_fixedstep._bound``, what ``run_cells`` calls) on ``--lanes`` lanes per device of Fig. 6 cells (seed 0,
80 s, window 70-80 s, phi0 pi/2), warm (the second and later calls; the best of three), with the cells'
results left aside. Printed: ns of wall time per lane-step on each device and the machine's lane-steps per
second, with the ratio to the first configuration measured in the same round:

- ``pinned``: one process on one core, one device (XLA's thread pool sized by the one core: one thread);
- ``one device``: one process free on all cores, one device (a thread per core);
- ``one device, PJRT_NPROC=1``: as above with one intra-op thread;
- ``host devices``: one process, one host device per core, each call on all of them at once (the default of
  ``mpajax sweep`` for a large rk4 grid);
- ``processes``: one pinned process per core at once (what ``--jobs`` runs), their rates added.

The rounds alternate the configurations, so a machine whose speed drifts moves them alike.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

CONFIGS = ("pinned", "one device", "one device, PJRT_NPROC=1", "host devices", "processes")


def _child(lanes: int, steps: int, devices: int) -> dict:
    import jax

    jax.config.update("jax_num_cpu_devices", devices)
    import numpy as np

    from mpajax import Params
    from mpajax._dynamics import initial_state
    from mpajax._fixedstep import _bound
    from mpajax._settings import FIXED_STEP, Settings

    st = Settings(t_final=80.0, window=(70.0, 80.0), dt=0.01, method="rk4", step=FIXED_STEP)
    base = Params()
    devs = jax.devices()[:devices]
    L = lanes * len(devs)
    rng = np.random.default_rng(0)
    om, sg = np.linspace(-2 * np.pi, 2 * np.pi, 201), np.linspace(-0.2, 0.2, 201)
    cells = {"omega": om[rng.integers(0, 201, L)], "sigma": sg[rng.integers(0, 201, L)],
             "phi0": np.full(L, np.pi / 2)}
    plan, pool, window, _ = _bound(st.window_times(), st.t_final, st.step, base, devs if len(devs) > 1 else [None])
    n_steps, i_w = plan[2], plan[5]
    y0 = np.ascontiguousarray(np.asarray(initial_state(base.replace(phi0=cells["phi0"]), np)).T)
    state = {"y": y0, "k1": np.zeros((4, L)), "fresh": np.ones(L, bool), "alive": np.ones(L, bool),
             "count": np.zeros(L, np.int32), "n_end": np.full(L, n_steps, np.int32)}
    n = np.int32(min(steps, i_w))

    def best(f):
        f()
        times = []
        for _ in range(3):
            t = time.perf_counter()
            out = f()
            times.append(time.perf_counter() - t)
        return min(times), out

    t_pool, out = best(lambda: jax.block_until_ready(pool(state, cells, n)))
    y, k1, fresh = (np.asarray(out[k]) for k in ("y", "k1", "fresh"))
    t_win, _ = best(lambda: jax.block_until_ready(window(y, k1, fresh, cells)))
    return {"pool_ns": 1e9 * t_pool / (int(n) * lanes), "window_ns": 1e9 * t_win / ((n_steps - i_w) * lanes),
            "devices": len(devs)}


def _run(config: str, args, cores: list[int]) -> dict:
    me = [sys.executable, __file__, "--child", "--lanes", str(args.lanes), "--steps", str(args.steps)]
    env = {k: v for k, v in os.environ.items() if k != "PJRT_NPROC"}

    def start(extra, core=None, env=env):
        cmd = [*me, *extra]
        pre = (lambda c=core: os.sched_setaffinity(0, {c})) if core is not None else None
        return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, text=True, preexec_fn=pre)

    if config == "pinned":
        procs = [start(["--devices", "1"], cores[0])]
    elif config == "one device":
        procs = [start(["--devices", "1"])]
    elif config == "one device, PJRT_NPROC=1":
        procs = [start(["--devices", "1"], env=dict(env, PJRT_NPROC="1"))]
    elif config == "host devices":
        procs = [start(["--devices", str(len(cores))])]
    else:
        procs = [start(["--devices", "1"], c) for c in cores]
    res = []
    for p in procs:
        out, _ = p.communicate()
        if p.returncode:
            sys.exit(f"{config}: the child failed ({p.returncode})")
        res.append(json.loads(out.strip().splitlines()[-1]))
    # the machine's rate: each device does one lane-step per pool_ns (pool_ns is per lane of it)
    rate = sum(r["devices"] / (r["pool_ns"] * 1e-9) for r in res)
    return {"pool_ns": max(r["pool_ns"] for r in res), "window_ns": max(r["window_ns"] for r in res), "rate": rate}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lanes", type=int, default=1024, help="lanes per device (default 1024, the sweep's pool)")
    ap.add_argument("--steps", type=int, default=400, help="pool steps per call (default 400, the sweep's)")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--devices", type=int, default=1, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        print(json.dumps(_child(a.lanes, a.steps, a.devices)))
        return 0
    if not hasattr(os, "sched_setaffinity"):
        sys.exit("threads.py pins processes to cores: Linux only")
    cores = sorted(os.sched_getaffinity(0))
    if len(cores) < 2:
        sys.exit("threads.py compares ways of using several cores: this process may use one")
    print(f"{len(cores)} cores, {a.lanes} lanes per device, pool calls of {a.steps} steps; wall ns per lane-step "
          f"on each device (pool, window) and the machine's pool lane-steps per second")
    for r in range(a.rounds):
        print(f"round {r + 1}:")
        first = None
        for config in CONFIGS:
            m = _run(config, a, cores)
            first = first or m["rate"]
            print(f"  {config:26s} pool {m['pool_ns']:6.1f} ns, window {m['window_ns']:6.1f} ns; "
                  f"{m['rate'] / 1e6:6.2f} M lane-steps/s ({m['rate'] / first:.2f} x pinned)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
