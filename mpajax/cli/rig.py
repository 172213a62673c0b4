"""``mpajax virtual-rig``, ``mpajax rig`` and ``mpajax replay`` (docs/cli.md; docs/rig.md)."""

from __future__ import annotations

import json
import math
import signal
import sys
import time
import warnings
from pathlib import Path

from .common import (
    UsageError,
    add_output_flags,
    add_param_flags,
    add_run_flags,
    check_in,
    check_out,
    file_path,
    integer,
    number,
    print_json,
)

__all__ = ["add_commands"]

_CONFIG_HELP = "rig config TOML; default: the built-in one (= hardware/rig.toml)"


def add_commands(sub) -> None:
    from .._presets import PRESETS  # a plain table: no JAX

    v = sub.add_parser("virtual-rig", help="play the Arduino and the pendulum on a pseudo-terminal")
    v.add_argument("--preset", choices=sorted(PRESETS), help="parameters of the simulated plant; default: none")
    add_param_flags(v, "--params", "--set", "--gamma", "--tension-model", "--slack",
                    helps={"--params": "JSON parameter file for the plant; default: the built-in parameters"})
    v.add_argument("--config", type=file_path, help=_CONFIG_HELP)
    v.add_argument("--speed", type=number, default=1.0, help="rig seconds per wall second (1); default: 1")
    v.add_argument("--seed", type=integer, default=0, help="seed of the sensor noise and fault injection; "
                   "default: 0")
    v.add_argument("--garbage", type=number, default=0.0, help="probability per frame of a garbage burst (1); "
                   "default: 0")
    v.add_argument("--truncate", type=number, default=0.0, help="probability per frame of a truncated copy (1); "
                   "default: 0")
    v.add_argument("--drop", type=number, default=0.0, help="probability per frame that it is not sent (1); "
                   "default: 0")
    v.add_argument("--stall-after", type=number, help="stop sending frames after S s of rig time; default: never")
    v.add_argument("--duplicate", type=number, default=0.0, help="probability per frame that it is sent twice (1); "
                   "default: 0")
    v.add_argument("--stale", type=number, default=0.0, help="probability per frame that the frame 10 before it "
                   "is sent again first (1); default: 0")
    v.add_argument("--freeze-clock-after", type=number, help="the firmware clock stops S s (rig time) after the "
                   "first command, frames keep coming; default: never")
    v.add_argument("--seq-jump-after", type=number, help="seq jumps far forward (mpajax.rig.virtual.SEQ_JUMP) S s "
                   "after the first command; default: never")
    v.add_argument("--rail-after", type=number, help="load cell 1 reads 0 counts S s after the first command; "
                   "default: never")
    v.add_argument("--leak-after", type=number, help="MPA 1 loses its pressure S s after the first command (a "
                   "leak, a burst MPA or no supply: its pressure falls to 0 whatever the set-point); default: never")
    v.add_argument("--micros-start", type=integer, default=0, help="firmware clock at start, us (to test its "
                   "wraparound); default: 0 us")
    v.add_argument("--record", type=file_path, metavar="FILE.csv", help="write every command received here; default: "
                   "not written")
    v.set_defaults(run=_run_virtual)

    r = sub.add_parser("rig", help="run the serial bridge to the pendulum rig (or the virtual rig)")
    r.add_argument("--port", help="serial port, e.g. /dev/ttyACM0 or the path virtual-rig printed (required, "
                   "except with --write-config)")
    r.add_argument("--config", type=file_path, help=_CONFIG_HELP)
    r.add_argument("--write-config", type=file_path, metavar="FILE.toml", help="write the built-in config (the "
                   "template to calibrate, docs/rig.md) to FILE and exit; an existing FILE is kept unless --force; "
                   "default: not written")
    r.add_argument("--force", action="store_true", help="--write-config: overwrite an existing FILE; default: "
                   "refuse to")
    add_run_flags(r, preset_help="controller parameters (default exp16 when neither --omega/--sigma/--phi0 nor a "
                                     "--params file holding them is given)")
    add_param_flags(r)
    r.add_argument("--duration", type=number, help="run length, s of rig time; default: the preset's t_final")
    r.add_argument("--log", type=file_path, metavar="FILE.csv", help="run log; default: rig-YYYYmmdd-HHMMSS.csv")
    r.add_argument("--json", action="store_true", help="also print the closing summary (samples, missed, vented, "
                   "dropped frames, degraded and why, how the run ended, exit code) as one JSON object on stdout "
                   "(docs/rig.md); default: off, the closing line on stderr only")
    add_output_flags(r, quiet_help="no live status line")
    r.set_defaults(run=_run_rig)

    p = sub.add_parser("replay", help="plot a logged rig run over the simulation from the same state")
    p.add_argument("file", type=file_path, help="run log written by `mpajax rig --log`")
    p.add_argument("--plot", type=file_path, metavar="FILE.png", help="figure, in any format matplotlib writes (from "
                   "the suffix); default: the log's name with .png")
    add_output_flags(p, json_help="print the summary as one JSON object")
    p.set_defaults(run=_run_replay)


