"""Sweep throughput: mpajax's engine vs a scipy.integrate.solve_ivp loop vs a hand-written numba kernel.

    python benchmarks/sweep.py [--cells 16] [--scipy-cells 4] [--t-final 20]
    python benchmarks/sweep.py --map 64 [--adaptive]   # `mpajax sweep` (rk4) vs numba RK4 on both cores
    python benchmarks/sweep.py --map 201 --no-numba    # the 201 x 201 Fig. 6 map: cold and warm wall, peak RSS
    python benchmarks/sweep.py --map 64 --device gpu   # the same command on the GPU and on the CPU

``--map N``: N x N cells of 80 s over the whole Fig. 6 range (omega -2pi..2pi, sigma -0.2..0.2, phi0 pi/2).
The `mpajax sweep --method rk4` command runs as a subprocess from a cold start (interpreter, import,
compile, every metric and label, the file written), timed from outside; its peak RSS is the child's.
The baseline is a numba RK4 kernel (dt 2 ms, ``prange`` over the cells on every core, compile
included) computing phi_bar over the 70-80 s window, in the same run; the agreement of the two on the
cells both call locked is printed. ``--warm`` adds a second run of the map in one process (compiled).

Same cells (a regular patch of the Fig. 6 grid: no chaotic or diverging cell, where "error" has no
meaning), same model (linear tension, Eq. 18), float64. Each method's error is its final state against a
tight mpajax reference (rtol 1e-12) on the same cells; the ratios are printed at the same rtol/atol and at
matched accuracy (each baseline rerun at the loosest tolerance whose error is no larger than mpajax's on
its cells). Trajectories/s count full [0, t_final] solves. Peak memory: tracemalloc (Python heap) per
method and the process RSS.
The headline rows run on one core (mpajax on one host device, numba without prange), so their ratios
compare implementations, not core counts; ``--devices 2`` adds both-core rows (mpajax sharded over two
host devices, numba with ``prange`` over the cells on two threads).
"""

from __future__ import annotations

import argparse
import math
import platform
import resource
import time
import tracemalloc

import numpy as np


def cells(n):
    rng = np.random.default_rng(0)
    om = rng.uniform(0.1 * np.pi, 0.6 * np.pi, n)
    sg = rng.uniform(-0.08, 0.04, n)
    return om, sg


def _rss_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def run_mpajax(om, sg, t_final, rtol, atol, n_devices=1):
    """The project's engine: final state via a 3-sample window at t_final (the engine saves only its window)."""
    import jax
    import jax.numpy as jnp

    import mpajax
    from mpajax._simulate import _solve, make_solver
    from mpajax._sweep import sweep_cells

    kw = dict(t_final=t_final, window=(t_final - 0.02, t_final), rtol=rtol, atol=atol, lanes=max(1, len(om)),
              devices=jax.local_devices()[:n_devices])
    sweep_cells({"omega": om[:1], "sigma": sg[:1], "phi0": np.full(1, np.pi / 2)}, **kw)  # compile (padded)
    t0 = time.perf_counter()
    sweep_cells({"omega": om, "sigma": sg, "phi0": np.full(om.size, np.pi / 2)}, **kw)
    dt = time.perf_counter() - t0
    # final states for the error, with the same solve (the engine reduces them to metrics)
    solver = make_solver("tsit5")
    base = mpajax.Params()

    def final(o, s):
        p = base.replace(omega=o, sigma=s, phi0=jnp.asarray(np.pi / 2))
        y0 = mpajax.initial_state(p, jnp)
        return _solve(p, y0, jnp.asarray([t_final]), jnp.asarray(0.0), jnp.asarray(t_final), solver, rtol, atol,
                      jnp.asarray(1e-3), 2**20)[1][0]

    ys = np.asarray(jax.jit(lambda o, s: jax.lax.map(lambda a: final(*a), (o, s)))(jnp.asarray(om), jnp.asarray(sg)))
    return dt, ys


def run_scipy(om, sg, t_final, rtol, atol, method="RK45"):
    from scipy.integrate import solve_ivp

    import mpajax

    ys = []
    t0 = time.perf_counter()
    for o, s in zip(om, sg, strict=True):
        p = mpajax.Params().replace(omega=float(o), sigma=float(s), phi0=np.pi / 2)
        coeffs = tuple(float(c) for c in mpajax.linear_coefficients(p.mpa))
        y0 = np.array([0.0, 0.0, np.pi / 2, 0.0])
        sol = solve_ivp(lambda t, y, p=p, c=coeffs: mpajax.vector_field(t, y, p, c), (0.0, t_final), y0,
                        method=method, rtol=rtol, atol=atol)
        ys.append(sol.y[:, -1])
    return time.perf_counter() - t0, np.array(ys)


