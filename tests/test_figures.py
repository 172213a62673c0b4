"""Every figure the package draws, on small made-up data (no solve): drawn on Figure objects without pyplot and
without selecting a backend, in one notation (Unicode ω, σ, φ₀, θ; units in parentheses), with no internal names,
every text inside the figure and no two labels on top of each other; and the rules behind the figures that say
something (amplitude from 0, a note on a one-coloured panel, the whole-run phase as a band, legends that stay in
their own panel). Also: no module of the library selects a backend or imports pyplot."""

import ast
import json
import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import mpajax
from mpajax import _style as st
from mpajax._modes import AMP_REGION_NAMES, MODE_NAMES, MOTION_NAMES, REGION_NAMES

ROOT = Path(__file__).resolve().parents[1]
PI = np.pi

# ASCII notation where the figures write Unicode: "pi", "0.5pi", "phi0", "sigma", "omega", "theta", "\phi";
# and half-Unicode: "φ0" for φ₀, "φ_mean" for a name
ASCII = re.compile(r"(?<![A-Za-z\\])(pi|phi\d?|sigma|omega|theta)(?![A-Za-z])|\\(pi|phi|sigma|omega|theta)\b"
                   r"|[φσωθ](\d|_)")
# internal names: a result folder (fig6_n201), a file name, an array key (phi_mean, amp_region, ...)
INTERNAL = re.compile(r"_n\d+\b|\.(npz|png|csv|json)\b|\b[A-Za-z]\w*_\w+\b")


# -- the library selects no backend ----------------------------------------------------------------------------

def _main_guard(node) -> bool:
    """`if __name__ == "__main__":` at module level."""
    t = node.test if isinstance(node, ast.If) else None
    return (isinstance(t, ast.Compare) and isinstance(t.left, ast.Name) and t.left.id == "__name__"
            and any(isinstance(c, ast.Constant) and c.value == "__main__" for c in t.comparators))


def backend_uses(path: Path) -> list[str]:
    """Where a file selects a matplotlib backend or imports pyplot, outside its `__main__` block."""
    tree = ast.parse(path.read_text())
    skip = {id(n) for top in tree.body if _main_guard(top) for n in ast.walk(top)}
    name = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path.name
    found = []
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        where = f"{name}:{getattr(node, 'lineno', '?')}"
        if isinstance(node, ast.Import) and any(a.name in ("matplotlib.pyplot", "pylab") for a in node.names):
            found.append(f"{where} imports pyplot")
        if isinstance(node, ast.ImportFrom) and (node.module in ("matplotlib.pyplot", "pylab") or (
                node.module == "matplotlib" and any(a.name in ("pyplot", "use") for a in node.names))):
            found.append(f"{where} imports pyplot or matplotlib.use")
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr in (
                "use", "switch_backend") and isinstance(node.func.value, ast.Name) and node.func.value.id in (
                "matplotlib", "mpl", "plt"):
            found.append(f"{where} calls {node.func.value.id}.{node.func.attr}")
    return found


def test_library_selects_no_backend_and_imports_no_pyplot(tmp_path):
    """Only the command line (mpajax/cli) and a script's `__main__` block may choose a backend: a library
    function that called matplotlib.use("Agg") switched a notebook's inline backend off."""
    files = [p for p in sorted((ROOT / "mpajax").rglob("*.py")) if "cli" not in p.relative_to(ROOT).parts]
    files += sorted((ROOT / "experiments").glob("*.py"))
    found = [f for p in files for f in backend_uses(p)]
    assert not found, found
    # the check itself: it sees what the library used to do (a call and an import inside a function, a
    # module-level import), and spares a script's __main__ block
    probe = tmp_path / "probe.py"
    probe.write_text("import matplotlib.pyplot\ndef f():\n    import matplotlib\n    matplotlib.use('Agg')\n"
                     "    from matplotlib import pyplot as plt\n"
                     "if __name__ == '__main__':\n    matplotlib.use('Agg')\n")
    assert sorted(backend_uses(probe)) == ["probe.py:1 imports pyplot", "probe.py:4 calls matplotlib.use",
                                           "probe.py:5 imports pyplot or matplotlib.use"]


# -- small data ------------------------------------------------------------------------------------------------