def _config(path):
    from ..rig.config import ConfigError, load_config

    try:
        if path is not None and Path(path).is_dir():
            raise UsageError(f"--config {path}: is a folder, give a TOML file")
        return load_config(path)
    except ConfigError as e:
        raise UsageError(str(e)) from None
    except UnicodeDecodeError:  # a ValueError too: caught first
        raise UsageError(f"--config {path}: not a text (TOML) file") from None
    except OSError as e:
        raise UsageError(f"--config {path}: cannot be read ({e.strerror})") from None


def _write_config(path: Path, force: bool) -> int:
    """``rig --write-config FILE``: the built-in config's template, written atomically; an existing file is
    refused unless ``force``."""
    from .._io import OutputError, atomic_path
    from ..rig.config import template_text

    check_out(path, None, "--write-config")
    if (path.exists() or path.is_symlink()) and not force:
        raise UsageError(f"--write-config {path}: exists; give --force to overwrite it, or another file name")
    try:
        with atomic_path(path) as tmp:
            Path(tmp).write_text(template_text())
    except OutputError as e:
        raise UsageError(f"--write-config {e}") from None
    _say(sys.stderr, f"rig: wrote the built-in config to {path}: calibrate it (hardware/WIRING.md) and run with "
                     f"--config {path}")
    return 0


def _say(stream, text: str) -> None:
    """Print a line that must not end the command if it cannot be shown: a closed pipe or a hung-up terminal
    on ``stream`` after the run only loses the line (the exit code and the log say how the run ended)."""
    try:
        print(text, file=stream, flush=True)
    except (OSError, ValueError):
        from .._io import release_stream

        release_stream(stream)


def _rate(name: str, x: float) -> float:
    if not 0.0 <= x <= 1.0:
        raise UsageError(f"{name} {x:g}: must be a probability in [0, 1]")
    return x


def _plant_params(args):
    """The plant: defaults < --params < --preset < the parameter flags (docs/cli.md, "Parameters")."""
    from .._paramfile import resolve_run
    from .common import _flag_values, params_file

    file = params_file(args.params) if args.params else None
    return resolve_run(file=file, preset=args.preset, flags=_flag_values(args), need_controller=False)[0]


def _run_virtual(args) -> int:
    from .._limits import check_duration
    from ..rig.virtual import FaultPlan, VirtualRig, open_pty

    cfg = _config(args.config)
    if not (math.isfinite(args.speed) and 0.01 <= args.speed <= 100):
        raise UsageError(f"--speed {args.speed:g}: must be in [0.01, 100] rig seconds per wall second")
    for flag in ("stall_after", "freeze_clock_after", "seq_jump_after", "rail_after", "leak_after"):
        if getattr(args, flag) is not None:
            check_duration(f"--{flag.replace('_', '-')}", getattr(args, flag), allow_zero=True)
    if not 0 <= args.seed < 2**63:
        raise UsageError(f"--seed {args.seed}: must be an integer in [0, 2^63)")
    check_out(args.record, None, "--record")
    if not 0 <= args.micros_start < 2**32:
        raise UsageError(f"--micros-start {args.micros_start}: must be in [0, 2^32) us")
    faults = FaultPlan(_rate("--garbage", args.garbage), _rate("--truncate", args.truncate),
                       _rate("--drop", args.drop), args.stall_after, _rate("--duplicate", args.duplicate),
                       _rate("--stale", args.stale), args.freeze_clock_after, args.seq_jump_after, args.rail_after,
                       args.leak_after)
    params = _plant_params(args)
    try:  # written as the commands arrive (a record of a live run, not a result written at the end)
        record = open(args.record, "w", buffering=1) if args.record else None  # noqa: SIM115
    except OSError as e:
        raise UsageError(f"--record {args.record}: cannot write it ({e.strerror})") from None
    if record:
        record.write("t,seq,sp1,sp2,heartbeat\n")
    rig = VirtualRig(params, cfg, speed=args.speed, seed=args.seed, faults=faults, record=record,
                     micros_start=args.micros_start)
    master, slave, path = open_pty()
    print(path, flush=True)  # the contract: the port is the first line of output
    print(f"virtual-rig: serving on {path} at {args.speed:g}x (Ctrl-C to stop)", file=sys.stderr, flush=True)

    # A stop signal ends the serving loop between two of its steps, never inside one: raised as an exception
    # it could land between reading a client's last commands and acting on them, and lose them (a bridge's
    # closing zero commands once went unrecorded so). The loop then takes what is still on the wire.
    stop = []

    def _term(signum, frame):
        stop.append(signum)

    signal.signal(signal.SIGTERM, _term)
    signal.signal(signal.SIGINT, _term)  # also when started in the background, where SIGINT is ignored
    try:
        stats = rig.serve(master, should_stop=lambda: bool(stop))
    finally:
        if record:
            record.close()
    print("virtual-rig: stats " + json.dumps(vars(stats)), file=sys.stderr, flush=True)
    return 0


