"""Where a Fig. 6 sweep's time goes, adaptive (default of the library) and rk4 (default of the command).

    python benchmarks/profile_sweep.py [--cells 64] [--lanes 32,64,128,256]

In CPU seconds of this process (time.process_time), so a shared machine inflates the numbers less than
wall time would; cells drawn (seed 0) from the 201 x 201 grid, 80 s, window 70-80 s, phi0 pi/2.
Rows: import; compile of each path; adaptive per-cell cost and its solver steps by mode (lanes wait
for none: vmap width 1 on the CPU, but a stopped or chaotic cell takes more steps); the saved window's
share (two-phase vs default); rk4 per-cell cost with the window's running sums (what a sweep computes) and
saving the window's samples instead (``fixed_batch``), per lane count.
"""

from __future__ import annotations

import argparse
import time

c_import = time.process_time()
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import mpajax  # noqa: E402, F401

c_import = time.process_time() - c_import


def cpu(f, *a, reps=1):
    c = time.process_time()
    for _ in range(reps):
        jax.block_until_ready(f(*a))
    return (time.process_time() - c) / reps


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=64)
    ap.add_argument("--lanes", default="32,64,128,256")
    a = ap.parse_args(argv)
    from mpajax import Params
    from mpajax._fixedstep import fixed_batch, fixed_metrics
    from mpajax._modes import MODE_NAMES, classify_mode
    from mpajax._settings import FIXED_STEP, Settings
    from mpajax._sweep import sweep_cells

    print(f"import jax + mpajax: {c_import:.2f} s cpu")
    rng = np.random.default_rng(0)
    om_ax, sg_ax = np.linspace(-2 * np.pi, 2 * np.pi, 201), np.linspace(-0.2, 0.2, 201)
    n = a.cells

    def cells(k):
        return {"omega": om_ax[rng.integers(0, 201, k)], "sigma": sg_ax[rng.integers(0, 201, k)],
                "phi0": np.full(k, np.pi / 2)}

    c = cells(n)
    one = {k: v[:1] for k, v in c.items()}
    for label, kw in (("adaptive", {}), ("adaptive --two-phase", {"two_phase": True})):
        t_first = cpu(lambda kw=kw: sweep_cells(one, lanes=n, **kw))  # compile + one padded batch of n
        t = cpu(lambda kw=kw: sweep_cells(c, lanes=n, **kw))
        m = sweep_cells(c, lanes=n, **kw)
        print(f"{label:22s}: compile ~{max(t_first - t, 0):.2f} s cpu; {1e3 * t / n:.2f} ms cpu/cell; solver steps "
              f"per cell mean {m['num_steps'].mean():.0f}")
        if not kw:
            mode = classify_mode(m)
            for i, name in enumerate(MODE_NAMES):
                steps = m["num_steps"][mode == i]
                if steps.size:
                    print(f"    {name:9s} {steps.size:3d} cells, steps mean {steps.mean():6.0f} max {steps.max():6d}")
    st = Settings(t_final=80.0, window=(70.0, 80.0), dt=0.01, method="rk4", step=FIXED_STEP)
    ts = st.window_times()
    base = Params()
    for lanes in (int(x) for x in a.lanes.split(",")):
        x = {k: jnp.asarray(v) for k, v in cells(lanes).items()}
        full = jax.jit(lambda q: fixed_metrics(q, base, ts, st.t_final, st.step))  # the lockstep loop
        loop = jax.jit(lambda q: fixed_batch(q, base, ts, 80.0, FIXED_STEP))
        t_c = cpu(full, x)
        reps = max(1, 512 // lanes)
        t_full = cpu(full, x, reps=reps)
        loop(x)
        t_loop = cpu(loop, x, reps=reps)
        print(f"rk4 step {FIXED_STEP:g} s, {lanes:4d} lanes: compile+first {t_c:.2f} s cpu; {1e3 * t_full / lanes:.3f} "
              f"ms cpu/cell with the window's running sums (every metric), {1e3 * t_loop / lanes:.3f} saving the "
              f"window's samples instead; {1e9 * t_full / lanes / (4 * round(80 / FIXED_STEP)):.0f} ns per "
              "evaluation and lane")

if __name__ == "__main__":
    main()
