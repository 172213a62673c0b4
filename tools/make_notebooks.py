"""Writes notebooks/*.ipynb (kept as a generator so the notebooks stay reviewable as code)."""
from pathlib import Path

import nbformat as nbf

SETUP = '''import sys
import numpy as np
import matplotlib.pyplot as plt
import mpajax as mp
from mpajax import _reproduce as R

OUT = R.default_out()  # results/reproduce, or results/reproduce-quick with MPAJAX_QUICK=1 (MPAJAX_OUT overrides)
print("arrays in", OUT, "| quick mode" if R.quick_mode() else "")'''

def nb(title, intro, cells):
    n = nbf.v4.new_notebook()
    n.cells = [nbf.v4.new_markdown_cell(f"# {title}\n\n{intro}"), nbf.v4.new_code_cell(SETUP)]
    for kind, src in cells:
        n.cells.append(nbf.v4.new_markdown_cell(src) if kind == "md" else nbf.v4.new_code_cell(src))
    for i, c in enumerate(n.cells):  # stable ids: regenerating leaves unchanged notebooks unchanged
        c.id = f"cell-{i:02d}"
    n.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    return n

TS = nb("Single runs: paper Figs. 4-5, 7, 8, 9",
        "Trajectories of the presets `fig5`, `fig7`, `fig9` with the calibrated defaults (docs/model.md), "
        "computed by `mpajax.simulate` and cached by their parameters.", [
    ("code", '''def panels(name, windows, t_final=80.0):
    d = R.timeseries(name, OUT, t_final=t_final)
    t, y = d["t"], d["y"]
    fig, axs = plt.subplots(2, len(windows), figsize=(5.2 * len(windows), 5.5), constrained_layout=True, squeeze=False)
    for j, (a, b) in enumerate(windows):
        s = (t >= a) & (t <= b)
        axs[0, j].plot(t[s], d["p1"][s] / 1e6, label="$P_1'$")
        axs[0, j].plot(t[s], d["p2"][s] / 1e6, "--", label="$P_2'$")
        axs[0, j].set(xlabel="time t [s]", ylabel="input pressure [MPa]", title=f"{name}: {a:g}-{b:g} s")
        axs[0, j].legend(loc="upper right")
        axs[1, j].plot(t[s], y[s, 0], "k")
        axs[1, j].set(xlabel="time t [s]", ylabel=r"pendulum angle $\\theta$ [rad]")
    return fig

panels("fig5", [(0, 3), (67, 70)]);  # Figs. 4 and 5'''),
    ("code", '''panels("fig7", [(67, 70)]);  # Fig. 7'''),
    ("code", '''# Fig. 8: oscillator angular velocities (Eq. 6 at the samples), 67-70 s
fig, axs = plt.subplots(1, 2, figsize=(11, 3.6), constrained_layout=True)
for ax, name in zip(axs, ("fig5", "fig7")):
    d = R.timeseries(name, OUT, t_final=80.0)
    s = (d["t"] >= 67) & (d["t"] <= 70)
    w = np.asarray(mp.vector_field(0.0, d["y"][s], d["params"]))
    ax.plot(d["t"][s], w[:, 2], label=r"$\\dot\\phi_1$")
    ax.plot(d["t"][s], w[:, 3], "--", label=r"$\\dot\\phi_2$")
    ax.set(xlabel="time t [s]", ylabel="angular velocity [rad/s]",
           title=f"sigma = {float(d['params'].controller.sigma):g}")
    ax.legend()'''),
    ("code", '''panels("fig9", [(0, 80)]);  # Fig. 9 (run to 80 s here; the oscillators stop)'''),
    ("code", '''# Phase difference over the runs, and the claims C1-C4 as measured (mpajax/_claims.py)
fig, ax = plt.subplots(figsize=(10, 3), constrained_layout=True)
for name in ("fig5", "fig7", "fig9"):
    d = R.timeseries(name, OUT, t_final=80.0)
    ax.plot(d["t"], np.mod(d["y"][:, 2] - d["y"][:, 3], 2 * np.pi), ".", ms=1, label=name)
ax.set(xlabel="time t [s]", ylabel=r"$\\phi_1-\\phi_2$ mod $2\\pi$ [rad]", ylim=(0, 2 * np.pi))
ax.legend(markerscale=8)
for cid, (holds, measured, why) in R.single_run_claims(OUT).items():
    print(f"{cid}: {'holds' if holds else 'does not hold'} | {measured}" + (f" | {why}" if why else ""))'''),
])

