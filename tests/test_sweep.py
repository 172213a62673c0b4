"""The sweep engine: a cell equals simulate, C5, labelled failures, the chunk store, two devices."""

import json
import os
import subprocess
import sys
import textwrap

import jax.numpy as jnp
import numpy as np
import pytest

import mpajax
from mpajax._dataset import load_sweep
from mpajax._modes import LOCKED_MODES, MODE_NAMES, MOTION_NAMES, classify_mode, classify_motion, motion_of_irregular
from mpajax._sweep import grid_cells, sweep, sweep_cells

PI = np.pi
OMEGA = np.array([-2 * PI, 0.2 * PI])
SIGMA = np.array([-0.075, 0.0, 0.05])
SHORT = {"t_final": 20.0, "window": (10.0, 20.0)}


def _circ(a, b):
    return np.abs(np.angle(np.exp(1j * (np.asarray(a) - np.asarray(b)))))


@pytest.fixture(scope="module")
def full():
    """Six cells with the paper's semantics: 80 s, window 70-80 s."""
    return sweep(OMEGA, SIGMA, [PI / 2], lanes=3)


def test_cell_equals_simulate(full):
    keys = ("phi_R", "amplitude", "swing", "posture", "speed1", "speed2", "n_peaks")
    for i, om in enumerate(OMEGA):
        for j, sg in enumerate(SIGMA):
            # array leaves: one compile for all cells (Python floats would be static, same numbers)
            p = mpajax.Params().replace(omega=jnp.asarray(om), sigma=jnp.asarray(sg), phi0=jnp.asarray(PI / 2))
            sol = mpajax.simulate(p, 80.0)
            assert sol.cause == mpajax.DIVERGENCE_CAUSES[full["divergence"][0, i, j]]  # the stored code's name
            assert int(sol.num_steps) == full["num_steps"][0, i, j]
            if sol.diverged:
                assert float(sol.t_end) == pytest.approx(full["t_end"][0, i, j], abs=1e-9)
                continue
            m = {k: float(v) for k, v in mpajax.window_metrics(sol.t, sol.y).items()}
            assert _circ(m["phi_bar"], full["phi_bar"][0, i, j]) < 1e-9
            for k in keys:
                assert m[k] == pytest.approx(full[k][0, i, j], abs=1e-9, rel=1e-9), (k, om, sg)


def test_paper_cells_and_labels(full):
    """A diverging cell is labelled with its cause, never a bare NaN; every cell gets a label."""
    names = list(full["mode_names"])
    assert full["mode"].dtype == np.int8 and np.all((full["mode"] >= 0) & (full["mode"] < len(names)))
    div = full["divergence"] != 0
    assert div.any(), "the grid was chosen to hold a diverging cell"
    assert all(names[c] == "diverged" for c in full["mode"][div])
    assert all(mpajax.DIVERGENCE_CAUSES[c] != "none" for c in full["divergence"][div])
    assert np.all(np.isfinite(full["t_end"]))


@pytest.mark.production_codegen
def test_phi0_zero_stays_synchronous():
    """C5 on the adaptive path: phi0 = 0 gives phi_bar = phi_mean = 0 and amplitude 0 in every cell (the phi = 0
    subspace is invariant), and the report's C5 judges it so under both measures."""
    from mpajax._claims import _c5

    r = sweep(np.linspace(-2 * PI, 2 * PI, 3), np.linspace(-0.2, 0.2, 3), [0.0], lanes=2, **SHORT)
    assert np.all(r["divergence"] == 0)
    assert np.all(_circ(r["phi_bar"], 0.0) == 0.0) and np.all(r["phi_mean"] == 0.0)
    assert np.all(r["amplitude"] == 0.0)
    assert _c5(r, "phi_mean")[0] and _c5(r, "phi_bar")[0]


def test_vmap_width_matches_on_regular_cells():
    """The vectorised path (vmap across cells) agrees with the scalar one on a periodic cell."""
    kw = dict(SHORT, lanes=2)
    a = sweep([0.2 * PI], [-0.075, -0.03], [PI / 2], vmap_width=1, **kw)
    b = sweep([0.2 * PI], [-0.075, -0.03], [PI / 2], vmap_width=2, **kw)
    assert np.max(_circ(a["phi_bar"], b["phi_bar"])) < 1e-6
    np.testing.assert_allclose(a["amplitude"], b["amplitude"], atol=1e-6)