def numba_kernel():
    import numba

    @numba.njit(cache=False, fastmath=False)
    def vf(y, k, out):
        # Eqs. 1-4, 6, 7 and the linear tension Eq. 18, the same expressions as mpajax/_dynamics.py
        l0, m, g, l1, l2, l3, lw1, lw2, inertia, S1, S2, S3, S4, gamma, A, omega, sigma = k[:17]
        th, td = y[0], y[1]
        s, c = math.sin(th), math.cos(th)
        d1 = math.sqrt(l1 * l1 + l3 * l3 - 2.0 * l1 * l3 * s)
        d2 = math.sqrt(l2 * l2 + l3 * l3 + 2.0 * l2 * l3 * s)
        L1, L2 = d1 - lw1, d2 - lw2
        v1, v2 = l1 * l3 * c * td / d1, -l2 * l3 * c * td / d2
        P1, P2 = A * (1.0 - math.sin(y[2])), A * (1.0 - math.sin(y[3]))
        f1 = S1 * P1 + S2 * P1 * L1 + S3 * L1 + S4 + gamma * v1
        f2 = S1 * P2 + S2 * P2 * L2 + S3 * L2 + S4 + gamma * v2
        r1, r2 = l3 * l1 * c / d1, l3 * l2 * c / d2
        drive = 0.5 * ((f1 + f2) * (r1 - r2) + (f1 - f2) * (r1 + r2))
        out[0] = td
        out[1] = (drive - 0.5 * m * g * l0 * s) / inertia
        out[2] = omega - sigma * f1 * c
        out[3] = omega - sigma * f2 * c

    # Dormand-Prince 5(4) with FSAL and the standard step-size control
    a = np.array([[0, 0, 0, 0, 0, 0], [1 / 5, 0, 0, 0, 0, 0], [3 / 40, 9 / 40, 0, 0, 0, 0],
                  [44 / 45, -56 / 15, 32 / 9, 0, 0, 0], [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729, 0, 0],
                  [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656, 0]])
    b = np.array([35 / 384, 0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84, 0])
    e = b - np.array([5179 / 57600, 0, 7571 / 16695, 393 / 640, -92097 / 339200, 187 / 2100, 1 / 40])

    @numba.njit(cache=False)
    def solve(y0, k, t1, rtol, atol):
        y = y0.copy()
        K = np.zeros((7, 4))
        vf(y, k, K[0])
        t, h, steps = 0.0, 1e-3, 0
        yn = np.empty(4)
        while t < t1 and steps < 10_000_000:
            h = min(h, t1 - t)
            for i in range(1, 6):
                for j in range(4):
                    acc = 0.0
                    for q in range(i):
                        acc += a[i, q] * K[q, j]
                    yn[j] = y[j] + h * acc
                vf(yn, k, K[i])
            for j in range(4):
                acc = 0.0
                for q in range(6):
                    acc += b[q] * K[q, j]
                yn[j] = y[j] + h * acc
            vf(yn, k, K[6])
            err = 0.0
            for j in range(4):
                ej = 0.0
                for q in range(7):
                    ej += e[q] * K[q, j]
                sc = atol + rtol * max(abs(y[j]), abs(yn[j]))
                err += (h * ej / sc) ** 2
            err = math.sqrt(err / 4)
            if err <= 1.0:
                t += h
                y[:] = yn
                K[0] = K[6]
                steps += 1
                if abs(y[0]) > math.pi or not np.all(np.isfinite(y)):
                    break
            h *= min(5.0, max(0.2, 0.9 * (err + 1e-300) ** -0.2))
        return y

    @numba.njit(parallel=True, cache=False)
    def solve_many(y0, ks, t1, rtol, atol):
        out = np.empty((ks.shape[0], 4))
        for i in numba.prange(ks.shape[0]):
            out[i] = solve(y0, ks[i], t1, rtol, atol)
        return out

    return vf, solve, solve_many


