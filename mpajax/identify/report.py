"""The sim-to-real report's outputs: JSON without the time series, a Markdown table, the PNG figure."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["METRICS", "to_json", "report_markdown", "plot_sim_to_real"]

METRICS = (  # key, label, unit
    ("pred_theta_rms", "closed-loop {h:g} s prediction, theta RMS", "rad"),
    ("pred_phi_rms", "closed-loop {h:g} s prediction, phi RMS (wrapped)", "rad"),
    ("pred_open_loop_theta_rms", "open-loop {h:g} s replay, theta RMS", "rad"),
    ("replay_theta_rms", "open-loop replay of the whole held-out part, theta RMS", "rad"),
    ("free_theta_rms", "closed-loop free run over the held-out part, theta RMS", "rad"),
    ("free_phi_rms", "closed-loop free run over the held-out part, phi RMS (wrapped)", "rad"),
    ("free_phi_bar_err", "free run: circular mean of phi per window, abs. error", "rad"),
    ("free_phi_R_err", "free run: resultant length of phi per window, abs. error", ""),
    ("free_swing_err", "free run: theta swing per window, abs. error", "rad"),
    ("free_posture_err", "free run: mean theta per window, abs. error", "rad"),
)

def to_json(res: dict) -> dict:
    """The report without its time series: settings, parameter sets and the scalar errors (a non-finite
    error, from a diverged simulation, becomes null)."""
    def clean(x):
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, list | tuple):
            return [clean(v) for v in x]
        if isinstance(x, float | np.floating):
            return float(x) if math.isfinite(x) else None
        if isinstance(x, np.integer | np.bool_):
            return x.item()
        return x

    return clean({k: v for k, v in res.items() if k != "series"})

def _vent_note(res: dict) -> list[str]:
    """The report's line on the firmware's watchdog vents (docs/rig.md): how many, and whether degraded."""
    v = res.get("vents")
    if v is None:
        return []
    n = res["n_id"] + res["n_heldout"]
    return [f"Watchdog vents: {v['vented']} of {n} samples vented ({v['vent_events']} vent(s), "
            f"{res['vented_heldout']} in the held-out part)"
            + (f"; **degraded**: {v['degraded_why']}." if v["degraded"] else "."), ""]


def report_markdown(res: dict, title: str = "Sim-to-real report", notes: list[str] | None = None) -> str:
    """A short Markdown table of the held-out errors, one column per parameter set."""
    names = list(res["summary"])
    c = res["controller"]
    lines = [f"# {title}", "",
             f"Held-out part: {res['t_split']:.2f}-{res['t_end']:.2f} s ({res['n_heldout']} samples; the fit used "
             f"the {res['n_id']} samples before it, split {res['split']:g}). Controller: omega "
             f"{c['omega'] / math.pi:.3g}pi rad/s, sigma {c['sigma']:g} rad/(s N), A {c['A'] / 1e6:.3g} MPa, phi0 "
             f"{c['phi0'] / math.pi:.3g}pi. {res['restarts']} restarts from the measured state, horizon "
             f"{res['horizon']:g} s ({res['restarts_vented']} more left out for watchdog vents); free-run windows "
             f"{res['window']:.3g} s. Open-loop replay: driven by the "
             f"{'set-points in force (firmware codes)' if res['setpoints'] == 'fw_sp' else 'commanded set-points'}"
             f" shifted by {res['delay'] * 1e3:.1f} ms through a regulator lag of {res['tau'] * 1e3:.1f} ms, both "
             "estimated on the identification part and the same for every parameter set.", "", *_vent_note(res),
             "| error (held-out) | " + " | ".join(names) + " |", "| --- |" + " --- |" * len(names)]
    for key, label, unit in METRICS:
        vals = " | ".join(f"{res['summary'][n][key]:.4g}" for n in names)
        lines.append(f"| {label.format(h=res['horizon'])}{' [' + unit + ']' if unit else ''} | {vals} |")
    if "before" in res["summary"] and "after" in res["summary"]:
        b, a = res["summary"]["before"], res["summary"]["after"]
        lines += ["", "after / before: " + ", ".join(
            f"{k} {a[k] / b[k]:.2f}" for k, _, _ in METRICS[:4] if b[k] > 0 and math.isfinite(a[k] / b[k]))]
    for n in notes or []:
        lines += ["", n]
    return "\n".join(lines) + "\n"

def plot_sim_to_real(res: dict, path=None, title: str | None = None, dpi: float = 110):
    """PNG: measured vs predicted theta and phi (mod 2 pi) over the held-out part, before and after (the
    closed-loop predictions from each restart), the free-run window features, and the per-restart
    prediction errors (closed loop theta and phi, open loop theta). Saved to ``path`` (if given); returns the
    Figure, drawn without pyplot (no backend is selected)."""
    from .. import _style as st
    from .._io import atomic_path

    s = res["series"]
    t, tq = s["t"], s["t_pred"]
    held = t >= res["t_split"]
    style = {"before": dict(color="tab:red", ls="--"), "after": dict(color="tab:blue", ls="-")}
    names = [n for n in ("before", "after") if n in s]
    fig = st.figure((13, 11))
    gs = fig.add_gridspec(4, 6, height_ratios=[1.2, 1.2, 1.0, 1.0])
    ax = fig.add_subplot(gs[0, :])
    ax.plot(t[held], s["theta"][held], color="k", lw=1.6, label="measured")
    for n in names:
        for r in range(tq.shape[0]):
            ax.plot(tq[r], s[n]["pred_theta"][r], lw=1.0, **style[n],
                    label=f"{n}: {res['horizon']:g} s closed-loop prediction" if r == 0 else None)
    for tr in s["t_restart"]:
        ax.axvline(tr, color="0.7", lw=0.6, zorder=0)
    ax.set(xlabel=st.LABELS["t"], ylabel=st.LABELS["theta"],
           title="held-out part: restarts from the measured state (grey lines)")
    ax.legend(loc="upper right", fontsize=8, ncol=3)
    ax.grid(alpha=0.3)
    ax = fig.add_subplot(gs[1, :])
    ax.plot(t[held], np.mod(s["phi"][held], 2 * np.pi), ".", ms=2.5, color="k", label="measured")
    for n in names:
        for r in range(tq.shape[0]):
            ax.plot(tq[r], np.mod(s[n]["pred_phi"][r], 2 * np.pi), ".", ms=1.2, color=style[n]["color"],
                    label=f"{n}: prediction" if r == 0 else None)
    for tr in s["t_restart"]:
        ax.axvline(tr, color="0.7", lw=0.6, zorder=0)
    st.phase_axis(ax, label=st.LABELS["phi_wrapped"])
    ax.set(xlabel=st.LABELS["t"])
    ax.legend(loc="upper right", fontsize=8, ncol=3, markerscale=4)
    ax.grid(alpha=0.3)
    mid = 0.5 * (s["edges"][:-1] + s["edges"][1:])
    for j, (col, lab) in enumerate(((0, "circular mean of φ (rad)"), (2, "swing of θ (rad)"))):
        ax = fig.add_subplot(gs[2, 3 * j: 3 * j + 3])
        ax.plot(mid, s["features_meas"][:, col], "o-", color="k", label="measured")
        for n in names:
            ax.plot(mid, s[n]["features"][:, col], "s" if n == "before" else "^", color=style[n]["color"],
                    ls=style[n]["ls"], label=f"{n}: free run from the split")
        if col == 0:
            st.phase_axis(ax)
        ax.set(xlabel=f"window centre t (s) ({res['window']:.3g} s windows)", ylabel=lab,
               title="free run over the held-out part, per window")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    width = 0.35 * res["horizon"]
    panels = (("err_theta", "pred_theta_rms", "θ RMS error (rad)", "closed loop"),
              ("err_phi", "pred_phi_rms", "φ RMS error, wrapped (rad)", "closed loop"),
              ("err_open_loop", "pred_open_loop_theta_rms", "θ RMS error (rad)", "open loop"))
    for j, (key, tot_key, lab, kind) in enumerate(panels):
        ax = fig.add_subplot(gs[3, 2 * j: 2 * j + 2])
        top = 0.0
        for i, n in enumerate(names):
            e = s[n][key]
            top = max(top, float(np.max(e[np.isfinite(e)], initial=0.0)))
            ax.bar(s["t_restart"] + (i + 0.5) * width, e, width=width, color=style[n]["color"],
                   alpha=0.8, label=f"{n} (overall {res['summary'][n][tot_key]:.3g} rad)")
        ax.set(xlabel="restart time t (s)", ylabel=lab, ylim=(0, 1.7 * top if top > 0 else 1.0),
               title=f"{kind}: {res['horizon']:g} s-ahead error per restart")
        ax.title.set_fontsize(10)
        ax.legend(fontsize=7.5, loc="upper center")
        ax.grid(alpha=0.3, axis="y")
    c = res["controller"]
    fig.suptitle(title or (f"sim-to-real on the held-out part ({res['t_split']:.1f}-{res['t_end']:.1f} s): "
                           f"ω = {st.pi_multiple(c['omega'])} rad/s, σ = {st.num(c['sigma'])} rad/(s·N), "
                           f"A = {c['A'] / 1e6:.3g} MPa"))
    if path is not None:
        with atomic_path(path) as tmp:
            st.save(fig, tmp, dpi)
    return fig