def test_two_phase_error_bound():
    """The opt-in two-phase solve (0 -> window start saving nothing, then the window): same modes and
    the same metrics to 1e-6 on locked cells; a cell diverging before the window ends exactly where
    the one-phase solve does (the steps before the window start are the same)."""
    om, sg = np.array([-2 * PI, 0.2 * PI, PI]), np.array([-0.075, -0.03, 0.0, 0.05])
    kw = dict(SHORT, lanes=2)  # the lanes of the other SHORT sweeps: one compile of the one-phase path
    a = sweep(om, sg, [PI / 2], **kw)
    b = sweep(om, sg, [PI / 2], two_phase=True, **kw)
    assert json.loads(b["sweep_json"])["settings"]["two_phase"] is True
    np.testing.assert_array_equal(a["mode"], b["mode"])
    names = list(MODE_NAMES)
    locked = np.isin(a["mode"], [names.index(n) for n in (*LOCKED_MODES, "stopped")])
    assert locked.sum() >= 4
    assert np.max(_circ(a["phi_bar"], b["phi_bar"])[locked]) < 1e-6
    for k in ("phi_R", "amplitude", "swing", "posture", "speed1", "speed2", "alternation"):
        np.testing.assert_allclose(a[k][locked], b[k][locked], atol=1e-6, err_msg=k)
    early = (a["divergence"] != 0) & (a["t_end"] < SHORT["window"][0])
    np.testing.assert_array_equal(a["t_end"][early], b["t_end"][early])
    np.testing.assert_array_equal(a["divergence"], b["divergence"])


def test_extra_leaves_and_bad_leaf():
    cells, shape = grid_cells([0.2 * PI], [-0.075], [PI / 2], extra={"A": [[[0.05e6]]]})
    assert shape == (1, 1, 1) and cells["A"].shape == (1,)
    with pytest.raises(mpajax.ParameterError):
        sweep_cells({"omega": [1.0], "nonsense": [1.0]}, **SHORT)
    with pytest.raises(ValueError, match="broadcast"):
        grid_cells([1.0, 2.0], [0.0], [0.0], extra={"A": [1.0, 2.0, 3.0]})


def test_store_resume_identical(tmp_path):
    out = tmp_path / "s.npz"
    kw = dict(SHORT, lanes=2)
    om, sg = np.linspace(-PI, PI, 3), np.linspace(-0.2, 0.1, 3)
    ref = sweep(om, sg, [PI / 2], out=out, **kw)
    chunks = sorted((tmp_path / "s.chunks").glob("c*.npz"))
    assert len(chunks) == 5
    for f in chunks[1::2]:
        f.unlink()
    (tmp_path / "s.chunks" / "cgarbage.npz").write_bytes(b"torn")  # a partial write is ignored
    again = sweep(om, sg, [PI / 2], out=out, **kw)
    for k, v in ref.items():
        if isinstance(v, np.ndarray) and v.dtype.kind in "fbi":
            np.testing.assert_array_equal(v, again[k], err_msg=k)
    z = load_sweep(out)
    assert z["phi_bar"].shape == (1, 3, 3) and json.loads(z["params_json"])["tension_model"] == "linear"
    with pytest.raises(ValueError, match="different sweep"):
        sweep(om, sg, [PI / 2], out=out, **dict(kw, rtol=1e-7))
    (tmp_path / "s.chunks" / "manifest.json").unlink()  # lost: another grid is refused, not served old cells
    with pytest.raises(ValueError, match="no manifest.json .* different sweep .*grid.omega"):
        sweep(om + 0.1, sg, [PI / 2], out=out, **kw)


