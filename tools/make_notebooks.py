"""Writes notebooks/*.ipynb (kept as a generator so the notebooks stay reviewable as code)."""
from pathlib import Path

import nbformat as nbf

SETUP = '''%matplotlib inline
import os
from pathlib import Path

import numpy as np
import matplotlib.pyplot as plt
import mpajax as mp
import mpajax.results as R  # the cached arrays behind every figure of `mpajax reproduce`
from mpajax import plotting
from mpajax.plotting import style as S
# the library draws on Figure objects without pyplot, so it never changes this backend; its functions return
# Figures, which `display(fig)` (or a cell's last line) shows inline

# MPAJAX_OUT if set (the tests set it), else the checkout's results/: the folder `mpajax reproduce` writes
OUT = R.default_out()
print("arrays in", OUT, "| quick mode" if R.quick_mode() else "")'''


def nb(title, intro, cells):
    """A notebook of ("md" | "code" | "fig", source) cells; a "fig" cell is code that shows a figure, tagged
    "figure" (tests/test_reproduce.py runs every notebook and checks that each such cell shows an image)."""
    n = nbf.v4.new_notebook()
    n.cells = [nbf.v4.new_markdown_cell(f"# {title}\n\n{intro}"), nbf.v4.new_code_cell(SETUP)]
    for kind, src in cells:
        if kind == "md":
            n.cells.append(nbf.v4.new_markdown_cell(src))
        else:
            n.cells.append(nbf.v4.new_code_cell(src, metadata={"tags": ["figure"]} if kind == "fig" else {}))
    for i, c in enumerate(n.cells):  # stable ids: regenerating leaves unchanged notebooks unchanged
        c.id = f"cell-{i:02d}"
    n.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    return n