def sweep_arrays(phi0=(PI / 2,), n=9) -> dict:
    """A made-up sweep file's arrays on an n x n grid: every array the figures read, a diverged cell, a stopped
    cell whose amplitude (its posture) is below 0, and a phi0 = 0 layer that is one value everywhere (as the
    real phi0 = 0 maps are)."""
    omega, sigma = np.linspace(-2 * PI, 2 * PI, n), np.linspace(-0.2, 0.2, n)
    O, S = np.meshgrid(omega, sigma, indexing="ij")
    shape = (len(phi0), n, n)
    rng = np.random.default_rng(0)

    def layers(f):
        return np.stack([f(p) for p in phi0])

    flat = [p == 0 for p in phi0]
    res = {"phi0": np.asarray(phi0, float), "omega": omega, "sigma": sigma,
           "phi_mean": layers(lambda p: np.zeros_like(O) if p == 0 else np.mod(0.4 * O + 25 * S + p, 2 * PI)),
           "phi_bar": layers(lambda p: np.zeros_like(O) if p == 0 else np.mod(0.3 * O + 20 * S + p, 2 * PI)),
           "phi_R": layers(lambda p: np.ones_like(O) if p == 0 else 0.5 + 0.5 * np.cos(3 * S / 0.2)),
           "amplitude": layers(lambda p: np.zeros_like(O) if p == 0 else 0.6 * np.abs(np.sin(O / 2 + 8 * S)))}
    res["diverged"] = np.zeros(shape, bool)
    for k, f in enumerate(flat):
        if not f:
            res["diverged"][k, 1, n - 2] = True
            res["amplitude"][k, 2, 2] = -0.16  # a stopped cell: its posture
    for key, names in (("mode", MODE_NAMES), ("motion", MOTION_NAMES), ("region", REGION_NAMES),
                       ("amp_region", AMP_REGION_NAMES)):
        codes = rng.integers(1, len(names), size=shape)
        codes[:, : n // 2, : n // 2] = 1  # a block, so a region gets a label written in
        res[key] = np.where(res["diverged"], 0, codes).astype(np.int8)
        res[f"{key}_names"] = np.array(names)
    return res


def sweep_file(tmp_path, name, phi0):
    path = tmp_path / f"{name}.npz"
    np.savez(path, **sweep_arrays(phi0))
    return path


def text_of(fig) -> list[str]:
    from matplotlib.text import Text

    return [t.get_text() for t in fig.findobj(Text) if t.get_visible() and t.get_text().strip()]


# -- layout: every text inside the figure, no two labels on top of each other ------------------------------------

def _in_view(axis, loc) -> bool:
    lo, hi = sorted(axis.get_view_interval())
    return lo - 1e-9 * max(hi - lo, 1e-300) <= loc <= hi + 1e-9 * max(hi - lo, 1e-300)


def layout_problems(fig, dpi=st.DPI) -> list[str]:
    """Draw ``fig`` at ``dpi`` (in memory) and list what a reader would trip over: a text (or anything) outside
    the figure, two tick labels of one axis touching, two labels of the frame (titles, axis and tick labels,
    legends) on top of each other. Texts written into a panel (notes, region names) may lie over its data."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.text import Text

    fig.set_dpi(dpi)
    FigureCanvasAgg(fig)
    fig.canvas.draw()
    r = fig.canvas.get_renderer()

    def shown(t):
        return t.get_visible() and t.get_text().strip() and (t.axes is None or t.axes.get_visible())

    groups, tick_ids = [], set()
    for ax in fig.get_axes():
        for axis in (ax.xaxis, ax.yaxis):
            group = []
            for tick in axis.get_major_ticks() + axis.get_minor_ticks():
                for lab in (tick.label1, tick.label2):
                    tick_ids.add(id(lab))
                    if ax.get_visible() and shown(lab) and _in_view(axis, tick.get_loc()):
                        group.append((lab.get_text(), lab.get_window_extent(r)))
            groups.append(group)
    in_panel = {id(t) for ax in fig.get_axes() for t in ax.texts}
    frame, drawn = [], [x for g in groups for x in g]
    for t in fig.findobj(Text):
        if id(t) in tick_ids or not shown(t):
            continue
        drawn.append((t.get_text(), t.get_window_extent(r)))
        if id(t) not in in_panel:
            frame.append(drawn[-1])
    W, H = fig.bbox.width, fig.bbox.height
    out = [f"outside the figure ({W:.0f} x {H:.0f} px): {s!r} at {tuple(round(v) for v in b.extents)}"
           for s, b in drawn if b.x0 < -0.5 or b.y0 < -0.5 or b.x1 > W + 0.5 or b.y1 > H + 0.5]
    tight = fig.get_tightbbox(r)
    if tight.x0 < -0.5 / dpi or tight.y0 < -0.5 / dpi or tight.x1 > fig.get_figwidth() + 0.5 / dpi or \
            tight.y1 > fig.get_figheight() + 0.5 / dpi:
        out.append(f"something drawn outside the figure: tight bbox {tight.extents} in")

    def touching(items):
        return [(a[0], b[0]) for i, a in enumerate(items) for b in items[i + 1:]
                if min(a[1].x1, b[1].x1) - max(a[1].x0, b[1].x0) > 0.5
                and min(a[1].y1, b[1].y1) - max(a[1].y0, b[1].y0) > 0.5]

    for g in groups:
        out += [f"tick labels collide: {p}" for p in touching(g)]
    out += [f"labels collide: {p}" for p in dict.fromkeys(touching(frame + [x for g in groups for x in g]))]
    return out


# -- every figure function, on small data -------------------------------------------------------------------------

@pytest.fixture
def no_pyplot(monkeypatch):
    """Selecting a backend or making a pyplot figure fails the test."""
    import matplotlib
    import matplotlib.pyplot as plt

    def refuse(*a, **k):
        raise AssertionError("library code selected a backend or used pyplot")

    for mod, name in ((matplotlib, "use"), (plt, "switch_backend"), (plt, "figure"), (plt, "subplots")):
        monkeypatch.setattr(mod, name, refuse)
    before = plt.get_fignums()
    yield
    assert plt.get_fignums() == before


def _timeseries(tmp_path, monkeypatch):
    from mpajax import plotting

    t = np.arange(0.0, 80.0, 0.01)
    swing = 3.0 * np.sin(2 * PI * t / 0.55)  # phi swinging over most of the circle every cycle (as fig7)
    c = mpajax.Params().controller
    args = (t, 0.5 * np.sin(2 * PI * t / 0.55), PI + swing, 8e4 * (1 + np.sin(t)), 8e4 * (1 - np.sin(t)))
    long = plotting.plot_timeseries(*args, tmp_path / "ts.png", title=st.run_title(c, name="fig7"))
    short = plotting.plot_timeseries(*(a[:300] for a in args), title=st.run_title(c))
    return [long, short]


def _maps(tmp_path, monkeypatch):
    from mpajax import plotting

    ds = mpajax.SweepData(sweep_arrays((0.0, PI)))
    return [plotting.plot_sweep(ds, var=v) for v in ("phi_mean", "amplitude", "region")]


def _fig6_fig10(tmp_path, monkeypatch):
    from mpajax.experiments import fig6, fig10

    return [fig6.plot(sweep_arrays()), *fig10.plot(sweep_arrays((0.0, PI)))]


def _stability(tmp_path, monkeypatch):
    from mpajax.experiments import stability

    n = 9
    omega, sigma = np.linspace(-2 * PI, 2 * PI, n), np.linspace(-0.2, 0.2, n)
    O, S = np.meshgrid(omega, sigma, indexing="ij")
    kind = (O * S < 0).astype(np.int32)
    rate = -0.5 + 10 * S * np.sign(O + 0.1)
    res = {"omega": omega, "sigma": sigma, "kind": kind, "stable": rate < 0, "rate": rate,
           "max_mu": np.where(kind == 1, np.exp(rate), np.nan)}
    res["category"] = 2 * (kind == 1) + ~res["stable"]
    layers = {}
    for name, phi0 in (("fig6", (PI / 2,)), ("fig10", (0.0, PI))):
        layers |= stability.compare(res, sweep_file(tmp_path, name, phi0))[1]
    return [stability.plot(res, layers)]


def _boundaries(tmp_path, monkeypatch):
    import mpajax._boundaries as bd
    from mpajax.experiments import boundaries

    sigma = np.linspace(-0.2, 0.2, 201)  # the full run's grid: its brackets are 0.002 wide
    roots = [{"kind": "floquet", "value": -0.075565, "start": [-0.076, -0.074], "slope": -0.6941,
              "slope_rel_err": 1.4e-10, "shift_tight": 1.9e-13},
             {"kind": "onset", "value": 0.003842, "start": [0.002, 0.004], "slope": -102.8,
              "slope_rel_err": 1.3e-13, "shift_tight": 0.0}]
    slopes = {r["kind"]: (r["slope"], r["value"]) for r in roots}
    monkeypatch.setattr(bd, "indicator_fn", lambda base, kind, **kw: (
        lambda x: (slopes[kind][0] * (x - slopes[kind][1]),)))  # no solve: a straight line through the root
    res = {"omega": 0.2 * PI, "sigma": sigma, "kind": (sigma < 0.0038).astype(int), "stable": sigma > -0.0756,
           "rate": np.where(sigma < -0.0756, 0.1, -0.01), "mode_names": np.array(MODE_NAMES), "probe_phi0": 0.05,
           "probe_mode": (np.arange(sigma.size) % len(MODE_NAMES)).astype(np.int8), "boundaries": roots}
    rows = boundaries.sweep_rows(res, [sweep_file(tmp_path, "fig6", (PI / 2,)), sweep_file(tmp_path, "fig10",
                                                                                             (0.0, PI))])
    return [boundaries.plot(res, rows)]


def _lyapunov(tmp_path, monkeypatch):
    from mpajax.experiments import lyapunov

    n = 9
    omega, sigma = np.linspace(-2 * PI, 2 * PI, n), np.linspace(-0.2, 0.2, n)
    O, S = np.meshgrid(omega, sigma, indexing="ij")
    lle = np.where(S > 0, -1.0, 0.005 * np.cos(O))
    lle[0, 0] = np.nan
    res = {"omega": omega, "sigma": sigma, "phi0": PI / 2, "lle": lle, "spread": np.abs(lle) * 1e-2 + 1e-5,
           "t_transient": 70.0, "t_total": 110.0}
    layer = lyapunov.load_layer(sweep_file(tmp_path, "fig6", (PI / 2,)), PI / 2, "region")
    return [lyapunov.plot(res, None, layer)]


def _continuation(tmp_path, monkeypatch):
    from mpajax.experiments import continuation

    parts = []
    for b, (lo, hi) in enumerate(((-0.07, -0.2), (-0.07, 0.0), (0.08, 0.2), (0.08, 0.02))):
        s = np.linspace(lo, hi, 30)
        parts.append((s, np.full(30, b), 0.3 + np.abs(s), 0.5 + 1 / (np.abs(s) + 0.05)))
    sig, br, amp, T = (np.concatenate(x) for x in zip(*parts, strict=True))
    fl = np.stack([0.99 + 0.02 * np.cos(40 * sig), 0.1 + 0 * sig, 0.01 + 0 * sig], -1).astype(complex)
    res = {"sigma": sig, "branch": br, "amplitude": amp, "T": T, "floquet": fl, "stable": np.abs(fl).max(1) < 1,
           "sweep_mode": np.full(sig.size, 5, np.int8), "omega": np.array(0.2 * PI),
           "sigma_range": np.array([-0.2, 0.2]),
           "point_sigma": np.array([-0.0635]), "point_type": np.array(["symmetry-breaking pitchfork"]),
           "point_tol": np.array([1e-11]), "point_T": np.array([1.17]), "point_branch": np.array([0]),
           "point_floquet": np.ones((1, 3), complex)}
    rows = continuation.sweep_rows([sweep_file(tmp_path, "fig10", (0.0, PI)), sweep_file(tmp_path, "fig6", (PI / 2,))],
                                   0.2 * PI)
    return [continuation.plot(res, None, rows)]


def _chaotic_band(tmp_path, monkeypatch, experiment=None):
    import importlib.util

    spec = importlib.util.spec_from_file_location("experiment_chaotic_band_fig",
                                                  ROOT / "experiments" / "chaotic_band.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    a = sweep_arrays()
    div = a["diverged"][0]
    res = {"omega": a["omega"], "sigma": a["sigma"], "phi_mean": a["phi_mean"][0], "diverged": div,
           "d_window": np.where(a["sigma"][None, :] < 0, 0.5, 1e-9) + 0 * a["omega"][:, None],
           "d_init": np.zeros(div.shape)}  # no cell moves under the perturbation: the panel's finding
    return [mod.plot(res, None, lle=np.full(div.shape, -0.01))]


def _rig_replay(tmp_path, monkeypatch):
    from mpajax.rig.replay import plot_replay

    t = np.arange(0.0, 70.0, 0.01)
    p = 7.5e4 * (1 + np.sin(0.8 * PI * t))
    data = {"t": t, "p1_cmd": p, "p2_cmd": p[::-1], "p1_meas": p, "p2_meas": p[::-1], "theta": 0.2 * np.sin(t),
            "phi1": 0.8 * PI * t + PI / 2, "phi2": 0.8 * PI * t}
    log = SimpleNamespace(data=data, meta={"preset": "exp16", "params": {"omega": 0.8 * PI, "sigma": -0.01,
                                                                            "A": 7.5e4, "phi0": PI / 2}})
    sol = SimpleNamespace(t=t, theta=0.21 * np.sin(t), phi=np.full(t.size, PI / 2),
                          signals=lambda: {"p1": p, "p2": p[::-1]})
    return [plot_replay(log, sol, tmp_path / "replay.png")]


def _fig8(tmp_path, monkeypatch):
    import mpajax._dynamics as dyn
    from mpajax import _reproduce

    t = np.arange(0.0, 80.0, 0.01)

    def series(name, out, t_final=None, **kw):
        from mpajax._presets import preset

        p = preset(name)[0]
        return {"t": t, "y": np.stack([np.sin(t), np.cos(t), 7 * t, 6 * t], -1), "params": p}

    monkeypatch.setattr(_reproduce, "timeseries", series)
    monkeypatch.setattr(dyn, "vector_field", lambda t0, y, p: np.stack([y[:, 1], -y[:, 0], 7 + y[:, 0],
                                                                        6 + y[:, 1]], -1))
    return [_reproduce.fig8_speeds(tmp_path)]


def _sim_to_real(tmp_path, monkeypatch):
    from mpajax.identify.report import plot_sim_to_real

    t = np.linspace(0, 60, 3001)
    tq = np.stack([np.linspace(a, a + 2, 201) for a in (40, 45, 50, 55)])
    W = 6
    one = {"pred_theta": np.sin(tq), "pred_phi": np.full(tq.shape, 3.0), "features": np.ones((W, 3)),
           "err_theta": np.full(4, 0.05), "err_phi": np.full(4, 0.1), "err_open_loop": np.full(4, 0.08)}
    res = {"series": {"t": t, "t_pred": tq, "theta": np.sin(t), "phi": np.full(t.size, 3.1), "before": one,
                      "after": one, "t_restart": tq[:, 0], "edges": np.linspace(40, 60, W + 1),
                      "features_meas": np.ones((W, 3))},
           "t_split": 40.0, "t_end": 60.0, "horizon": 2.0, "window": 20 / W,
           "summary": {n: {"pred_theta_rms": 0.05, "pred_phi_rms": 0.1, "pred_open_loop_theta_rms": 0.08}
                       for n in ("before", "after")},
           "controller": {"omega": 0.8 * PI, "sigma": -0.01, "A": 7.5e4}}
    return [plot_sim_to_real(res)]


FIGURES = {"timeseries": _timeseries, "maps": _maps, "fig6_fig10": _fig6_fig10, "stability": _stability,
           "boundaries": _boundaries, "lyapunov": _lyapunov, "continuation": _continuation,
           "chaotic_band": _chaotic_band, "rig_replay": _rig_replay, "fig8": _fig8, "sim_to_real": _sim_to_real}


@pytest.mark.parametrize("name", list(FIGURES))
def test_figure_notation_names_and_layout(name, tmp_path, monkeypatch, no_pyplot):
    from matplotlib.figure import Figure

    figs = FIGURES[name](tmp_path, monkeypatch)
    assert figs and all(isinstance(f, Figure) for f in figs)
    for fig in figs:
        texts = text_of(fig)
        assert texts, name
        ascii_ = [t for t in texts if ASCII.search(t)]
        assert not ascii_, f"{name}: ASCII notation (write ω, σ, φ₀, θ, π): {ascii_}"
        internal = [t for t in texts if INTERNAL.search(t)]
        assert not internal, f"{name}: internal names in the figure: {internal}"
        problems = layout_problems(fig)
        assert not problems, f"{name}: {problems}"


# -- what the figures say ------------------------------------------------------------------------------------------

def _maps_of(fig):
    """The map panels of a figure: the axes holding a QuadMesh that are not colour bars."""
    from matplotlib.collections import QuadMesh

    bars = {id(a) for a in fig.axes if a.get_label() == "<colorbar>"}
    return [a for a in fig.axes if id(a) not in bars and any(isinstance(c, QuadMesh) for c in a.collections)]


def test_amplitude_map_starts_at_zero_and_hatches_divergence(no_pyplot):
    """The paper keeps negative amplitudes for divergence: a stopped cell's negative value (its posture) is drawn
    as 0 (the colour bar extends below, saying so), diverged cells are masked out (grey) and hatched."""
    from matplotlib.collections import QuadMesh

    from mpajax import plotting

    a = sweep_arrays((PI / 2,))
    fig = plotting.plot_sweep(mpajax.SweepData(a), var="amplitude")
    (ax,) = _maps_of(fig)
    mesh = next(c for c in ax.collections if isinstance(c, QuadMesh))
    assert mesh.norm.vmin == 0.0 and mesh.norm.vmax >= np.nanmax(a["amplitude"])
    values = np.ma.masked_invalid(mesh.get_array()).reshape(a["amplitude"][0].shape)
    assert values.mask[1, -2] and not values.mask[2, 2]  # the diverged cell has no colour; the stopped one has
    assert mesh.colorbar.extend == "min"
    assert any(getattr(c, "get_hatch", lambda: None)() == "////" for c in ax.collections) or any(
        getattr(c, "hatches", None) == ["////"] for c in ax.collections)


def test_draw_map_keeps_its_legend_in_its_own_axes(no_pyplot):
    """On a user's row of panels the label legend (a colour bar, or with colorbar=False a legend inside the
    panel) never lies over the next panel."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from mpajax import plotting

    ds = mpajax.SweepData(sweep_arrays((PI / 2,)))
    for layout, colorbar in (("constrained", True), (None, True), ("constrained", False)):
        fig = Figure(figsize=(10, 4), layout=layout)
        left, right = fig.subplots(1, 2)
        plotting.draw_map(left, ds, "mode", colorbar=colorbar)
        plotting.draw_map(right, ds, "phi_mean", colorbar=colorbar)
        FigureCanvasAgg(fig).draw()
        r = fig.canvas.get_renderer()
        box = right.get_window_extent(r)
        legend = left.get_legend()
        if colorbar and layout:  # the labels on a colour bar the layout made room for
            assert legend is None
            bars = [a for a in fig.axes if a.get_label() == "<colorbar>"]
            assert len(bars) == 2  # one colour bar per panel
            assert not any(a.get_tightbbox(r).overlaps(box) for a in bars if a.get_position().x0 < 0.5)
        else:
            lb = legend.get_window_extent(r)
            inner = left.get_window_extent(r)
            assert inner.x0 <= lb.x0 and lb.x1 <= inner.x1 and inner.y0 <= lb.y0 and lb.y1 <= inner.y1
            assert not lb.overlaps(box)