def run_numba(om, sg, t_final, rtol, atol, kern, parallel=False):
    import mpajax

    vf, solve, solve_many = kern
    ks = []
    for o, s in zip(om, sg, strict=True):
        p = mpajax.Params().replace(omega=float(o), sigma=float(s), phi0=np.pi / 2)
        pe, mp, c = p.pendulum, p.mpa, p.controller
        S = [float(x) for x in mpajax.linear_coefficients(mp)]
        ks.append(np.array([pe.l0, pe.m, pe.g, pe.l1, pe.l2, pe.l3, pe.lw1, pe.lw2, pe.I, *S, mp.gamma, c.A, c.omega,
                            c.sigma], float))
    # check the kernel's vector field against mpajax's NumPy path before timing it
    y = np.array([0.3, -0.4, 1.0, 0.2])
    out = np.empty(4)
    vf(y, ks[0], out)
    ref = mpajax.vector_field(0.0, y, p.replace(omega=float(om[-1]), sigma=float(sg[-1])))
    vf(y, ks[-1], out)
    assert np.allclose(out, ref, rtol=1e-12, atol=1e-12), (out, ref)
    y0 = np.array([0.0, 0.0, np.pi / 2, 0.0])
    if parallel:
        K = np.array(ks)
        solve_many(y0, K[:2], 0.1, rtol, atol)  # compile
        t0 = time.perf_counter()
        ys = solve_many(y0, K, t_final, rtol, atol)
        return time.perf_counter() - t0, ys
    solve(y0, ks[0], 0.1, rtol, atol)  # compile
    t0 = time.perf_counter()
    ys = np.array([solve(y0, k, t_final, rtol, atol) for k in ks])
    return time.perf_counter() - t0, ys


def numba_rk4_kernel():
    """Fixed-step RK4 over many cells with ``prange``: dt 2 ms, phi_bar over the window (issue 16's baseline)."""
    import numba

    vf = numba_kernel()[0]

    @numba.njit(cache=False)
    def one(y0, k, dt, n_steps, w0, every):
        y, k1, k2, k3, k4, yt = y0.copy(), np.empty(4), np.empty(4), np.empty(4), np.empty(4), np.empty(4)
        c = s = 0.0
        n = 0
        amp = -1e300
        for i in range(1, n_steps + 1):
            vf(y, k, k1)
            for j in range(4):
                yt[j] = y[j] + 0.5 * dt * k1[j]
            vf(yt, k, k2)
            for j in range(4):
                yt[j] = y[j] + 0.5 * dt * k2[j]
            vf(yt, k, k3)
            for j in range(4):
                yt[j] = y[j] + dt * k3[j]
            vf(yt, k, k4)
            for j in range(4):
                y[j] += dt / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
            if abs(y[0]) > math.pi or not np.all(np.isfinite(y)):
                return np.nan, np.nan, 1.0
            if i >= w0 and (i - w0) % every == 0:
                c += math.cos(y[2] - y[3])
                s += math.sin(y[2] - y[3])
                amp = max(amp, y[0])
                n += 1
        return math.atan2(s, c) % (2 * math.pi), math.hypot(c, s) / n, 0.0

    @numba.njit(parallel=True, cache=False)
    def many(y0, ks, dt, n_steps, w0, every):
        out = np.empty((ks.shape[0], 3))
        for i in numba.prange(ks.shape[0]):
            out[i, 0], out[i, 1], out[i, 2] = one(y0, ks[i], dt, n_steps, w0, every)
        return out

    return many


def _numba_params(om, sg):
    import mpajax

    p = mpajax.Params()
    pe, mp, c = p.pendulum, p.mpa, p.controller
    S = [float(x) for x in mpajax.linear_coefficients(mp)]
    k = np.array([pe.l0, pe.m, pe.g, pe.l1, pe.l2, pe.l3, pe.lw1, pe.lw2, pe.I, *S, mp.gamma, c.A, 0.0, 0.0], float)
    ks = np.tile(k, (om.size, 1))
    ks[:, -2], ks[:, -1] = om, sg
    return ks