TS = nb("Single runs: paper Figs. 4-5, 7, 8, 9",
        "Trajectories of the presets `fig5`, `fig7`, `fig9` (omega = 0.2 pi rad/s, phi0 = pi/2) with the calibrated "
        "defaults (docs/model.md), computed by `mpajax.simulate` and cached by their parameters. Each figure below "
        "says what the paper shows, what we measure, and where the two differ.", [
    ("md", """## Figs. 4 and 5: σ = −0.075 rad/(s·N), 0-3 s and 67-70 s

**Paper.** Fig. 4 (0-3 s): the pendulum moves irregularly because of the initial phase difference pi/2.
Fig. 5 (67-70 s): the pressures have become periodic and roughly anti-phase, the swing periodic, and the
phase difference phi has moved from pi/2 to near pi: the two actuators coordinated themselves (claim C1).

**Here.** The same two windows from one 80 s run. C1 holds: phi settles near pi (the 70-80 s window metrics
are printed below) and the swing is period-1. The paper does not plot phi; the third panel of the `mpajax simulate`
figure does (on [0, 2π): over a long run, the range φ covers in each second and its mean where that is narrow).

**Differences.** The model's unknown parameters (A, gamma, braid angle, rubber) are calibrated, not the
paper's, so amplitudes and wave shapes differ in detail (docs/model.md)."""),
    ("fig", '''def panels(name, windows, t_final=80.0):
    """The library's figure of a run (what `mpajax simulate --plot` draws): pressures (a) and angle (b) over
    each window, the phase difference over the whole run. It returns a matplotlib Figure, drawn without pyplot."""
    d = R.timeseries(name, OUT, t_final=t_final)
    fig = plotting.plot_timeseries(d["t"], d["y"][:, 0], d["y"][:, 2] - d["y"][:, 3], d["p1"], d["p2"],
                                   title=S.run_title(d["params"].controller, name=name), windows=windows)
    display(fig)
    return d

d5 = panels("fig5", [(0, 3), (67, 70)])  # Figs. 4 and 5
m = mp.window_metrics(d5["t"], d5["y"])
print({k: round(float(v), 4) for k, v in m.items()})'''),
    ("md", """## Fig. 7: σ = −0.170 rad/(s·N), 67-70 s

**Paper.** In region IIIb the pressures are again a rough anti-phase wave and the pendulum swings periodically
with a larger amplitude than in Fig. 5 (claim C2: anti-phase, larger swing).

**Here.** The swing is larger than at sigma = -0.075, as in the paper, but phi does not lock near pi: it swings
over most of the circle every cycle (phase panel below), so C2 does not hold with the calibrated defaults. No
parameter set among the 1,920 searched gave C2 together with C1 or C3 (docs/model.md)."""),
    ("fig", '''d7 = panels("fig7", [(67, 70)])  # Fig. 7
fig, ax = plt.subplots(figsize=(10, 2.8), constrained_layout=True)
for name, d in (("fig5", d5), ("fig7", d7)):
    ax.plot(*S.broken_phase(d["t"], d["y"][:, 2] - d["y"][:, 3]), lw=0.8, label=name)
S.phase_axis(ax, label=S.LABELS["phi_wrapped"])
ax.set(xlabel=S.LABELS["t"], xlim=(60, 80), title="phase difference φ, 60-80 s (not in the paper)")
S.style_axes(ax)
ax.legend(loc="upper right");'''),
    ("md", """## Fig. 8: oscillator speeds at σ = −0.075 and −0.170 rad/(s·N), 67-70 s

**Paper.** At -0.075 the two oscillators' angular velocities hardly change (a); at -0.170 one nearly stops
while the other runs, alternately (b): the same phi_bar, two different modes (claim C3).

**Here.** The speeds are Eq. 6 evaluated at the samples (the vector field, not a finite difference). C3 holds:
steady speeds at -0.075, alternation at -0.170 (its fraction of the window is in the claims table below)."""),
    ("fig", '''fig, axs = plt.subplots(1, 2, figsize=(11, 3.8), constrained_layout=True, sharey=True)
for ax, name, tag in zip(axs, ("fig5", "fig7"), "ab"):
    d = R.timeseries(name, OUT, t_final=80.0)
    s = (d["t"] >= 67) & (d["t"] <= 70)
    w = np.asarray(mp.vector_field(0.0, d["y"][s], d["params"]))
    ax.plot(d["t"][s], w[:, 2], color=S.CHANNEL_COLORS[1], label="φ₁′ (MPA1)")
    ax.plot(d["t"][s], w[:, 3], "--", color=S.CHANNEL_COLORS[2], label="φ₂′ (MPA2)")
    sigma = S.num(float(d["params"].controller.sigma), ".3f")
    ax.set(xlabel=S.LABELS["t"], xlim=(67, 70), title=f"({tag}) σ = {sigma} rad/(s·N)")
    S.style_axes(ax)
axs[0].set_ylabel(S.LABELS["speed"])
axs[0].legend(loc="best");'''),
    ("md", """## Fig. 9: σ = 0.050 rad/(s·N), 0-100 s

**Paper.** The input pressures settle to non-zero constants and the pendulum stops: the oscillators stopped at
a stable equilibrium of Eq. 9, omega = sigma f_mi cos(theta) (claim C4).

**Here.** The `fig9` preset runs the paper's 100 s. C4 holds: both speeds go to 0, the pressures to equal
constants (about 12 kPa here) and phi to 0. The constant pressures are drawn without offset notation, so a
constant reads as a constant."""),
    ("fig", '''d9 = panels("fig9", [(0, 100)], t_final=100.0)  # Fig. 9, the paper's 0-100 s
print(f"pressures at 100 s: {d9['p1'][-1] / 1e3:.3f} kPa, {d9['p2'][-1] / 1e3:.3f} kPa")'''),
    ("md", "## Claims C1-C4 as measured (mpajax/_claims.py; thresholds in docs/model.md)"),
    ("code", '''for cid, (holds, measured, why) in R.single_run_claims(OUT).items():
    print(f"{cid}: {'holds' if holds else 'does not hold'} | {measured}" + (f" | {why}" if why else ""))'''),
])

