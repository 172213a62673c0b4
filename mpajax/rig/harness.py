"""An in-process virtual-rig run (no pty, no wall clock): deterministic logs for tests, identification and
quick reports. The virtual rig's plant and firmware (``virtual``) under the bridge's own per-sample step
(``sample.SampleStep``), written as a run log (``runlog``). Re-exported as ``mpajax.rig.virtual_log`` and, for
the code that made logs before it lived here, ``mpajax.identify.virtual_log``.
"""

from __future__ import annotations

from collections import deque
from typing import TYPE_CHECKING

import numpy as np

from .config import make_config
from .protocol import Command
from .runlog import COLUMNS, INTEGER_MAX, LoadedLog, RunLog, load_log
from .sample import SampleStep
from .virtual import VirtualRig

if TYPE_CHECKING:
    from .._params import Params

__all__ = ["virtual_log"]


def virtual_log(params: Params, duration: float, *, seed: int = 0, latency: float = 0.002, config=None,
                path=None, preset: str | None = None):
    """A run of the virtual rig's plant and firmware (``mpajax.rig.virtual``) under the bridge's loop,
    stepped in one process in rig time: the same physics, sensor quantisation and noise, controller,
    set-point rules and log columns as ``mpajax rig`` against ``mpajax virtual-rig``, but each command
    reaches the firmware a fixed ``latency`` s after its sensor frame (no pty, no load-dependent delays or
    watchdog vents). ``params``: the rig's plant and controller. ``path``: also write it as a run log.
    Returns a LoadedLog.
    """
    cfg = make_config() if config is None else config
    rig = VirtualRig(params, cfg, seed=seed)
    step = SampleStep(cfg, params.controller)  # the bridge's own per-sample step and safety rules
    rate, per = rig.rate, rig.frame_ticks
    lat = max(int(round(latency * rate)), 0)
    n = int(round(duration * rate / per)) + 1
    meta = {"params": params.to_dict(), "preset": preset, "duration": float(duration), "port": "in-process",
            "config": cfg.to_dict(), "config_source": cfg.source, "source": "mpajax.rig.virtual_log",
            "seed": int(seed), "latency": float(latency)}
    writer = RunLog(path, meta) if path is not None else None
    rows = []
    queue = deque()
    fault = False
    try:
        for k in range(n):
            tick = k * per
            while queue and queue[0][0] <= tick:
                at, cmd = queue.popleft()
                rig._advance(at)
                rig.fw.command(at / rate, cmd)
            rig._advance(tick)
            s = step.frame(k & 0xFFFF, rig.sensor_frame())
            fault = step.fault is not None
            row = s.row
            rows.append([float(row[c]) for c in COLUMNS])
            if writer is not None:
                writer.row(**row)
            queue.append((tick + lat, Command(*s.codes, k & 0xFFFF)))
            if fault:
                break
    finally:
        if writer is not None:
            writer.close({"reason": "fault" if fault else "completed", "fault": step.fault, **step.counters(),
                          "plant_resets": rig.plant.resets})
    if path is not None:
        return load_log(path)
    arr = np.asarray(rows, float)
    data = {c: arr[:, i] for i, c in enumerate(COLUMNS)}
    for c in INTEGER_MAX:
        data[c] = data[c].astype(np.int64)  # as load_log reads them
    return LoadedLog(meta, data, [], {"reason": "fault" if fault else "completed", "fault": step.fault,
                                      **step.counters()})