def test_process_split_merges_to_single_run(tmp_path, monkeypatch):
    """The store-level split of a multi-process sweep: two shares written into one store merge to the
    single-process arrays; the partial process returns None; the split needs a store."""
    om, sg = np.linspace(-PI, PI, 3), np.linspace(-0.2, 0.1, 2)
    kw = dict(SHORT, lanes=2)
    ref = sweep(om, sg, [PI / 2], **kw)
    out = tmp_path / "p.npz"
    assert sweep(om, sg, [PI / 2], out=out, process_index=1, process_count=2, **kw) is None
    assert not out.exists()
    got = sweep(om, sg, [PI / 2], out=out, process_index=0, process_count=2, **kw)
    for k, v in ref.items():
        if isinstance(v, np.ndarray) and v.dtype.kind in "fbi":
            np.testing.assert_array_equal(v, got[k], err_msg=k)
    np.testing.assert_array_equal(load_sweep(out)["phi_bar"], ref["phi_bar"])
    with pytest.raises(ValueError, match="needs a store"):
        sweep(om, sg, [PI / 2], process_index=0, process_count=2, **kw)
    with pytest.raises(ValueError, match="jobs needs a store"):
        sweep(om, sg, [PI / 2], jobs=2, **kw)
    with pytest.raises(ValueError, match="jobs starts its own processes"):
        sweep(om, sg, [PI / 2], out=out, jobs=2, process_index=0, process_count=2, **kw)
    import jax

    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    with pytest.raises(ValueError, match="jobs is for CPU hosts"):
        sweep(om, sg, [PI / 2], out=out, jobs=2, **kw)
    with pytest.raises(ValueError, match="process_index"):
        sweep(om, sg, [PI / 2], out=out, process_index=2, process_count=2, **kw)


def test_mode_rule_order():
    base = {"phi_bar": np.array([0.1, 1.6, 3.1, 3.1, 3.1, 3.1, 3.1]), "phi_R": np.array([1, 1, 1, 1, 0.5, 1, 1.0]),
            "amplitude": np.ones(7), "swing": np.ones(7), "peak_spread": np.zeros(7),
            "alternation": np.array([0, 0, 0, 0.5, 0, 0, 0]), "stopped": np.array([0, 0, 0, 0, 0, 1, 0], bool),
            "divergence": np.array([0, 0, 0, 0, 0, 0, 1]), "result": np.zeros(7)}
    got = [MODE_NAMES[c] for c in classify_mode(base)]
    assert got == ["in-phase", "quadrature", "anti-phase", "anti-phase-alternating", "irregular", "stopped", "diverged"]
    nan = dict(base, phi_bar=np.full(7, np.nan), divergence=np.zeros(7))
    assert all(MODE_NAMES[c] == "diverged" for c in classify_mode(nan))


def test_motion_rule_splits_irregular_only():
    """locked = the mode rule's locked labels; irregular cells split by their net phase slip and theta peaks."""
    n = 8
    base = {"phi_bar": np.full(n, 0.1), "phi_R": np.array([1, 0.2, 0.2, 0.2, 0.2, 1, 1, 0.9]),
            "amplitude": np.ones(n), "swing": np.ones(n), "peak_spread": np.array([0, 0, 0.3, 0, 0.3, 0, 0, 0.3]),
            "alternation": np.zeros(n), "stopped": np.array([0, 0, 0, 0, 0, 1, 0, 0], bool),
            "divergence": np.array([0, 0, 0, 0, 0, 0, 1, 0]), "result": np.zeros(n),
            # net slip over a 10 s window: 0.6 rad, 0.6 rad, 7 rad (> 2 pi), 7 rad with multiple peaks
            "speed1": np.array([1, 1.06, 1.06, 1.7, 1.7, 0, 0, 1.0]), "speed2": np.ones(n)}
    got = [MOTION_NAMES[c] for c in classify_motion(base, 10.0)]
    assert got == ["locked", "bounded", "multi-peak", "drifting", "drifting", "stopped", "diverged", "multi-peak"]
    # a longer window turns the same mean slip rate into a full turn
    assert MOTION_NAMES[classify_motion(base, 200.0)[1]] == "drifting"
    mode = classify_mode(base)
    locked = np.isin(mode, [MODE_NAMES.index(m) for m in LOCKED_MODES])
    assert np.array_equal(locked, classify_motion(base, 10.0) == MOTION_NAMES.index("locked"))
    assert motion_of_irregular(mode, classify_motion(base, 10.0)) == {"bounded": 1, "multi-peak": 2, "drifting": 2}
    with pytest.raises(ValueError, match="window length"):
        classify_motion(base, 0.0)