MAPS = nb("Bifurcation maps: paper Figs. 6 and 10",
          "Arrays of `experiments/fig6.py` and `experiments/fig10.py` (201 x 201, or 21 x 21 in quick mode) over "
          "sigma in [-0.2, 0.2] (x) and omega in [-2 pi, 2 pi] rad/s (y), as in the paper, drawn with "
          "`mpajax.plotting.draw_map`. Mode rule and motion label: docs/sweep.md.", [
    ("md", """## Fig. 6: φ₀ = π/2

**Paper.** (a) the average phase difference over the plane, with sharply bounded regions: II (phi stays at
pi/2, a band around sigma = 0), I (phi at 0 or 2 pi), IIIa and IIIb (phi near pi, separated by a chaotic band);
(b) the average amplitude, diverged cells hatched, with regions i-iv along decreasing sigma (claims C6, C7).

**Here.** (a) the paper's average (the plain mean `phi_mean` of phi mod 2 pi over 70-80 s) where the sweep file
has it, else the circular mean `phi_bar`; (b) the amplitude; (c) the motion label. Region II is a band around
sigma = 0 with region I (as stopped cells) beside it, but region III covers only a few per cent of the grid and
IIIa/IIIb are not separated by a chaotic band: the cells labelled irregular are periodic orbits whose phase
swings widely (largest Lyapunov exponent ~0, docs/lyapunov.md)."""),
    ("fig", '''f6 = mp.SweepData(R.sweep_result("fig6", OUT))
phase = "phi_mean" if "phi_mean" in f6.data and np.isfinite(f6["phi_mean"]).any() else "phi_bar"
fig, axs = plt.subplots(1, 3, figsize=(17, 4.8), constrained_layout=True)
plotting.draw_map(axs[0], f6, phase, 0, title="(a) average phase difference φ̄, φ₀ = π/2")
plotting.draw_map(axs[1], f6, "amplitude", 0, title="(b) amplitude, φ₀ = π/2")
plotting.draw_map(axs[2], f6, "motion", 0, title="(c) motion of φ, φ₀ = π/2")'''),
    ("md", """## Fig. 10: φ₀ = 0 and φ₀ = π

**Paper.** (a) with phi0 = 0 the phase difference never changes: phi = 0 is an equilibrium of the symmetric
system (claim C5). (b) with phi0 = pi, fewer cells end near 0 than with pi/2 (claim C8).

**Here.** C5 holds exactly (every phi0 = 0 cell keeps phi = 0 to rounding). C8 holds: the share of cells
locked near 0 is smaller from pi than from pi/2 (numbers in the claims table below)."""),
    ("fig", '''f10 = mp.SweepData(R.sweep_result("fig10", OUT))
fig, axs = plt.subplots(1, 2, figsize=(11.5, 4.8), constrained_layout=True)
for ax, k in zip(axs, range(len(f10.coords["phi0"]))):
    p0 = S.pi_fraction(f10.coords["phi0"][k])
    plotting.draw_map(ax, f10, phase, k, title=f"({'ab'[k]}) average phase difference φ̄, φ₀ = {p0}")'''),
    ("md", """## Cells per mode and per motion label, and claims C5-C8 as measured

The motion label (read by no claim check) splits the mode rule's irregular cells by what phi does."""),
    ("code", '''for key in ("mode", "motion"):
    names = f6.categories[key]
    rows = [("fig6 phi0=pi/2", f6[key][0])] + [(f"fig10 phi0={S.pi_fraction(p)}", f10[key][k])
                                              for k, p in enumerate(f10.coords["phi0"])]
    print(f"{key:<18}" + "".join(f"{n:>11}" for n in names))
    for label, m in rows:
        print(f"{label:<18}" + "".join(f"{int((m == i).sum()):>11}" for i in range(len(names))))
for cid, (holds, measured, why) in R.sweep_claims(f6, f10).items():
    print(f"{cid}: {'holds' if holds else 'does not hold'} | {measured}" + (f" | {why}" if why else ""))'''),
])

