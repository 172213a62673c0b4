"""``mpajax simulate``: one trajectory (Eqs. 1-8) to FILE.npz, a figure and a summary (docs/cli.md)."""

from __future__ import annotations

import sys

from .common import (
    EXIT_MAX_STEPS,
    add_limit_flags,
    add_output_flags,
    add_param_flags,
    add_run_flags,
    add_solver_flags,
    check_out,
    check_run_given,
    file_path,
    number,
    print_json,
    resolve_params,
    run_t_final,
    settings_from_args,
)

__all__ = ["add_commands"]


def add_commands(sub) -> None:
    p = sub.add_parser("simulate", help="simulate one trajectory (Eqs. 1-8) and save / plot it")
    add_run_flags(p)
    add_param_flags(p)
    from .._settings import Settings

    p.add_argument("--t-final", type=number, help=f"duration, s; default: the preset's, else {Settings.t_final:g} s")
    p.add_argument("--dt", type=number, help=f"sample interval, s; default: {Settings.dt:g} s")
    add_solver_flags(p)
    p.add_argument("--out", type=file_path, metavar="FILE.npz", help="write the trajectory here; default: not written")
    p.add_argument("--plot", type=file_path, metavar="FILE.png", help="write a figure here, in any format matplotlib "
                   "writes (from the suffix: .png, .pdf, .svg, ...); default: not drawn")
    add_limit_flags(p)
    add_output_flags(p, json_help="print the summary as one JSON object")
    p.set_defaults(run=_run)


def _run(args) -> int:
    from .._limits import check_trajectory

    # Everything that needs no model first, before JAX loads: output paths, that a run is named, the
    # settings and the trajectory's memory.
    check_out(args.out, ".npz", "--out")
    check_out(args.plot, None, "--plot", plot=True)
    check_run_given(args)
    settings = settings_from_args(args, t_final=run_t_final(args))
    check_trajectory(settings, max_memory_gb=args.max_memory)

    import numpy as np

    from .._io import Outputs, dumps
    from .._limits import check_steps, needs_step_probe
    from .._metrics import window_metrics
    from .._simulate import simulate

    params, _ = resolve_params(args)
    if needs_step_probe(settings):  # a long run: estimate its steps from its first seconds
        from .._preflight import probe_steps

        steps, reached, diverged = probe_steps(params, settings)
        if not diverged:
            check_steps(settings, steps, max(reached, 1e-9))
    sol = simulate(params, settings=settings)
    t_final, window = settings.t_final, settings.window
    sig = sol.signals()
    t = np.asarray(sol.t)
    ok = np.isfinite(np.asarray(sol.theta))
    arrays = {"t": t[ok], "theta": np.asarray(sol.theta)[ok], "theta_dot": np.asarray(sol.theta_dot)[ok],
              "phi1": np.asarray(sol.phi1)[ok], "phi2": np.asarray(sol.phi2)[ok]}
    for k in ("p1", "p2", "f1", "f2"):
        arrays[k] = np.asarray(sig[k])[ok]
    met = {k: float(v) for k, v in window_metrics(sol.t, sol.y, window).items()}
    outcome = sol.outcome
    summary = {"t_end": float(sol.t_end), "outcome": outcome, "diverged": bool(sol.diverged), "cause": sol.cause,
               "num_steps": int(sol.num_steps), "max_steps": settings.max_steps, "window": list(window), **met}
    pdict = params.to_dict()
    with Outputs() as out:  # both files appear at the end, or neither
        if args.out:
            with open(out.stage(args.out), "wb") as fh:
                np.savez(fh, **arrays, params_json=dumps(pdict), summary_json=dumps(summary))
        if args.plot:
            from .. import _style as st
            from .._plot import plot_timeseries

            title = st.run_title(params.controller, extra=f"({params.mpa.tension_model} tension model)")
            plot_timeseries(arrays["t"], arrays["theta"], arrays["phi1"] - arrays["phi2"], arrays["p1"],
                            arrays["p2"], out.stage(args.plot), title=title)
    if args.json:
        print_json(summary)
    else:
        # a divergence can stop the solve within milliseconds: show enough digits to see where
        t_end = f"{float(sol.t_end):.2f}" if outcome == "completed" else f"{float(sol.t_end):.3g}"
        state = {"completed": "steady", "diverged": f"diverged ({sol.cause})",
                 "max_steps": f"out of steps (--max-steps {settings.max_steps}) before t_final = {t_final:g} s"}
        state = state[outcome]
        print(f"simulated {t_end} s in {int(sol.num_steps)} steps: {state}; "
              f"window {window[0]:g}-{window[1]:g} s: phi_mean = {met['phi_mean']:.4f} rad (plain mean), "
              f"phi_bar = {met['phi_bar']:.4f} rad (circular, R = {met['phi_R']:.3f}), "
              f"amplitude = {met['amplitude']:.4f} rad")
    if outcome == "max_steps":
        print(f"mpajax: incomplete: the solve ran out of steps at t = {float(sol.t_end):.3g} s of {t_final:g} s "
              f"(--max-steps {settings.max_steps}); give a larger --max-steps to reach t_final", file=sys.stderr)
        return EXIT_MAX_STEPS
    return 0
