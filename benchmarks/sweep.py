"""The `mpajax sweep` command against a numba RK4 kernel at the same step, cold and warm, and both against RK4 at 2 ms.

    python benchmarks/sweep.py                    # the 201 x 201 Fig. 6 map
    python benchmarks/sweep.py --map 64           # a 64 x 64 map of the same range
    python benchmarks/sweep.py --map 64 --device gpu
    python benchmarks/sweep.py --map 16 --reference 50 --sweep-args --jobs 1

The grid: N x N cells of 80 s over the Fig. 6 range (omega -2pi..2pi, sigma -0.2..0.2, phi0 pi/2), linear tension
(Eq. 18), float64, the metric window 70-80 s sampled every 0.01 s.

1. ``mpajax sweep`` as a user runs it: a fresh process (interpreter, imports, compilation, every metric and label,
   the file written), timed from outside (wall, and CPU of the child). Cold: JAX's persistent compilation cache
   in an empty folder; warm: run again with the cache the cold run filled. Its default method (rk4, step
   0.025 s) and its default choice of processes and devices.
2. The numba peer, as a user would write it: the same equations (the expressions of mpajax/_dynamics.py), classic
   RK4 at the SAME step (0.025 s), the window samples every 0.01 s by the cubic Hermite interpolant of the step
   (as mpajax), phi_bar and the amplitude (mean theta peak) from them, ``prange`` over the cells on every core,
   a fresh process with numba's compilation included (cache off).
3. Accuracy: RK4 at 2 ms (numba, samples at step ends) on up to ``--reference`` cells that both call locked (a
   fixed random draw); the largest phi_bar and amplitude errors of both.

Prints each row and the ratios numba / mpajax (wall time of the whole command, so > 1 means mpajax is faster).
On a shared machine the wall times measure the queue: compare the CPU seconds and ratios of one run.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

STEP, T_FINAL, WINDOW, DT = 0.025, 80.0, (70.0, 80.0), 0.01


# -- the numba peer -------------------------------------------------------------------------------------------------

def numba_kernels():
    import numba

    @numba.njit(cache=False, fastmath=False)
    def vf(y, k, out):
        # Eqs. 1-4, 6, 7 and the linear tension Eq. 18: the expressions of mpajax/_dynamics.py
        l0, m, g, l1, l2, l3, lw1, lw2, inertia = k[0], k[1], k[2], k[3], k[4], k[5], k[6], k[7], k[8]
        S1, S2, S3, S4, gamma, A, omega, sigma = k[9], k[10], k[11], k[12], k[13], k[14], k[15], k[16]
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

    @numba.njit(cache=False, fastmath=False)
    def one(y0, k, h, n_steps, w0, dt, n_samples, b):
        """One cell: RK4 of step h; the window's samples (t = w0 + j dt) by the step's cubic Hermite interpolant.
        Returns (phi_bar, R, amplitude, diverged)."""
        y, yn, yt = y0.copy(), np.empty(4), np.empty(4)
        k1, k2, k3, k4 = np.empty(4), np.empty(4), np.empty(4), np.empty(4)
        l1, l2, l3, lw1, lw2 = k[3], k[4], k[5], k[6], k[7]
        vf(y, k, k1)
        cs = sn = 0.0
        n = 0
        prev2 = prev1 = 0.0
        npk, pk = 0, 0.0
        tmax = -1e300
        j = 0
        for i in range(n_steps):
            for q in range(4):
                yt[q] = y[q] + 0.5 * h * k1[q]
            vf(yt, k, k2)
            for q in range(4):
                yt[q] = y[q] + 0.5 * h * k2[q]
            vf(yt, k, k3)
            for q in range(4):
                yt[q] = y[q] + h * k3[q]
            vf(yt, k, k4)
            for q in range(4):
                yn[q] = y[q] + (h / 6.0) * (k1[q] + 2.0 * k2[q] + 2.0 * k3[q] + k4[q])
            vf(yn, k, k2)  # the slope at the step's end: the next step's k1
            s1 = math.sin(yn[0])
            big = max(math.sqrt(l1 * l1 + l3 * l3 - 2.0 * l1 * l3 * s1) - lw1,
                      math.sqrt(l2 * l2 + l3 * l3 + 2.0 * l2 * l3 * s1) - lw2)
            finite = (math.isfinite(yn[0]) and math.isfinite(yn[1]) and math.isfinite(yn[2])
                      and math.isfinite(yn[3]))  # scalar checks: no array made per step
            if abs(yn[0]) > math.pi or big >= b or not finite:
                return np.nan, np.nan, np.nan, 1.0
            t0, t1 = i * h, (i + 1) * h
            while j < n_samples and w0 + j * dt <= t1 + 1e-9 * h:
                s = (w0 + j * dt - t0) / h
                s2, s3 = s * s, s * s * s
                th = ((2 * s3 - 3 * s2 + 1) * y[0] + (s3 - 2 * s2 + s) * h * k1[0] + (3 * s2 - 2 * s3) * yn[0]
                      + (s3 - s2) * h * k2[0])
                p1 = ((2 * s3 - 3 * s2 + 1) * y[2] + (s3 - 2 * s2 + s) * h * k1[2] + (3 * s2 - 2 * s3) * yn[2]
                      + (s3 - s2) * h * k2[2])
                p2 = ((2 * s3 - 3 * s2 + 1) * y[3] + (s3 - 2 * s2 + s) * h * k1[3] + (3 * s2 - 2 * s3) * yn[3]
                      + (s3 - s2) * h * k2[3])
                cs += math.cos(p1 - p2)
                sn += math.sin(p1 - p2)
                if n >= 2 and prev1 > prev2 and prev1 >= th:
                    npk += 1
                    pk += prev1
                prev2, prev1 = prev1, th
                tmax = max(tmax, th)
                n += 1
                j += 1
            for q in range(4):
                y[q] = yn[q]
                k1[q] = k2[q]
        amp = pk / npk if npk else tmax
        return math.atan2(sn, cs) % (2 * math.pi), math.hypot(cs, sn) / n, amp, 0.0

    @numba.njit(parallel=True, cache=False)
    def many(y0, ks, h, n_steps, w0, dt, n_samples, b):
        out = np.empty((ks.shape[0], 4))
        for i in numba.prange(ks.shape[0]):
            out[i, 0], out[i, 1], out[i, 2], out[i, 3] = one(y0, ks[i], h, n_steps, w0, dt, n_samples, b)
        return out

    return vf, many


def _numba_inputs(omega, sigma):
    import mpajax

    p = mpajax.Params()
    pe, mp, c = p.pendulum, p.mpa, p.controller
    S = [float(x) for x in mpajax.linear_coefficients(mp)]
    k = np.array([pe.l0, pe.m, pe.g, pe.l1, pe.l2, pe.l3, pe.lw1, pe.lw2, pe.I, *S, mp.gamma, c.A, 0.0, 0.0], float)
    ks = np.tile(k, (omega.size, 1))
    ks[:, -2], ks[:, -1] = omega, sigma
    return ks, float(mp.b), np.array([0.0, 0.0, math.pi / 2, 0.0]), p


def numba_worker(n: int, out: str, step: float) -> None:
    """``--numba-worker N OUT``: the numba map (or, with --numba-cells, given cells) in this process, saved to OUT."""
    om, sg = _grid(n)
    vf, many = numba_kernels()
    ks, b, y0, p = _numba_inputs(om, sg)
    # the kernel's vector field is mpajax's (checked before it is timed from outside)
    import mpajax

    y, got = np.array([0.3, -0.4, 1.0, 0.2]), np.empty(4)
    vf(y, ks[-1], got)
    ref = mpajax.vector_field(0.0, y, p.replace(omega=float(om[-1]), sigma=float(sg[-1])))
    assert np.allclose(got, ref, rtol=1e-12, atol=1e-12), (got, ref)
    n_steps = int(round(T_FINAL / step))
    n_samples = int(round((WINDOW[1] - WINDOW[0]) / DT)) + 1
    res = many(y0, ks, step, n_steps, WINDOW[0], DT, n_samples, b)
    np.save(out, res)


def _grid(n):
    om, sg = np.linspace(-2 * np.pi, 2 * np.pi, n), np.linspace(-0.2, 0.2, n)
    O, S = np.meshgrid(om, sg, indexing="ij")
    return O.ravel(), S.ravel()


def reference(om, sg, step=0.002):
    """RK4 at 2 ms (samples at step ends) on the given cells: (phi_bar, R, amplitude, diverged)."""
    _, many = numba_kernels()
    ks, b, y0, _ = _numba_inputs(om, sg)
    n_samples = int(round((WINDOW[1] - WINDOW[0]) / DT)) + 1
    return many(y0, ks, step, int(round(T_FINAL / step)), WINDOW[0], DT, n_samples, b)


# -- timing from outside ----------------------------------------------------------------------------------------------

def _timed(cmd, env) -> tuple[float, float, int]:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    r = subprocess.run(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if r.returncode:
        sys.exit(f"{' '.join(map(str, cmd[:6]))} ... failed ({r.returncode}): {r.stderr[-2000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, after.ru_maxrss


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--map", type=int, default=201, help="N: N x N cells of the Fig. 6 range (default 201)")
    ap.add_argument("--device", choices=["cpu", "gpu"], default="cpu", help="gpu: the mpajax command on the GPU "
                    "(JAX_PLATFORMS=cuda), numba on the CPU")
    ap.add_argument("--reference", type=int, default=400, help="locked cells checked against RK4 at 2 ms (0: none)")
    ap.add_argument("--no-numba", action="store_true", help="only the mpajax command (cold and warm)")
    ap.add_argument("--sweep-args", nargs=argparse.REMAINDER, default=[], help="more flags for mpajax sweep (last)")
    ap.add_argument("--numba-worker", nargs=2, metavar=("N", "OUT"), help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.numba_worker:
        numba_worker(int(a.numba_worker[0]), a.numba_worker[1], STEP)
        return 0
    n = a.map
    env = dict(os.environ)
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    if a.device == "gpu":
        probe = subprocess.run([sys.executable, "-c", "import jax; print(len(jax.devices('gpu')))"],
                               env=dict(env, JAX_PLATFORMS="cuda"), capture_output=True, text=True)
        if probe.returncode or not probe.stdout.strip().isdigit() or int(probe.stdout) == 0:
            print("--device gpu: no GPU visible to jax here (on a machine with an NVIDIA GPU: pip install -e . "
                  "\"jax[cuda12]\")", file=sys.stderr)
            return 2
        env["JAX_PLATFORMS"] = "cuda"
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, load average {load:.1f} at start; "
          f"{n} x {n} = {n * n} cells of {T_FINAL:g} s, phi0 pi/2, RK4 step {STEP} s")
    tmp = Path(tempfile.mkdtemp(prefix="mpajax-bench-"))
    rows = {}
    try:
        env["MPAJAX_COMPILE_CACHE"] = str(tmp / "jax-cache")  # empty: the first run compiles, the second loads
        out = tmp / "map.npz"
        cmd = [sys.executable, "-m", "mpajax.cli", "sweep", f"--omega=-2pi:2pi:{n}", f"--sigma=-0.2:0.2:{n}",
               "--phi0", "pi/2", "--out", str(out), "--quiet", *a.sweep_args]
        for label in ("cold", "warm"):
            if out.exists():
                out.unlink()
            wall, cpu, rss = _timed(cmd, env)
            rows[f"mpajax {label}"] = wall
            print(f"{'mpajax sweep, ' + label:34s} {wall:8.2f} s wall {cpu:8.2f} s CPU {n * n / wall:9.0f} cells/s  "
                  f"peak RSS {rss / 1024:6.0f} MB", flush=True)
        with np.load(out) as z:
            mp_res = {k: z[k][0].ravel() for k in ("phi_bar", "amplitude", "mode", "divergence")}
        if not a.no_numba:
            import numba

            res_file = tmp / "numba.npy"
            wall, cpu, _ = _timed([sys.executable, __file__, "--numba-worker", str(n), str(res_file)], dict(os.environ))
            rows["numba"] = wall
            print(f"{'numba RK4 ' + str(STEP) + ' s, prange ' + str(numba.get_num_threads()) + ' threads':34s} "
                  f"{wall:8.2f} s wall {cpu:8.2f} s CPU {n * n / wall:9.0f} cells/s  (compile included)", flush=True)
            nb = np.load(res_file)
            for label in ("cold", "warm"):
                print(f"numba / mpajax ({label}) = {rows['numba'] / rows['mpajax ' + label]:.2f}")
            if a.reference:
                locked = np.isin(mp_res["mode"], [3, 4, 5, 6]) & (nb[:, 1] >= 0.8) & (nb[:, 3] == 0)
                pick = np.nonzero(locked)[0]
                pick = np.sort(np.random.default_rng(0).choice(pick, min(a.reference, pick.size), replace=False))
                om, sg = _grid(n)
                t0 = time.perf_counter()
                ref = reference(om[pick], sg[pick])
                ok = ref[:, 3] == 0

                def circ(x, y):
                    return np.abs(np.angle(np.exp(1j * (x - y))))

                took = time.perf_counter() - t0
                print(f"accuracy on {int(ok.sum())} locked cells against RK4 at 2 ms ({took:.0f} s): "
                      f"phi_bar mpajax {circ(mp_res['phi_bar'][pick], ref[:, 0])[ok].max():.1e} rad, numba "
                      f"{circ(nb[pick, 0], ref[:, 0])[ok].max():.1e} rad; amplitude mpajax "
                      f"{np.abs(mp_res['amplitude'][pick] - ref[:, 2])[ok].max():.1e} rad, numba "
                      f"{np.abs(nb[pick, 2] - ref[:, 2])[ok].max():.1e} rad")
        print(json.dumps({k: round(v, 2) for k, v in rows.items()}))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