STAB = nb("Stability of φ = 0 (beyond the paper)",
          "The paper argues from Fig. 10 that phi = 0 is an equilibrium of the system and probably locally stable, "
          "but computes no stability. Here the synchronous solution's equilibrium eigenvalues and Floquet "
          "multipliers come from autodiff (`mpajax.stability`, docs/stability.md), set beside the sweeps' maps; "
          "then its boundaries located by gradient, the largest Lyapunov exponent (is there a chaotic band?) and "
          "the continuation of the anti-phase orbit.", [
    ("md", """## The transverse growth rate of φ = 0

Negative: phi = 0 attracts nearby states. The black line is the stable / unstable boundary. Where phi = 0 is
stable the phi0 = 0 sweep stays at 0, as the paper's Fig. 10(a) shows; the map says where a perturbed start
(Fig. 10(b), phi0 = pi) could still fall back to it."""),
    ("fig", '''st = R.stability_map(OUT)
fig, ax = plt.subplots(figsize=(5.8, 4.6), constrained_layout=True)
lim = np.nanmax(np.abs(st["rate"]))
im = ax.pcolormesh(st["sigma"], st["omega"] / np.pi, st["rate"], cmap=S.RATE_CMAP, vmin=-lim, vmax=lim)
fig.colorbar(im, ax=ax, label=S.LABELS["rate"])
ax.contour(st["sigma"], st["omega"] / np.pi, st["stable"].astype(float), levels=[0.5], colors="k")
S.sigma_axis(ax)
S.omega_axis(ax)
ax.set_title("φ = 0: stable (< 0) or unstable (> 0); black: the boundary", fontsize=10)'''),
    ("code", '''# one cell, the Fig. 5 setting, as `mpajax stability --json` reports it
print(mp.stability_summary(mp.Params().replace(omega=0.2 * np.pi, sigma=-0.075)))'''),
    ("md", "## Boundaries by gradient on ω = 0.2π rad/s\n\nSafeguarded Newton on smooth indicators, derivatives by "
           "reverse-mode autodiff through the checkpointed variational solve (`experiments/boundaries.py`)."),
    ("fig", '''bnd = R.boundaries_result(OUT)
fig, ax = plt.subplots(figsize=(9, 3.8), constrained_layout=True)
per = bnd["kind"] == 1
ax.plot(bnd["sigma"][per], bnd["rate"][per], ".-", ms=3, label="synchronous orbit: max log|μ| / T")
ax.plot(bnd["sigma"][~per], bnd["rate"][~per], ".-", ms=3, label="equilibrium: max Re eig")
ax.set_yscale("symlog", linthresh=1e-3)
ax.axhline(0, color="k", lw=0.6)
for b in bnd["boundaries"]:
    ax.axvline(b["value"], color="tab:red", ls="--", lw=0.8)
ax.set(xlabel=S.LABELS["sigma"], ylabel=S.LABELS["rate"], title="φ = 0 along ω = 0.2π rad/s (red: located boundaries)")
ax.legend(fontsize=8)
for b in bnd["boundaries"]:
    print(f"{b['kind']:8s} sigma = {b['value']:.10f}  grid bracket {b['start']}  slope {b['slope']:.6g} "
          f"(FD {b['slope_fd']:.6g})  shift at tight tolerances {b['shift_tight']:.1e}")'''),
    ("md", "## Largest Lyapunov exponent of the steady state (φ₀ = π/2)\n\nTangent dynamics by JVP, "
           "renormalised every 0.5 s, slope fitted over 70-110 s (`experiments/lyapunov.py`, docs/lyapunov.md)."),
    ("fig", '''ly = R.lyapunov_map(OUT)
f6 = R.sweep_result("fig6", OUT)
fig, ax = plt.subplots(figsize=(6.2, 4.8), constrained_layout=True)
lim = np.nanmax(np.abs(ly["lle"]))
ax.set_facecolor(S.MODE_COLORS["diverged"])
im = ax.pcolormesh(ly["sigma"], ly["omega"] / np.pi, ly["lle"], cmap=S.RATE_CMAP, vmin=-lim, vmax=lim)
fig.colorbar(im, ax=ax, label=S.LABELS["lle"])
S.sigma_axis(ax)
S.omega_axis(ax)
ax.set_title("largest Lyapunov exponent, φ₀ = π/2 (dark grey: diverged)", fontsize=10)
names = [str(x) for x in f6["mode_names"]]
io = np.abs(f6["omega"][None] - ly["omega"][:, None]).argmin(1)
js = np.abs(f6["sigma"][None] - ly["sigma"][:, None]).argmin(1)
mode = f6["mode"][0][np.ix_(io, js)]
for i, nm in enumerate(names):
    v = ly["lle"][(mode == i) & np.isfinite(ly["lle"])]
    if v.size:
        print(f"{nm:10s} {v.size:4d} cells: median LLE {np.median(v):+.4f}, max {v.max():+.4f} 1/s")'''),
    ("md", "## Continuation of the anti-phase orbit in σ (ω = 0.2π rad/s)\n\nShooting with optimistix, "
           "pseudo-arclength continuation, Floquet multipliers along the branch (`experiments/continuation.py`, "
           "docs/continuation.md)."),
    ("fig", '''co = R.continuation_result(OUT)
fig, axs = plt.subplots(1, 2, figsize=(11, 3.8), constrained_layout=True)
for b in np.unique(co["branch"]):
    sel = co["branch"] == b
    s, a, st_ = co["sigma"][sel], co["amplitude"][sel], co["stable"][sel].astype(bool)
    c, first = f"C{b // 2}", b % 2 == 0  # one colour per seed, continued both ways from it
    seed = S.num(s[0], ".3g")
    axs[0].plot(s, np.where(st_, a, np.nan), "-", color=c, label=f"from σ = {seed}, stable" if first else None)
    axs[0].plot(s, np.where(st_, np.nan, a), "--", color=c, label=f"from σ = {seed}, unstable" if first else None)
    axs[1].plot(s, np.abs(co["floquet"][sel]).max(-1), ".", ms=2, color=c)
for x in co["point_sigma"]:
    for ax in axs:
        ax.axvline(x, color="k", ls=":", lw=0.8)
axs[0].set(xlabel=S.LABELS["sigma"], ylabel="θ amplitude (rad)", title="anti-phase orbit (dotted: detected points)")
axs[0].legend(fontsize=7)
axs[1].axhline(1.0, color="tab:red", lw=0.8)
axs[1].set(xlabel=S.LABELS["sigma"], ylabel="max |nontrivial Floquet multiplier|", yscale="log",
           title="multipliers (the unit circle in red)")
for t, x, T in zip(co["point_type"], co["point_sigma"], co["point_T"]):
    print(f"{t}: sigma = {x:+.9f}, T = {T:.5g} s")'''),
])

