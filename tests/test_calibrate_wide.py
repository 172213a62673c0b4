"""The wide calibration search: its design stays in the physical box, and its best sets feed the map check."""

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
import calibrate_maps as CM  # noqa: E402
import calibrate_wide as CW  # noqa: E402
from calibrate import RANGES  # noqa: E402


def test_sobol_design_fills_the_box_in_the_right_scale():
    s = CW.sobol_sets(256, seed=3)
    for k, (lo, hi, log) in RANGES.items():
        v = s[k]
        assert v.shape == (256,) and np.all((v >= lo) & (v <= hi)), k
        u = (np.log(v / lo) / np.log(hi / lo)) if log else (v - lo) / (hi - lo)
        # a (scrambled) Sobol point set has exactly 256 / 8 points in each eighth of every axis
        assert np.bincount(np.minimum((u * 8).astype(int), 7), minlength=8).tolist() == [32] * 8, k
    again = CW.sobol_sets(512, seed=3)
    assert all(np.array_equal(again[k][:256], s[k]) for k in s)  # a prefix of a longer search: resumable
    assert not np.array_equal(CW.sobol_sets(256, seed=4)["A"], s["A"])


def test_best_wide_sets_go_by_rank(tmp_path):
    sets = CW.sobol_sets(4, seed=0)
    rows = [{"rank": r} for r in (2.0, 5.5, 1.0, 5.9)]
    np.savez(tmp_path / "wide.npz", **sets, rows_json=json.dumps(rows), config_json="{}")
    best = CM.wide_sets([tmp_path / "wide.npz"], 2)
    assert [b["source"] for b in best] == [f"{tmp_path.name}[3]", f"{tmp_path.name}[1]"]
    assert best[0]["A"] == sets["A"][3]
    lv = CW.leaves({k: v[:1] for k, v in sets.items()})
    assert lv["gamma"][0] < 0 and np.isclose(np.degrees(lv["braid_angle"][0]), sets["braid_deg"][0])