MAPS = nb("Bifurcation maps: paper Figs. 6 and 10",
          "Arrays of `experiments/fig6.py` and `experiments/fig10.py` (201 x 201, or 21 x 21 in quick mode), plotted "
          "with the same drawing functions the scripts use. Mode rule and motion label: docs/sweep.md.", [
    ("code", '''sys.path.insert(0, str(R.REPO / "experiments"))
import fig6 as F6  # drawing helpers: draw_phi_bar, draw_amplitude, draw_motion, summarize

f6 = R.sweep_result("fig6", OUT)
fig, axs = plt.subplots(1, 3, figsize=(17, 4.5), constrained_layout=True)
F6.draw_phi_bar(axs[0], f6, 0, "(a) phi_bar, phi0 = pi/2")
F6.draw_amplitude(axs[1], f6, 0, "(b) amplitude, phi0 = pi/2")
F6.draw_motion(axs[2], f6, 0, "(c) motion of phi, phi0 = pi/2")'''),
    ("code", '''f10 = R.sweep_result("fig10", OUT)
fig, axs = plt.subplots(1, 2, figsize=(11, 4.5), constrained_layout=True)
for ax, k in zip(axs, range(len(f10["phi0"]))):
    F6.draw_phi_bar(ax, f10, k, f"phi_bar, phi0 = {f10['phi0'][k]:.3g} rad")'''),
    ("code", '''# cells per mode and per motion label (the motion label, read by no claim check, splits irregular by
# what phi does), and claims C5-C8 as measured
for key in ("mode", "motion"):
    names = [str(x) for x in f6[f"{key}_names"]]
    rows = [("fig6 phi0=pi/2", f6[key][0])] + [(f"fig10 phi0={p:.3g}", f10[key][k]) for k, p in enumerate(f10["phi0"])]
    print(f"{key:<18}" + "".join(f"{n:>11}" for n in names))
    for label, m in rows:
        print(f"{label:<18}" + "".join(f"{int((m == i).sum()):>11}" for i in range(len(names))))
for cid, (holds, measured, why) in R.sweep_claims(f6, f10).items():
    print(f"{cid}: {'holds' if holds else 'does not hold'} | {measured}" + (f" | {why}" if why else ""))'''),
])