def test_fig10_is_the_papers_two_panels_with_the_extras_beside(tmp_path, no_pyplot):
    """fig10.png holds the paper's two panels (phi0 = 0 and pi); the amplitude, locking and motion go to
    fig10_extras.png. The one-coloured phi0 = 0 panels say what their colour means."""
    from mpajax.experiments import fig10

    paper, extras = fig10.plot(sweep_arrays((0.0, PI)), tmp_path / "fig10.png")
    assert (tmp_path / "fig10.png").stat().st_size > 5_000 and (tmp_path / "fig10_extras.png").stat().st_size > 5_000
    assert len(_maps_of(paper)) == 2 and len(_maps_of(extras)) == 6
    a, b = _maps_of(paper)
    assert "φ₀ = 0" in a.get_title() and "φ₀ = π" in b.get_title()
    assert any("φ̄ = 0 in every cell" in t.get_text() and "never moves" in t.get_text() for t in a.texts)
    assert not any("every cell" in t.get_text() for t in b.texts)
    notes = [t.get_text() for ax in _maps_of(extras)[:2] for t in ax.texts]
    assert any("amplitude = 0 in every cell" in t for t in notes) and any("R = 1 in every cell" in t for t in notes)


def test_an_all_black_sensitivity_panel_says_it_is_the_finding(monkeypatch, no_pyplot):
    fig = _chaotic_band(None, monkeypatch)[0]
    panels = [a for a in fig.axes if a.get_label() != "<colorbar>"]
    assert any("no cell" in t.get_text() for t in panels[2].texts)  # (c): no cell moves
    assert not any("no cell" in t.get_text() for t in panels[1].texts)  # (b): some do


