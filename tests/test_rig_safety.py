"""The rig's safety rules on their own (mpajax.rig.sample): no set-point code above p_max for any config,
and the sequence, clock and sensor checks of the per-sample step, frame by frame. The same rules over a
real pseudo-terminal are in test_rig_faults.py."""

import math

import numpy as np
import pytest

import mpajax
from mpajax.rig.config import make_config
from mpajax.rig.protocol import FLAG_VENTED, Sensor
from mpajax.rig.sample import SampleStep, setpoint_code, vent_summary

CTRL = mpajax.preset("exp16")[0].controller


def _random_config(rng):
    """A valid config with a random DAC and regulator calibration and a random p_max."""
    return make_config({
        "safety": {"p_max": float(rng.uniform(0.001, 0.9))},
        "regulator": {"setpoint_mpa_per_volt": float(rng.choice([rng.uniform(0.01, 0.5), rng.uniform(0.5, 10)]))},
        "dac": {"volts_per_count": float(10 ** rng.uniform(-4, 0)),
                "max_code": int(rng.choice([int(rng.integers(1, 64)), int(rng.integers(64, 65536))]))},
    })


def test_no_setpoint_code_above_p_max_for_any_config_or_input():
    """A seeded sweep: 3000 random calibrations and limits, each with inputs around every interesting
    value (0, p_max, the codes next to it, full scale, huge, negative, non-finite)."""
    rng = np.random.default_rng(20261216)
    for _ in range(3000):
        cfg = _random_config(rng)
        p_max, top, c_max = cfg.p_max_pa, cfg["dac"]["max_code"], cfg.p_max_code
        q = cfg.pressure_for(1)
        assert 0 <= c_max <= top and cfg.pressure_for(c_max) <= p_max
        assert c_max == top or cfg.pressure_for(c_max + 1) > p_max  # the largest code at or below p_max
        ps = np.concatenate([[0.0, p_max, np.nextafter(p_max, np.inf), p_max + q / 2, 1e12, -1e3],
                             p_max + q * rng.uniform(-3, 3, 20), rng.uniform(0, 2 * p_max, 20)])
        for p in ps:
            code, why = setpoint_code(p, cfg)
            assert why is None and isinstance(code, int) and 0 <= code <= c_max
            assert cfg.pressure_for(code) <= p_max, (p, code, p_max)
            if 0 <= p <= cfg.pressure_for(c_max):  # within range: the nearest code (quantised, not clamped)
                assert abs(cfg.pressure_for(code) - p) <= q / 2 * (1 + 1e-9)
        for p in (math.nan, math.inf, -math.inf):
            assert setpoint_code(p, cfg)[0] == 0


def test_the_issue_13_limits_do_not_overshoot():
    """Issue 13: with p_max = 0.1 MPa the bridge commanded code 114 = 100,293 Pa; of 9,000 limits between
    0.001 and 0.9 MPa, 4,484 overshot. Now none does, and 0.1 MPa gives code 113."""
    cfg = make_config({"safety": {"p_max": 0.1}})
    assert cfg.p_max_code == 113 and setpoint_code(0.1e6, cfg)[0] == 113 and cfg.pressure_for(113) <= 0.1e6
    over = 0
    for p_max in np.linspace(0.001, 0.9, 9000):
        cfg = make_config({"safety": {"p_max": float(p_max)}})
        over += cfg.pressure_for(setpoint_code(cfg.p_max_pa * 1.5, cfg)[0]) > cfg.p_max_pa
        over += cfg.pressure_for(setpoint_code(cfg.p_max_pa, cfg)[0]) > cfg.p_max_pa
    assert over == 0


# -- the per-sample step, frame by frame ------------------------------------------------------------------

def _frame(k, t_us=None, lc=(2100, 2150), pot=2048, flags=0):
    return Sensor((10_000 * k if t_us is None else t_us) % 2**32, lc[0], lc[1], pot, 819, 819, flags=flags)


def _feed(step, frames):
    """(seq, Sensor) pairs through the step; returns the samples (None for a dropped frame)."""
    return [step.frame(seq, m) for seq, m in frames]


def _step(**over):
    return SampleStep(make_config(over), CTRL)


def test_a_duplicate_or_stale_frame_is_dropped_and_leaves_t_and_missed_unchanged():
    step = _step()
    frames = [(k, _frame(k)) for k in range(20)]
    frames.insert(10, frames[9])  # a bit-identical duplicate of seq 9
    frames.insert(15, (4, _frame(4)))  # an old frame (seq - 10)
    out = _feed(step, frames)
    assert out[10] is None and out[15] is None and step.duplicates == 1 and step.stale == 1
    rows = [s.row for s in out if s is not None]
    assert [r["seq"] for r in rows] == list(range(20)) and all(s.fault is None for s in out if s)
    assert [r["missed"] for r in rows] == [0] * 20  # not 65535, not 65526
    np.testing.assert_allclose([r["t"] for r in rows], np.arange(20) * 0.01)  # not 4295 s
    assert step.fault is None and step.missed == 0


