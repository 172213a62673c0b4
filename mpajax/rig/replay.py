"""Replay a logged rig run beside the simulation started from the same state (paper Figs. 13-16 style).

The simulation uses the parameters recorded in the log and starts from the first sample:
theta and phi1, phi2 as logged, theta' from a least-squares slope over the first samples.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .._derivative import slope
from .._paramfile import params_of_log
from .config import DEFAULTS
from .runlog import LoadedLog, load_log

__all__ = ["initial_state_of", "simulate_log", "replay", "plot_replay", "log_vents"]


def log_vents(log) -> dict:
    """``sample.vent_summary`` of a log's rows (a LoadedLog, or its data dict), with the vent limit of the
    config it was run with (the defaults for a log without one)."""
    import numpy as np

    from .config import make_config
    from .sample import vent_summary

    data = log.data if hasattr(log, "data") else log
    cfg = (getattr(log, "meta", None) or {}).get("config")
    try:  # a log from before the limit existed, or from another version: its known keys over the defaults
        cfg = make_config({sec: {k: v for k, v in keys.items() if k in DEFAULTS.get(sec, {})}
                           for sec, keys in cfg.items() if sec in DEFAULTS}, "the log's config")
    except Exception:
        cfg = make_config()
    flags = data["fw_flags"] if "fw_flags" in data else np.zeros(len(data["t"]), np.int64)
    return vent_summary(flags, cfg)


def initial_state_of(log: LoadedLog, n_fit: int = 5) -> np.ndarray:
    """y0 = [theta, theta', phi1, phi2] at the first logged sample."""
    d = log.data
    if len(log) == 0:
        raise ValueError("the log has no samples")
    k = min(n_fit, len(log))
    first = {c: float(d[c][0]) for c in ("t", "theta", "phi1", "phi2")}
    bad = [c for c, v in first.items() if not np.isfinite(v)]
    if bad:  # a NaN start would give a NaN simulation reported as a result
        raise ValueError(f"the log's first sample has non-finite {', '.join(bad)}: the simulation cannot start "
                         "from it")
    theta_dot = slope(d["t"][:k], d["theta"][:k]) if k >= 2 else 0.0
    if not np.isfinite(theta_dot):
        raise ValueError(f"the log's first {k} samples give a non-finite angular velocity")
    return np.array([d["theta"][0], theta_dot, d["phi1"][0], d["phi2"][0]])


def simulate_log(log: LoadedLog, dt: float = 0.01):
    """``mpajax.simulate`` with the log's parameters from its first state over its duration (rig time)."""
    from .._simulate import simulate

    t_end = float(log.data["t"][-1])
    if not t_end > 0:
        raise ValueError("the log spans no time: nothing to simulate")
    ts = np.arange(0.0, t_end, dt)
    ts = np.append(ts, t_end) if t_end - ts[-1] > 1e-9 else ts
    return simulate(params_of_log(log.meta, "the log"), t_end, ts=ts, y0=initial_state_of(log))


def replay(path: str | Path, plot: str | Path | None = None, window: float = 10.0) -> dict:
    """Load a run log, simulate the same run, optionally plot both; return a summary dict."""
    from .._metrics import circular_mean

    log = load_log(path)
    if len(log) < 2:
        raise ValueError(f"{path}: the log has {len(log)} sample(s); at least 2 are needed to replay it")
    d = log.data
    t_end = float(d["t"][-1])
    sol = simulate_log(log)
    t_sim = np.asarray(sol.t)
    phi_sim = np.asarray(sol.phi)
    lo = max(0.0, t_end - window)
    rig_w, sim_w = d["t"] >= lo, t_sim >= lo
    end = log.end or {}
    summary = {
        "samples": len(log), "duration": t_end, "complete": log.complete,
        "missed": int(d["missed"][-1]), "bad": int(d["bad"][-1]),
        "duplicates": end.get("duplicates"), "stale": end.get("stale"),  # dropped frames: only the end line has them
        **log_vents(log),
        "fault": next((e["message"] for e in log.events if e.get("kind") == "fault"), None),
        "window": [lo, t_end],
        "phi_bar_rig": float(circular_mean(d["phi1"][rig_w] - d["phi2"][rig_w])[0]),
        "phi_bar_sim": float(circular_mean(phi_sim[sim_w])[0]),
        "swing_rig": float(np.ptp(d["theta"][rig_w]) / 2),
        "swing_sim": float(np.ptp(np.asarray(sol.theta)[sim_w]) / 2),
        "sim_diverged": bool(sol.diverged),
    }
    if plot is not None:
        plot_replay(log, sol, plot)
    return summary


def plot_replay(log: LoadedLog, sol, path=None, span: float = 3.0, dpi=None):
    """Pressures (commanded, measured, simulated) and angle over the first and last ``span`` s; phase
    difference over the whole run, rig against simulation. Saved to ``path`` (if given); returns the Figure,
    drawn without pyplot (no backend is selected)."""
    from .. import _style as st
    from .._io import atomic_path

    d = log.data
    sig = sol.signals()
    ts, th_s = np.asarray(sol.t), np.asarray(sol.theta)
    p1_s, p2_s = np.asarray(sig["p1"]), np.asarray(sig["p2"])
    t = d["t"]
    t_end = float(t[-1])
    # the paper's rig figures (13-16) show 60-70 s
    late = st.PAPER_WINDOWS["rig"] if t_end >= st.PAPER_WINDOWS["rig"][1] else (t_end - span, t_end)
    windows = [(0.0, min(span, t_end))] + ([late] if t_end > 2 * span else [])
    c1, c2 = st.CHANNEL_COLORS[1], st.CHANNEL_COLORS[2]
    fig = st.figure((12.5, 8.4))
    gs = fig.add_gridspec(3, len(windows))
    for j, (a, b) in enumerate(windows):
        r, s = (t >= a) & (t <= b), (ts >= a) & (ts <= b)
        ax = fig.add_subplot(gs[0, j])
        # rig: command solid, measured dotted; simulation: a broad pale band per MPA, so the two simulated
        # pressures are told apart by colour (and from the rig's curves by width)
        ax.plot(ts[s], p1_s[s] / 1e6, color=c1, lw=4, alpha=0.25, label="P₁ simulation")
        ax.plot(ts[s], p2_s[s] / 1e6, color=c2, lw=4, alpha=0.25, label="P₂ simulation")
        ax.plot(t[r], d["p1_cmd"][r] / 1e6, color=c1, lw=1.2, label="P₁ command")
        ax.plot(t[r], d["p2_cmd"][r] / 1e6, color=c2, lw=1.2, label="P₂ command")
        ax.plot(t[r], d["p1_meas"][r] / 1e6, color=c1, ls=":", label="P₁ measured")
        ax.plot(t[r], d["p2_meas"][r] / 1e6, color=c2, ls=":", label="P₂ measured")
        ax.set(xlabel=st.LABELS["t"], ylabel=st.LABELS["pressure"], xlim=(a, b))
        ax.set_title(f"(a) input pressures, {a:.0f}-{b:.0f} s", fontsize=10)
        if j == 0:  # one legend per row, outside the panels: it covers no curve
            fig.legend(*ax.get_legend_handles_labels(), loc="outside right upper", fontsize=8)
        st.style_axes(ax)
        ax = fig.add_subplot(gs[1, j])
        ax.plot(ts[s], th_s[s], color="k", lw=4, alpha=0.2, label="θ simulation")
        ax.plot(t[r], d["theta"][r], color="k", lw=1.2, label="θ rig")
        ax.set(xlabel=st.LABELS["t"], ylabel=st.LABELS["theta"], xlim=(a, b))
        ax.set_title(f"(b) pendulum angle, {a:.0f}-{b:.0f} s", fontsize=10)
        if j == 0:
            fig.legend(*ax.get_legend_handles_labels(), loc="outside right center", fontsize=8)
        st.style_axes(ax)
    ax = fig.add_subplot(gs[2, :])
    st.phase_band(ax, ts, np.asarray(sol.phi), color="0.45", label="simulation", alpha=0.3, lw=3)
    how = st.phase_band(ax, t, d["phi1"] - d["phi2"], color="#6a3d9a", label="rig", alpha=0.35)
    st.phase_axis(ax, label=st.LABELS["phi_wrapped"])
    ax.set(xlabel=st.LABELS["t"], xlim=(0, t_end))
    ax.set_title(st.phase_title(how), fontsize=10)
    fig.legend(*ax.get_legend_handles_labels(), loc="outside right lower", fontsize=8)
    st.style_axes(ax)
    c = log.meta.get("params", {})
    nan = float("nan")
    fig.suptitle(f"rig run {log.meta.get('preset') or ''}: ω = {st.pi_multiple(c.get('omega', nan))} rad/s, "
                 f"σ = {st.num(c.get('sigma', nan))} rad/(s·N), A = {c.get('A', nan) / 1e6:.3g} MPa, "
                 f"φ₀ = {st.pi_fraction(c.get('phi0', nan))}; simulated from the same start")
    if path is not None:
        with atomic_path(path) as tmp:
            st.save(fig, tmp, dpi)
    return fig