def test_whole_run_phase_is_a_band_not_a_sawtooth(no_pyplot):
    """Over a long run a phase that swings every cycle is drawn as the range it covers per second (one
    shaded band), not as thousands of strokes; where it is locked, its circular mean is drawn at its value."""
    from matplotlib.collections import PolyCollection
    from matplotlib.figure import Figure

    t = np.arange(0.0, 80.0, 0.01)
    fig = Figure()
    ax = fig.subplots()
    assert st.phase_band(ax, t, PI + 3.0 * np.sin(2 * PI * t / 0.55), color="k") == "band"
    bands = [c for c in ax.collections if isinstance(c, PolyCollection)]
    lo, hi = (np.concatenate([p.vertices[:, 1] for c in bands for p in c.get_paths()]).min(),
              np.concatenate([p.vertices[:, 1] for c in bands for p in c.get_paths()]).max())
    assert lo < PI - 2.9 and hi > PI + 2.9  # it covers the swing
    assert not ax.lines  # never locked: no mean drawn
    ax = fig.subplots()
    locked = PI + 0.05 * np.sin(2 * PI * t / 0.55)
    assert st.phase_band(ax, t, locked, color="k") == "band"
    (line,) = ax.lines
    y = line.get_ydata()
    assert np.nanmax(np.abs(y - PI)) < 0.01 and sum(len(line.get_xdata()) for line in ax.lines) < 200
    short = Figure().subplots()
    assert st.phase_band(short, t[:1000], locked[:1000], color="k") == "curve"  # 10 s: the curve itself


