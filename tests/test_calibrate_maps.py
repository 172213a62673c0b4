"""Calibration at scale: one sweep batched over the unknowns equals a sweep per parameter set."""

import math
import sys
from pathlib import Path

import numpy as np

import mpajax as mp
from mpajax._sweep import sweep

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
import calibrate_maps as CM  # noqa: E402


def test_batched_over_unknowns_equals_one_sweep_per_set(tmp_path):
    sets = [CM.defaults_set(), {"braid_deg": 30.0, "A": 85.7e3, "gamma": 73.7, "wall": 0.99e-3, "C1": 624e3,
                                "C2": 14.1e3}]
    kw = {"t_final": 12.0, "window": (10.0, 12.0)}
    res = CM.run_maps(sets, 2, tmp_path / "store", progress=False, **kw)
    for k, s in enumerate(sets):
        p = mp.Params().replace(**CM.leaf_values(s))
        one = sweep(res["omega"], res["sigma"], res["phi0"], p, **kw)
        # Same cells in differently shaped batches: equal to rounding (as sweep vs simulate, 1e-9).
        # phi_bar is an angle in [0, 2 pi): a cell locked at 0 may read 6e-16 in one and 2 pi - 1e-15 in the
        # other, so it is compared by its distance on the circle.
        d = np.abs(np.angle(np.exp(1j * (res["phi_bar"][k] - one["phi_bar"]))))
        assert np.all(d <= 1e-9 + 1e-9 * np.abs(one["phi_bar"])), (k, d.max())  # assert_allclose's bound
        for key in ("amplitude", "speed1", "speed2"):
            np.testing.assert_allclose(res[key][k], one[key], rtol=1e-9, atol=1e-9, err_msg=f"set {k}, {key}")
        np.testing.assert_array_equal(res["mode"][k], one["mode"])
    assert res["mode"].shape == (2, 3, 2, 2)
    assert not np.array_equal(res["amplitude"][0], res["amplitude"][1])  # the sets really differ


def test_best_sets_are_distinct_and_ranked(tmp_path):
    import json

    claims = [{"C1": True, "C2": False, "C3": True, "C4": True}, {"C1": False, "C2": False, "C3": False, "C4": True},
              {"C1": True, "C2": False, "C3": True, "C4": True}]
    vals = {"braid_deg": [28.0, 25.0, 28.0], "A": [8e4, 5e4, 8e4], "gamma": [150.0, 50.0, 150.0],
            "wall": [2e-3, 1e-3, 2e-3], "C1": [3e5, 1e5, 3e5], "C2": [4.5e4, 1e4, 4.5e4]}
    np.savez(tmp_path / "cal.npz", **{k: np.array(v) for k, v in vals.items()}, claims_json=json.dumps(claims))
    best = CM.best_sets([tmp_path / "cal.npz"], 5)
    assert [b["source"] for b in best] == ["cal[0]", "cal[1]"]  # the duplicate cal[2] is dropped
    assert math.isclose(CM.leaf_values(best[0])["gamma"], -150.0)