def run_map(a):
    """``--map N``: the `mpajax sweep` command (cold, as a subprocess) against numba RK4 on both cores."""
    import json
    import os
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    n = a.map
    om, sg = np.linspace(-2 * np.pi, 2 * np.pi, n), np.linspace(-0.2, 0.2, n)
    O, S = np.meshgrid(om, sg, indexing="ij")
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, load average "
          f"{os.getloadavg()[0]:.1f} at start; {n} x {n} = {n * n} cells of 80 s, phi0 pi/2")
    rows = {}
    if a.device == "gpu":
        try:
            import jax

            gpus = jax.devices("gpu")
        except RuntimeError:
            gpus = []
        if not gpus:
            print("--device gpu: no GPU visible to jax here (install jax[cuda12] on a machine with an NVIDIA GPU: "
                  "pip install -e . \"jax[cuda12]\")", file=sys.stderr)
            return 2
    tmp = Path(tempfile.mkdtemp(prefix="mpajax-bench-"))

    def command(label, extra, env_extra):
        out = tmp / f"{label.replace(' ', '_')}.npz"
        cmd = [sys.executable, "-c", "import sys; from mpajax.cli import main; sys.exit(main())", "sweep",
               f"--omega=-2pi:2pi:{n}", f"--sigma=-0.2:0.2:{n}", "--phi0", "pi/2", "--out", str(out), "--clean",
               "--quiet", *extra]
        env = dict(os.environ, **env_extra)
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        rows[label] = n * n / wall
        print(f"{label:40s} {wall:8.1f} s wall {cpu:8.1f} s cpu {n * n / wall:9.1f} cells/s  "
              f"peak RSS (largest child so far) {after.ru_maxrss / 1024:7.0f} MB", flush=True)
        with np.load(out) as z:
            return {k: z[k] for k in ("phi_bar", "mode", "divergence")}

    if a.device == "gpu":
        gpu = command("mpajax sweep --method rk4 (GPU)", ["--method", "rk4"], {"JAX_PLATFORMS": "cuda"})
        cpu = command("mpajax sweep --method rk4 (CPU)", ["--method", "rk4"], {"JAX_PLATFORMS": "cpu"})
        same = float(np.mean(gpu["mode"] == cpu["mode"]))
        print(f"GPU / CPU = {rows['mpajax sweep --method rk4 (GPU)'] / rows['mpajax sweep --method rk4 (CPU)']:.2f}x; "
              f"modes equal on {100 * same:.2f}% of cells")
        return 0
    fast = command("mpajax sweep --method rk4", ["--method", "rk4", *a.sweep_args], {})
    if a.adaptive:
        command("mpajax sweep --method adaptive", ["--method", "adaptive"], {})
    if not a.no_numba:
        import numba

        many = numba_rk4_kernel()
        ks = _numba_params(O.ravel(), S.ravel())
        y0 = np.array([0.0, 0.0, np.pi / 2, 0.0])
        t0, c0 = time.perf_counter(), time.process_time()
        out = many(y0, ks, 0.002, 40_000, 35_000, 5)  # compile included, as the issue measured it
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        rows["numba"] = n * n / wall
        print(f"{'numba RK4 dt 2 ms, prange ' + str(numba.get_num_threads()) + ' threads':40s} {wall:8.1f} s wall "
              f"{cpu:8.1f} s cpu {n * n / wall:9.1f} cells/s", flush=True)
        locked = (fast["mode"][0].ravel() >= 3) & (out[:, 1] >= 0.8) & (out[:, 2] == 0)
        d = np.abs(np.angle(np.exp(1j * (fast["phi_bar"][0].ravel() - out[:, 0]))))[locked]
        print(f"mpajax sweep --method rk4 / numba = {rows['mpajax sweep --method rk4'] / rows['numba']:.2f}x; "
              f"phi_bar on the {locked.sum()} cells both call locked: max difference {d.max():.1e} rad")
    if a.warm:
        from mpajax._sweep import sweep

        for label in ("in-process, cold compile", "in-process, warm"):
            t0 = time.perf_counter()
            sweep(om, sg, [np.pi / 2], method="rk4")
            print(f"{label:40s} {time.perf_counter() - t0:8.1f} s wall", flush=True)
    print(json.dumps({k: round(v, 1) for k, v in rows.items()}))
    return 0