def test_pi_fraction_and_run_title():
    assert [st.pi_fraction(x) for x in (0, PI / 2, PI, -3 * PI / 4, 2 * PI, 0.1 * PI)] == [
        "0", "π/2", "π", "−3π/4", "2π", "0.1π"]
    assert [st.pi_multiple(x) for x in (0.2 * PI, PI, -2 * PI, 0)] == ["0.2π", "π", "−2π", "0"]
    c = mpajax.Params().replace(omega=0.2 * PI, sigma=-0.075, phi0=PI / 2).controller
    assert st.run_title(c) == "ω = 0.2π rad/s, σ = −0.075 rad/(s·N), φ₀ = π/2, A = 0.08 MPa"


# -- the notebooks' own figures --------------------------------------------------------------------------------------

def test_notebook_figure_text_uses_the_notation():
    """The strings the notebooks write into figures (titles, labels, legends) use the notation too."""
    import nbformat

    calls = {"set_title", "set_xlabel", "set_ylabel", "suptitle", "set", "plot", "legend", "colorbar", "text",
             "draw_map", "plot_timeseries"}
    keys = {"title", "xlabel", "ylabel", "label"}
    bad = []
    for path in sorted((ROOT / "notebooks").glob("*.ipynb")):
        for cell in nbformat.read(path, as_version=4).cells:
            if cell.cell_type != "code":
                continue
            src = "\n".join(line for line in cell.source.splitlines() if not line.lstrip().startswith("%"))
            for node in ast.walk(ast.parse(src)):
                if not (isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", None))
                        in calls):
                    continue
                args = list(node.args) if getattr(node.func, "attr", "") in ("set_title", "set_xlabel", "set_ylabel",
                                                                                "suptitle") else []
                args += [k.value for k in node.keywords if k.arg in keys]
                for a in args:
                    parts = [a] if isinstance(a, ast.Constant) else (a.values if isinstance(a, ast.JoinedStr) else [])
                    text = "".join(p.value for p in parts if isinstance(p, ast.Constant) and isinstance(p.value, str))
                    if ASCII.search(text) or INTERNAL.search(text):
                        bad.append(f"{path.name}: {text!r}")
    assert not bad, bad


def test_drawing_changes_no_array(tmp_path, no_pyplot):
    """Drawing changes no array: fig6.plot on a sweep leaves every array as it was."""
    from mpajax.experiments import fig6

    a = sweep_arrays()
    before = {k: np.array(v, copy=True) for k, v in a.items()}
    fig6.plot(a, tmp_path / "f.png")
    assert all(np.array_equal(before[k], a[k]) for k in before) and json.dumps(sorted(a)) == json.dumps(sorted(before))