def _run_rig(args) -> int:
    from .._limits import check_duration
    from .._paramfile import CONTROLLER_KEYS
    from ..rig.bridge import StopRequest
    from ..rig.runlog import sidecar_path
    from .common import params_file, resolve_params

    if args.write_config is not None:
        return _write_config(args.write_config, args.force)
    if args.port is None:
        raise UsageError("--port is required (the Uno's port, e.g. /dev/ttyACM0, or the path virtual-rig "
                         "printed); or --write-config FILE to get the config template")
    cfg = _config(args.config)
    if args.preset is None and args.omega is None and args.sigma is None and args.phi0 is None and \
            not (args.params and set(CONTROLLER_KEYS) <= params_file(args.params)[1]):
        args.preset = "exp16"  # no run named anywhere: the paper's case 16
    params, t_final = resolve_params(args)
    duration = t_final if args.duration is None else args.duration
    check_duration("--duration", duration)
    log_path = args.log or Path(time.strftime("rig-%Y%m%d-%H%M%S.csv"))
    check_out(log_path, None, "--log")
    check_out(sidecar_path(log_path), None, "--log")  # its metadata file beside it
    peak = 2 * float(params.controller.A)
    if peak > cfg.p_max_pa:
        print(f"mpajax: warning: 2A = {peak / 1e6:g} MPa exceeds safety.p_max = {cfg.p_max_pa / 1e6:g} MPa; "
              "set-points will be clamped", file=sys.stderr)
    # Every catchable signal that would end the process (Ctrl-C, kill, timeout, a service manager, a closed
    # terminal or pipe, SIGQUIT, SIGUSR1, ...) stops the run the same way: zero pressure first, then a logged
    # stop event (bridge.StopRequest).
    stop = StopRequest()
    restore = stop.install()
    try:
        return _rig_session(args, cfg, params, duration, log_path, stop)
    finally:
        restore()


def _rig_session(args, cfg, params, duration, log_path, stop) -> int:
    import dataclasses

    import serial

    from .._io import dumps
    from ..rig.bridge import BridgeError, command_zero, open_port, run_bridge, wait_for_hello
    from ..rig.protocol import Decoder
    from ..rig.runlog import LogError, RunLog

    try:
        ser = open_port(args.port, cfg)
    except (serial.SerialException, OSError, ValueError) as e:
        raise UsageError(f"--port {args.port}: cannot open it ({e}); give the Uno's port, e.g. /dev/ttyACM0, "
                         "or the path virtual-rig printed") from None
    # Everything slow (params.to_dict dispatches JAX) happens before the hello: after it the input is
    # flushed and the loop must start at once, or it begins with a backlog of stale frames.
    meta = {"params": params.to_dict(), "preset": args.preset, "duration": duration, "port": args.port,
            "config": cfg.to_dict(), "config_source": cfg.source}
    res = None
    try:
        try:
            hello = wait_for_hello(ser, cfg, stop=stop)
        except (BridgeError, OSError) as e:  # serial.SerialException is an OSError
            command_zero(ser, Decoder(), 0, confirm_s=0.0)  # nothing was commanded yet; zero all the same
            _say(sys.stderr, f"mpajax: error: {e}")
            code = 1 if stop.signum is None else 128 + stop.signum
            if args.json:
                _say(sys.stdout, dumps(closing_summary(None, None, error=str(e), sig=stop.name, exit_code=code)))
            return code
        try:
            log = RunLog(log_path, {**meta, "hello": vars(hello), "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")})
        except LogError as e:  # nothing was commanded yet (the finally below sends zero all the same)
            raise UsageError(f"--log {log_path}: cannot write the run log ({e.strerror})") from None
        try:
            res = run_bridge(ser, cfg, params, duration, log, hello=hello, status=None if args.quiet else sys.stderr,
                             stop=stop)
        finally:
            err = log.close({"reason": res.reason, "fault": res.fault, "signal": res.signal, **res.counters}
                            if res else {"reason": "error"})
        if err is not None and res.reason == "completed":  # its last lines could not be written: not complete
            res = dataclasses.replace(res, reason="fault", fault=str(err), signal=None, signum=None)
    finally:
        if res is None:  # an exception outside the loop (the loop commands zero itself)
            command_zero(ser, Decoder(), 0, confirm_s=0.0)
        try:
            ser.close()
        except OSError:  # a port that failed during the run: zero was sent (or tried) before
            pass
    _say(sys.stderr, closing_line(res, log_path))
    if args.json:
        _say(sys.stdout, dumps(closing_summary(res, log_path)))
    return res.exit_code