def timed(label, fn, n, ref_rows, results):
    tracemalloc.start()
    dt, ys = fn()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    err = float(np.max(np.abs(ys - ref_rows[: len(ys)])))
    results[label] = n / dt
    results[label + " err"] = err
    print(f"{label:28s} {n:5d} traj {dt:8.3f} s {n / dt:10.2f} traj/s  max |y(T) - ref| {err:.1e}  "
          f"py-heap peak {peak / 1e6:7.1f} MB  RSS so far {_rss_mb():7.1f} MB")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=16)
    ap.add_argument("--scipy-cells", type=int, default=4)
    ap.add_argument("--t-final", type=float, default=20.0)
    ap.add_argument("--rtol", type=float, default=1e-8)
    ap.add_argument("--atol", type=float, default=1e-9)
    ap.add_argument("--devices", type=int, default=1, help="also run on this many host devices / numba threads")
    ap.add_argument("--map", type=int, help="N: the `mpajax sweep` command on N x N Fig. 6 cells vs numba RK4")
    ap.add_argument("--device", choices=["cpu", "gpu"], default="cpu", help="with --map: gpu runs the command on "
                    "the GPU and on the CPU and prints the ratio")
    ap.add_argument("--adaptive", action="store_true", help="with --map: also the command with --method adaptive")
    ap.add_argument("--no-numba", action="store_true", help="with --map: skip the numba baseline")
    ap.add_argument("--warm", action="store_true", help="with --map: the map twice in this process (cold, warm)")
    ap.add_argument("--sweep-args", nargs="*", default=[], help="with --map: more flags for mpajax sweep")
    a = ap.parse_args(argv)
    if a.device == "gpu" and a.map is None:
        ap.error("--device gpu needs --map N")
    if a.map is not None:
        return run_map(a)
    if a.devices > 1:  # host devices must be requested before jax is imported
        import os

        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                                   + f" --xla_force_host_platform_device_count={a.devices}").strip()
        import numba

        numba.set_num_threads(min(a.devices, numba.config.NUMBA_NUM_THREADS))
    import mpajax  # noqa: F401  (float64)

    om, sg = cells(a.cells)
    print(f"{platform.processor() or platform.machine()}, {platform.python_version()}, "
          f"t_final {a.t_final} s, rtol {a.rtol:g}, atol {a.atol:g}")
    _, ref = run_mpajax(om, sg, a.t_final, 1e-12, 1e-13)
    kern = numba_kernel()
    res = {}
    timed("mpajax sweep (float64)", lambda: run_mpajax(om, sg, a.t_final, a.rtol, a.atol), a.cells, ref, res)
    timed("numba DP5(4) kernel", lambda: run_numba(om, sg, a.t_final, a.rtol, a.atol, kern), a.cells, ref, res)
    ns = a.scipy_cells
    timed("scipy solve_ivp RK45 loop", lambda: run_scipy(om[:ns], sg[:ns], a.t_final, a.rtol, a.atol), ns, ref, res)
    m = res["mpajax sweep (float64)"]
    print(f"ratios at the same rtol/atol: mpajax / scipy = {m / res['scipy solve_ivp RK45 loop']:.1f}x, "
          f"mpajax / numba = {m / res['numba DP5(4) kernel']:.2f}x")
    # Matched accuracy (the comparison the targets are about): each baseline at the loosest tolerance (same
    # rtol/atol ratio) whose max error on its cells is no larger than mpajax's on the same cells.
    _, ys_m = run_mpajax(om, sg, a.t_final, a.rtol, a.atol)

    def match(name, run, n, factors):
        target = float(np.max(np.abs(ys_m[:n] - ref[:n])))
        f = next((f for f in sorted(factors, reverse=True)  # loosest first: stop at the first that matches
                  if float(np.max(np.abs(run(f)[1] - ref[:n]))) <= target), None)
        if f is None:
            print(f"{name}: no tolerance factor in {factors} matches mpajax's error {target:.1e}")
            return None
        label = f"{name} at {f:g} x tol"
        timed(label, lambda: run(f), n, ref, res)
        return label, target

    got = match("numba", lambda f: run_numba(om, sg, a.t_final, a.rtol * f, a.atol * f, kern), a.cells,
                (1.0, 0.7, 0.5, 0.35, 0.25, 0.18, 0.12, 0.08, 0.05))
    if got:
        print(f"matched accuracy (numba error <= mpajax's {got[1]:.1e}): mpajax / numba = {m / res[got[0]]:.2f}x")
    got = match("scipy", lambda f: run_scipy(om[:ns], sg[:ns], a.t_final, a.rtol * f, a.atol * f), ns,
                (4.0, 2.0, 1.0, 0.5, 0.25, 0.12, 0.06))
    if got:
        print(f"matched accuracy (scipy error <= mpajax's {got[1]:.1e} on its {ns} cells): "
              f"mpajax / scipy = {m / res[got[0]]:.1f}x")
    if a.devices > 1:
        k = a.devices
        timed(f"mpajax sweep, {k} devices", lambda: run_mpajax(om, sg, a.t_final, a.rtol, a.atol, k), a.cells,
              ref, res)
        timed(f"numba kernel, prange {k} thr", lambda: run_numba(om, sg, a.t_final, a.rtol, a.atol, kern, True),
              a.cells, ref, res)
        m2, n2 = res[f"mpajax sweep, {k} devices"], res[f"numba kernel, prange {k} thr"]
        print(f"{k} cores: mpajax / scipy (1 core) = {m2 / res['scipy solve_ivp RK45 loop']:.1f}x, "
              f"mpajax / numba = {m2 / n2:.2f}x; speed-up over 1 core: mpajax {m2 / m:.2f}x, "
              f"numba {n2 / res['numba DP5(4) kernel']:.2f}x")


if __name__ == "__main__":
    raise SystemExit(main())