RIG = nb("Rig runs: paper Figs. 13-16 from virtual-rig logs",
         "The Sec. 4.2 cases run through the real bridge (`mpajax rig`) against `mpajax virtual-rig` on a pty, "
         "then replayed against the simulation started from the same state (`mpajax replay`).", [
    ("md", """**Paper.** Figs. 13-16 show the real rig over 60-70 s (omega = 0.8 pi rad/s). With phi0 = 0 (Figs. 13, 14,
sigma = +-0.01) the two pressures stay equal and the pendulum hardly moves: phi stays 0 (claim C9, as Fig. 10(a)).
With phi0 = pi/2, sigma = 0.01 (Fig. 15) phi drifts down and the swing stays small; sigma = -0.01 (Fig. 16) phi
grows, the MPAs alternate and the pendulum swings periodically.

**Here.** The rig is the virtual one (the model's plant behind the real serial protocol and bridge), so the
replay is a check of the bridge and the timing, not of the model against hardware. The phi0 = 0 cases stay at
phi = 0; with phi0 = pi/2 the direction of the early drift matches the paper, but exp16 settles near pi/2 without
alternating (C9 holds in part). Each figure draws the rig (command solid, measured dotted) against the
simulation from the same start (broad pale band, one colour per MPA)."""),
    ("fig", '''from mpajax.rig.replay import plot_replay, simulate_log
from mpajax.rig.runlog import load_log

duration = 20.0 if R.quick_mode() else 70.0
for name in ("exp13", "exp14", "exp15", "exp16"):
    log = load_log(R.rig_log(name, OUT, duration=duration))
    display(plot_replay(log, simulate_log(log)))  # a matplotlib Figure, drawn without pyplot'''),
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