def closing_summary(res, log_path, *, error: str | None = None, sig: str | None = None,
                    exit_code: int | None = None) -> dict:
    """The closing line's facts as one JSON object (docs/rig.md, "rig --json"). ``res`` None: the run never
    started (no hello); ``error`` says why."""
    if res is None:
        return {"reason": "error", "fault": error, "signal": sig, "exit_code": exit_code, "samples": 0,
                "missed": 0, "bad": 0, "duplicates": 0, "stale": 0, "dropped": 0, "vented": 0, "vent_events": 0,
                "vented_share": 0.0, "degraded": False, "degraded_why": None, "zero_confirmed": False, "log": None}
    c = res.counters
    return {"reason": res.reason, "fault": res.fault, "signal": res.signal, "exit_code": res.exit_code,
            "samples": res.samples, "missed": c["missed"], "bad": c["bad"], "duplicates": c["duplicates"],
            "stale": c["stale"], "dropped": c["duplicates"] + c["stale"], "vented": c["vented"],
            "vent_events": c["vent_events"], "vented_share": c["vented_share"], "degraded": c["degraded"],
            "degraded_why": c["degraded_why"], "zero_confirmed": res.zero_confirmed, "log": str(log_path)}


def closing_line(res, log_path) -> str:
    """The bridge's last line: how the run ended, its counters, the vents, and whether it is degraded."""
    c = res.counters
    how = res.reason + (f" by {res.signal}" if res.signal else "") + (f": {res.fault}" if res.fault else "")
    drop = f", {c['duplicates']} duplicate and {c['stale']} stale frames dropped" if c["duplicates"] or c["stale"] \
        else ""
    vent = (f"{c['vented']} of {res.samples} samples vented ({100 * c['vented_share']:.1f} %, {c['vent_events']} "
            f"watchdog vent(s))")
    deg = f"; DEGRADED: {c['degraded_why']}" if c["degraded"] else ""
    return (f"rig: {how}; {res.samples} samples, {c['missed']} missed, {c['bad']} bad frames{drop}; {vent}; "
            f"zero pressure {'confirmed' if res.zero_confirmed else 'sent'}; log {log_path}{deg}")


def _run_replay(args) -> int:
    from ..rig.replay import replay

    check_in(args.file, "log file")
    plot = args.plot or args.file.with_suffix(".png")
    check_out(plot, None, "--plot", plot=True)
    # Warnings (NumPy's on odd data) are folded into the one error line, or shown as one line each after a
    # replay that worked: never a warning's two-line report before an error.
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            summary = replay(args.file, plot)
        except UnicodeDecodeError:  # a ValueError too: caught first
            raise UsageError(f"{args.file}: not a text file (a run log is CSV)") from None
        except ValueError as e:
            seen = sorted({str(w.message) for w in caught})
            raise UsageError(str(e) + (f" (warnings: {'; '.join(seen)})" if seen else "")) from None
    for m in sorted({str(w.message) for w in caught}):
        print(f"mpajax: warning: {m}", file=sys.stderr)
    summary["plot"] = str(plot)
    if args.json:
        print_json(summary)
    else:
        drop = (f", {summary['duplicates']} duplicate and {summary['stale']} stale frames dropped"
                if summary["duplicates"] or summary["stale"] else "")
        print(f"{args.file}: {summary['samples']} samples over {summary['duration']:.2f} s "
              f"({'complete' if summary['complete'] else 'cut off'}; {summary['missed']} missed, "
              f"{summary['bad']} bad frames{drop}; {summary['vented']} samples vented in {summary['vent_events']} "
              f"watchdog vent(s)); last {summary['window'][1] - summary['window'][0]:.1f} s: "
              f"phi_bar rig {summary['phi_bar_rig']:.3f} vs simulation {summary['phi_bar_sim']:.3f} rad; plot {plot}"
              + (f"; DEGRADED: {summary['degraded_why']}" if summary["degraded"] else ""))
    return 0