def test_a_lost_frame_counts_as_missed_and_advances_t():
    step = _step()
    out = _feed(step, [(k, _frame(k)) for k in (0, 1, 2, 5, 6)])
    assert [s.row["missed"] for s in out] == [0, 0, 0, 2, 2] and out[3].row["dt"] == pytest.approx(0.03)
    assert step.fault is None


@pytest.mark.parametrize("name, frames, words", [
    ("frozen clock", [(k, _frame(k, t_us=240_000)) for k in range(5)], ["sensor clock did not advance"]),
    ("clock backwards", [(0, _frame(0)), (1, _frame(1)), (2, _frame(0))], ["did not advance", "backwards"]),
    ("clock in 1 us steps", [(k, _frame(k, t_us=k)) for k in range(12)], ["advanced", "frozen, slow or racing"]),
    ("clock racing 3x", [(k, _frame(3 * k)) for k in range(12)], ["3 x the 10 ms sample period"]),
    ("time jump", [(0, _frame(0)), (1, _frame(1)), (2, _frame(2, t_us=20_000 + 150_000))],
     ["160 ms apart by the firmware clock", "limit 100 ms"]),
    ("seq jump +30000", [(0, _frame(0)), (1, _frame(1)), (30_001, _frame(2))],
     ["seq jumped from 1 to 30001", "29999 frames missing", "max_seq_gap = 10"]),
    ("load cell at 0", [(0, _frame(0)), (1, _frame(1, lc=(0, 2100)))], ["load cell 1 reads 0 counts", "at the rail"]),
    ("load cell at full scale", [(0, _frame(0)), (1, _frame(1, lc=(2100, 4092)))], ["load cell 2 reads 4092"]),
    ("load cell beyond full scale", [(0, _frame(0)), (1, _frame(1, lc=(5000, 2100)))], ["beyond the ADC's full"]),
    ("pot at the rail", [(0, _frame(0)), (1, _frame(1, pot=4092))], ["potentiometer reads 4092 counts"]),
    ("pot at 0 on the first frame", [(0, _frame(0, pot=0))], ["potentiometer reads 0 counts"]),
    ("tension out of range", [(0, _frame(0)), (1, _frame(1, lc=(2048 + 1600, 2100)))],
     ["load cell 1 reads 957.7 N", "tension_max", "900"]),
    ("angle out of range", [(0, _frame(0)), (1, _frame(1, pot=2048 + 1100))], ["angle 1.561 rad outside"]),
    ("restart", [(0, _frame(0)), (1, _frame(1)), (1, _frame(2, flags=0x08))], ["firmware restarted"]),
])
def test_each_fault_latches_zero_and_freezes_the_counters(name, frames, words):
    step = _step()
    out = _feed(step, frames)
    faults = [s for s in out if s is not None and s.fault]
    assert len(faults) == 1, name
    s = faults[0]
    for w in words:
        assert w in s.fault, (name, s.fault)
    assert "\n" not in s.fault and s.codes == (0, 0) and s.row["fault"] and s.row["p1_cmd"] == s.row["p2_cmd"] == 0
    before = [x for x in out[:out.index(s)] if x is not None]
    if before and any(w in s.fault for w in ("clock", "seq", "restarted")):  # a lying frame moves neither t
        # nor missed (a frame with bad counts is a real frame: its time counts)
        assert (s.row["t"], s.row["missed"], s.row["dt"]) == (before[-1].row["t"], before[-1].row["missed"], 0.0)
    later = step.frame(frames[-1][0] + 1, _frame(len(frames) + 1))
    assert later.codes == (0, 0) and later.fault is None and step.fault == s.fault  # latched


def test_the_configured_bounds_move_the_faults():
    frames = [(0, _frame(0)), (1, _frame(1)), (30, _frame(30))]
    assert _feed(_step(timing={"max_seq_gap": 30, "sensor_timeout": 0.5}), frames)[-1].fault is None
    assert "28 frames missing" in _feed(_step(timing={"max_seq_gap": 27, "sensor_timeout": 0.5}), frames)[-1].fault
    lc = (2048 + 1600, 2100)
    assert _feed(_step(safety={"tension_max": 1000.0}), [(0, _frame(0, lc=lc))])[0].fault is None


def test_vents_are_counted_after_the_first_command_and_match_the_log_summary():
    cfg = make_config({"safety": {"max_vented_share": 0.1}})
    step = SampleStep(cfg, CTRL)
    vent = [1, 1, 0, 0, 1, 1, 1, 0, 0, 1] + [0] * 10  # boot (not a vent), then 2 vents of 3 and 1 samples
    out = _feed(step, [(k, _frame(k, flags=FLAG_VENTED * v | (0x08 if k == 0 else 0))) for k, v in enumerate(vent)])
    c = step.counters()
    assert (c["vented"], c["vent_events"], c["vented_share"]) == (4, 2, 0.2) and c["degraded"]
    assert "4 of 20 samples (20.0 %) vented" in c["degraded_why"] and "max_vented_share = 10 %" in c["degraded_why"]
    flags = [s.row["fw_flags"] for s in out]
    assert vent_summary(flags, cfg) == {k: c[k] for k in ("vented", "vent_events", "vented_share", "degraded",
                                                          "degraded_why")}
    assert not vent_summary(flags[:5] + [0] * 95, cfg)["degraded"]  # 2 of 100 is within 10 %