STAB = nb("Stability of phi = 0 (beyond the paper)",
          "Equilibrium eigenvalues and Floquet multipliers of the synchronous solution by autodiff "
          "(mpajax/_stability.py, docs/stability.md), set beside the sweep's phi0 = 0 map.", [
    ("code", '''st = R.stability_map(OUT)
fig, ax = plt.subplots(figsize=(5.5, 4.5), constrained_layout=True)
lim = np.nanmax(np.abs(st["rate"]))
im = ax.pcolormesh(st["sigma"], st["omega"] / np.pi, st["rate"], cmap="RdBu_r", vmin=-lim, vmax=lim)
fig.colorbar(im, ax=ax, label="transverse growth rate of phi = 0 [1/s]")
ax.contour(st["sigma"], st["omega"] / np.pi, st["stable"].astype(float), levels=[0.5], colors="k")
ax.set(xlabel="sigma [rad/(s N)]", ylabel="omega [pi rad/s]", title="phi = 0: stable (<0) / unstable (>0)")'''),
    ("code", '''# the CLI's view of one cell (design.md section 3 contract)
print(mp.stability_summary(mp.Params().replace(omega=0.2 * np.pi, sigma=-0.075)))'''),
    ("md", "## Boundaries by gradient on omega = 0.2 pi\n\nSafeguarded Newton on smooth indicators, derivatives by "
           "reverse-mode autodiff through the checkpointed variational solve (`experiments/boundaries.py`)."),
    ("code", '''bnd = R.boundaries_result(OUT)
fig, ax = plt.subplots(figsize=(9, 3.6), constrained_layout=True)
per = bnd["kind"] == 1
ax.plot(bnd["sigma"][per], bnd["rate"][per], ".-", ms=3, label="synchronous orbit: max log|mu| / T")
ax.plot(bnd["sigma"][~per], bnd["rate"][~per], ".-", ms=3, label="equilibrium: max Re eig")
ax.set_yscale("symlog", linthresh=1e-3)
ax.axhline(0, color="k", lw=0.6)
for b in bnd["boundaries"]:
    ax.axvline(b["value"], color="tab:red", ls="--", lw=0.8)
ax.set(xlabel="sigma [rad/(s N)]", ylabel="transverse growth rate [1/s]", title="phi = 0 along omega = 0.2 pi")
ax.legend(fontsize=8)
for b in bnd["boundaries"]:
    print(f"{b['kind']:8s} sigma = {b['value']:.10f}  grid bracket {b['start']}  slope {b['slope']:.6g} "
          f"(FD {b['slope_fd']:.6g})  shift at tight tolerances {b['shift_tight']:.1e}")'''),
    ("md", "## Largest Lyapunov exponent of the steady state (phi0 = pi/2)\n\nTangent dynamics by JVP, "
           "renormalised every 0.5 s, slope fitted over 70-110 s (`experiments/lyapunov.py`, docs/lyapunov.md)."),
    ("code", '''ly = R.lyapunov_map(OUT)
f6 = R.sweep_result("fig6", OUT)
fig, ax = plt.subplots(figsize=(6, 4.6), constrained_layout=True)
lim = np.nanmax(np.abs(ly["lle"]))
im = ax.pcolormesh(ly["sigma"], ly["omega"] / np.pi, ly["lle"], cmap="RdBu_r", vmin=-lim, vmax=lim)
fig.colorbar(im, ax=ax, label="largest Lyapunov exponent [1/s]")
ax.set(xlabel="sigma [rad/(s N)]", ylabel="omega [pi rad/s]", title="LLE, phi0 = pi/2 (white: diverged)")
names = [str(x) for x in f6["mode_names"]]
io = np.abs(f6["omega"][None] - ly["omega"][:, None]).argmin(1)
js = np.abs(f6["sigma"][None] - ly["sigma"][:, None]).argmin(1)
mode = f6["mode"][0][np.ix_(io, js)]
for i, nm in enumerate(names):
    v = ly["lle"][(mode == i) & np.isfinite(ly["lle"])]
    if v.size:
        print(f"{nm:10s} {v.size:4d} cells: median LLE {np.median(v):+.4f}, max {v.max():+.4f} 1/s")'''),
    ("md", "## Continuation of the anti-phase orbit in sigma (omega = 0.2 pi)\n\nShooting with optimistix, "
           "pseudo-arclength continuation, Floquet multipliers along the branch (`experiments/continuation.py`, "
           "docs/continuation.md)."),
    ("code", '''co = R.continuation_result(OUT)
fig, axs = plt.subplots(1, 2, figsize=(11, 3.8), constrained_layout=True)
for b in np.unique(co["branch"]):
    sel = co["branch"] == b
    s, a, st_ = co["sigma"][sel], co["amplitude"][sel], co["stable"][sel].astype(bool)
    axs[0].plot(s, np.where(st_, a, np.nan), "-", color=f"C{b}", label=f"branch {b}, stable")
    axs[0].plot(s, np.where(st_, np.nan, a), "--", color=f"C{b}", label=f"branch {b}, unstable")
    axs[1].plot(s, np.abs(co["floquet"][sel]).max(-1), ".", ms=2, color=f"C{b}")
for x in co["point_sigma"]:
    for ax in axs:
        ax.axvline(x, color="k", ls=":", lw=0.8)
axs[0].set(xlabel="sigma [rad/(s N)]", ylabel="theta amplitude [rad]", title="anti-phase orbit")
axs[0].legend(fontsize=7)
axs[1].axhline(1.0, color="tab:red", lw=0.8)
axs[1].set(xlabel="sigma [rad/(s N)]", ylabel="max |nontrivial Floquet multiplier|", yscale="log",
           title="multipliers (unit circle in red)")
for t, x, T in zip(co["point_type"], co["point_sigma"], co["point_T"]):
    print(f"{t}: sigma = {x:+.9f}, T = {T:.5g} s")'''),
])

RIG = nb("Rig runs: paper Figs. 13-16 from virtual-rig logs",
         "The Sec. 4.2 cases run through the real bridge (`mpajax rig`) against `mpajax virtual-rig` on a pty, "
         "then replayed against the simulation started from the same state (`mpajax replay`).", [
    ("code", '''from mpajax.rig.replay import plot_replay, simulate_log
from mpajax.rig.runlog import load_log
from IPython.display import Image, display

duration = 20.0 if R.quick_mode() else 70.0
for name in ("exp13", "exp14", "exp15", "exp16"):
    log = load_log(R.rig_log(name, OUT, duration=duration))
    png = OUT / f"nb_rig_{name}.png"
    plot_replay(log, simulate_log(log), png)
    display(Image(filename=str(png)))'''),
    ("code", '''# samples, frame counters and the phase difference at the end, rig vs model
for name in ("exp13", "exp14", "exp15", "exp16"):
    log = load_log(R.rig_log(name, OUT, duration=duration))
    d = log.data
    print(f"{name}: {len(log)} samples, missed {d['missed'][-1]}, bad {d['bad'][-1]}, "
          f"final phi1-phi2 {d['phi1'][-1] - d['phi2'][-1]:.3f} rad, "
          f"max |theta| {np.abs(d['theta']).max():.3f} rad")'''),
])

root = Path(__file__).resolve().parents[1] / "notebooks"
for name, n in (("timeseries", TS), ("maps", MAPS), ("stability", STAB), ("rig", RIG)):
    nbf.write(n, root / f"{name}.ipynb")