def test_public_labels_are_the_files(full):
    """The package's classifiers and name tables label a sweep as its file does: applied to the sweep's
    metrics they give its labels, and each labelling's names name its codes (the summary counts by them)."""
    window = 10.0  # the sweep's 70-80 s
    for key, got, names in (("mode", mpajax.classify_mode(full), mpajax.MODE_NAMES),
                            ("motion", mpajax.classify_motion(full, window), mpajax.MOTION_NAMES),
                            ("region", mpajax.classify_region(full), mpajax.REGION_NAMES)):
        np.testing.assert_array_equal(got, full[key], err_msg=key)
        assert [str(n) for n in full[f"{key}_names"]] == list(names), key
    counts = mpajax.label_counts(full)
    assert sum(counts["regions"].values()) == sum(counts["modes"].values()) == full["mode"].size
    assert counts["modes"] == {n: int((full["mode"] == c).sum()) for c, n in enumerate(mpajax.MODE_NAMES)
                               if (full["mode"] == c).any()}
    assert set(counts["regions"]) <= set(mpajax.REGION_NAMES) and set(counts["modes"]) <= set(mpajax.MODE_NAMES)


def test_motion_derived_for_files_written_before_it(full, tmp_path):
    from mpajax._sweep import save_sweep

    save_sweep(tmp_path / "old.npz", {k: v for k, v in full.items() if k not in ("motion", "motion_names")})
    old = load_sweep(tmp_path / "old.npz")
    np.testing.assert_array_equal(old["motion"], full["motion"])
    assert list(old["motion_names"]) == list(MOTION_NAMES)


def test_mode_names_of_older_files_read_as_todays(full, tmp_path):
    """A file of mpajax 0.1.0 names the mode rule's locked codes with the paper's numerals: it loads with
    today's names on the same codes, so its summary and the claims' circular column read it as a new file."""
    from mpajax._sweep import save_sweep

    legacy = np.array(["diverged", "stopped", "irregular", "I", "II", "IIIa", "IIIb"])
    save_sweep(tmp_path / "old.npz", {**full, "mode_names": legacy})
    old = load_sweep(tmp_path / "old.npz")
    assert list(old["mode_names"]) == list(MODE_NAMES) and old.categories["mode"] == list(MODE_NAMES)
    np.testing.assert_array_equal(old["mode"], full["mode"])
    assert mpajax.label_counts(old) == mpajax.label_counts(full)


def test_wide_phase_swing_is_bounded_not_drifting():
    """The C2 cell (omega 0.2 pi, sigma -0.170): phi_R ~ 0.2, so the mode rule says irregular, yet phi never
    slips a turn over 160 s and theta is period-1 (docs/labels.md, "Motion label"); the C1 cell is locked."""
    cells = {"omega": np.full(2, 0.2 * PI), "sigma": np.array([-0.170, -0.075]), "phi0": np.full(2, PI / 2)}
    m = sweep_cells(cells, t_final=230.0, window=(70.0, 230.0), method="rk4")  # the maps' integrator
    assert MODE_NAMES[classify_mode(m)[0]] == "irregular" and m["phi_R"][0] < 0.5
    assert abs(m["speed1"][0] - m["speed2"][0]) * 160.0 < PI  # not even half a turn in 160 s
    assert m["alternation"][0] > 0.2
    assert [MOTION_NAMES[c] for c in classify_motion(m, 160.0)] == ["bounded", "locked"]


def test_two_host_devices_identical(tmp_path):
    """One device vs two host devices (set before jax starts, so in a subprocess): identical arrays."""
    code = textwrap.dedent(f"""
        import numpy as np, jax
        import mpajax
        from mpajax._sweep import sweep
        assert len(jax.local_devices()) == 2
        r = sweep(np.linspace(-2*np.pi, 2*np.pi, 4), np.linspace(-0.2, 0.2, 3), [np.pi/2], lanes=2,
                  t_final=20.0, window=(10.0, 20.0))
        np.savez({str(tmp_path / 'two.npz')!r}, **{{k: v for k, v in r.items() if k.endswith('json') is False}})
    """)
    # the suite's own XLA flags kept (tests/conftest.py): the same code generator on both sides
    flags = " ".join([os.environ.get("XLA_FLAGS", ""), "--xla_force_host_platform_device_count=2"]).strip()
    env = dict(os.environ, XLA_FLAGS=flags, JAX_PLATFORMS="cpu")
    subprocess.run([sys.executable, "-c", code], check=True, env=env, timeout=120)
    one = sweep(np.linspace(-2 * PI, 2 * PI, 4), np.linspace(-0.2, 0.2, 3), [PI / 2], lanes=2, **SHORT)
    with np.load(tmp_path / "two.npz") as two:
        for k in ("phi_bar", "phi_R", "amplitude", "posture", "speed1", "speed2", "alternation", "num_steps",
                  "divergence", "mode"):
            np.testing.assert_array_equal(one[k], two[k], err_msg=k)
