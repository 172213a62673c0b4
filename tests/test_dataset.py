"""load_sweep as a labelled data set (dict access, xarray, pandas) and `mpajax plot` on sweep and simulate files."""

import math

import numpy as np
import pytest

import mpajax
from mpajax._plotcmd import PlotError, plot_file

PI = math.pi


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    """2 phi0 x 2 omega x 3 sigma cells over 6 s (window: the last 10 s, here the whole run): what
    ``mpajax.sweep`` returned and the file it wrote."""
    out = tmp_path_factory.mktemp("sweep") / "small.npz"
    res = mpajax.sweep([0.2 * PI, 1.0 * PI], [-0.1, 0.0, 0.05], [0.0, PI / 2], t_final=6.0, out=out)
    return res, out


@pytest.fixture(scope="module")
def sweep_file(swept):
    return swept[1]


def test_sweep_returns_what_load_sweep_opens(swept):
    res, out = swept
    ds = mpajax.load_sweep(out)
    assert isinstance(res, mpajax.SweepData) and res.path == out
    assert set(res) == set(ds) and res.shape == ds.shape == (2, 2, 3)
    for k in ds:
        np.testing.assert_array_equal(np.asarray(res[k]), np.asarray(ds[k]), err_msg=k)
    assert res.categories == ds.categories and res.params == ds.params and res.settings == ds.settings
    np.testing.assert_array_equal(res.labels("region"), ds.labels("region"))


def test_sweep_data_stays_a_mutable_mapping(swept, tmp_path):
    """Callers of the dict ``sweep`` used to return may add arrays; a grid-shaped one joins the labelled views."""
    ds = mpajax.load_sweep(swept[1])  # a fresh copy: the fixture's objects are shared between tests
    ds["speed_diff"] = ds["speed1"] - ds["speed2"]
    assert "speed_diff" in ds.data and ds.units["speed_diff"] == ""
    np.savez(tmp_path / "again.npz", **ds)
    assert "speed_diff" in mpajax.load_sweep(tmp_path / "again.npz")
    del ds["speed_diff"]
    assert "speed_diff" not in ds.data
    with pytest.raises(KeyError, match="sigma is a coordinate"):
        del ds["sigma"]
    with pytest.raises(ValueError, match="coordinate omega has 2 values"):
        ds["omega"] = np.zeros(5)


def test_load_sweep_keeps_dict_access_and_labels(sweep_file):
    ds = mpajax.load_sweep(sweep_file)
    raw = np.load(sweep_file)
    assert isinstance(ds, mpajax.SweepData)
    assert ds.shape == (2, 2, 3) and ds["mode"].shape == (2, 2, 3) and "motion" in ds
    np.testing.assert_array_equal(ds["phi_bar"], raw["phi_bar"])
    np.testing.assert_array_equal(ds.amplitude, raw["amplitude"])
    np.testing.assert_array_equal(ds.coords["sigma"], [-0.1, 0.0, 0.05])
    assert ds.categories["mode"] == list(mpajax.MODE_NAMES)
    assert ds.units["omega"] == "rad/s" and ds.units["amplitude"] == "rad"
    assert ds.params["sigma"] == pytest.approx(mpajax.Params().controller.sigma)
    assert ds.settings["t_final"] == 6.0
    # phi0 = 0 keeps phi = 0 (paper Sec. 3.4): every such cell is labelled I or stopped
    names = ds.labels("mode")
    assert set(names[0].ravel()) <= {"I", "stopped"}
    merged = ds | {"png": "x.png"}
    assert isinstance(merged, dict) and merged["png"] == "x.png" and "mode" in merged


def test_load_sweep_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such sweep file"):
        mpajax.load_sweep(tmp_path / "missing.npz")
    bad = tmp_path / "bad.npz"
    np.savez(bad, t=np.arange(3.0))
    with pytest.raises(ValueError, match="not a sweep file: no coordinate phi0, omega, sigma"):
        mpajax.load_sweep(bad)


def test_to_xarray_selects_and_plots(sweep_file):
    xr = pytest.importorskip("xarray", reason="xarray not installed (pip install 'mpajax[data]')")
    import matplotlib

    matplotlib.use("Agg")
    ds = mpajax.load_sweep(sweep_file)
    x = ds.to_xarray()
    assert isinstance(x, xr.Dataset)
    assert x.phi_bar.dims == ("phi0", "omega", "sigma")
    assert x.omega.attrs["units"] == "rad/s" and x.phi_bar.attrs["units"] == "rad"
    assert x["mode"].attrs["flag_meanings"].split() == list(mpajax.MODE_NAMES)
    layer = x.amplitude.sel(phi0=PI / 2 + 1e-9, method="nearest")
    np.testing.assert_array_equal(layer.values, ds["amplitude"][1])
    np.testing.assert_array_equal(x.phi_bar.sel(omega=PI, sigma=0.05).values, ds["phi_bar"][:, 1, 2])
    layer.plot()  # xarray's own 2-D plot of one layer
    matplotlib.pyplot.close("all")


def test_to_dataframe_one_row_per_cell(sweep_file):
    pytest.importorskip("pandas", reason="pandas not installed (pip install 'mpajax[data]')")
    ds = mpajax.load_sweep(sweep_file)
    df = ds.to_dataframe()
    assert len(df) == 12
    row = df[(df.phi0 == PI / 2) & (df.omega == PI) & (df.sigma == 0.05)].iloc[0]
    assert row["amplitude"] == ds["amplitude"][1, 1, 2]
    assert row["mode"] == mpajax.MODE_NAMES[ds["mode"][1, 1, 2]]


def test_plot_sweep_file(sweep_file, tmp_path):
    png = tmp_path / "map.png"
    plot_file(sweep_file, png, var="amplitude", phi0=PI / 2)
    assert png.stat().st_size > 5_000
    plot_file(sweep_file, tmp_path / "modes.png", var="mode")
    with pytest.raises(PlotError, match="--var 'nope' is not an array of this sweep: allowed .*amplitude"):
        plot_file(sweep_file, tmp_path / "x.png", var="nope")
    with pytest.raises(PlotError, match="--phi0 1 is not a layer of this sweep: allowed 0, π/2"):
        plot_file(sweep_file, tmp_path / "x.png", phi0=1.0)
    assert not (tmp_path / "x.png").exists()


def test_plot_simulate_file(tmp_path):
    from mpajax.cli import main

    run = tmp_path / "run.npz"
    assert main(["simulate", "--preset", "fig9", "--t-final", "3", "--out", str(run)]) == 0
    png = tmp_path / "run.png"
    plot_file(run, png)
    assert png.stat().st_size > 10_000
    with pytest.raises(PlotError, match="--var and --phi0 apply to sweep files"):
        plot_file(run, tmp_path / "y.png", var="phi_bar")
    with pytest.raises(PlotError, match="not a sweep or simulate file"):
        np.savez(tmp_path / "other.npz", a=np.zeros(2))
        plot_file(tmp_path / "other.npz", tmp_path / "z.png")


def test_mpajax_plot_command(sweep_file, tmp_path, capsys):
    """`mpajax plot` on a sweep and on a simulate file; bad input: one line, exit 2, no file."""
    from mpajax.cli import main

    png = tmp_path / "cli_map.png"
    assert main(["plot", str(sweep_file), "--var", "phi_bar", "--phi0", "pi/2", "--plot", str(png)]) == 0
    assert png.stat().st_size > 5_000 and f"wrote {png}" in capsys.readouterr().out
    run = tmp_path / "run.npz"
    assert main(["simulate", "--preset", "fig5", "--t-final", "2", "--out", str(run)]) == 0
    capsys.readouterr()
    assert main(["plot", str(run), "--out", str(tmp_path / "run.png")]) == 0  # the old spelling, for one release
    assert capsys.readouterr().err.strip() == ("mpajax: warning: plot --out FIG is deprecated and goes in the next "
                                               "release: use --plot FIG")
    assert (tmp_path / "run.png").stat().st_size > 10_000
    capsys.readouterr()
    for argv, needle in [([str(sweep_file), "--var", "nope"], "--var 'nope' is not an array of this sweep"),
                         ([str(sweep_file), "--phi0", "pi"], "--phi0 3.14159 is not a layer of this sweep"),
                         ([str(tmp_path / "none.npz")], "no such file")]:
        assert main(["plot", *argv, "--plot", str(tmp_path / "bad.png")]) == 2
        err = capsys.readouterr().err.strip()
        assert needle in err and len(err.splitlines()) == 1, err
    assert main(["plot", str(sweep_file), "--plot", str(tmp_path / "bad.txt")]) == 2
    assert "figure format" in capsys.readouterr().err
    assert not list(tmp_path.glob("bad*"))


def test_netcdf_holds_what_the_npz_holds(sweep_file, tmp_path):
    """A sweep written as netCDF (xarray's scipy engine: netCDF classic, no library beyond the data extra)
    reads back with every array, dtype (bool, int8, int16, int64 included), string array and JSON record of
    the .npz; other tools see the grid on named dims with units and CF flag attributes."""
    xr = pytest.importorskip("xarray")
    from mpajax._dataset import read_arrays, write_sweep

    a = read_arrays(sweep_file)
    nc = tmp_path / "small.nc"
    write_sweep(nc, a)
    b = read_arrays(nc)
    assert set(a) == set(b)
    for k in a:
        x, y = np.asarray(a[k]), np.asarray(b[k])
        assert x.dtype == y.dtype and x.shape == y.shape, k
        np.testing.assert_array_equal(x, y, err_msg=k)
    ds, ref = mpajax.load_sweep(nc), mpajax.load_sweep(sweep_file)
    assert ds.params == ref.params and ds.settings == ref.settings and ds.categories == ref.categories
    with xr.open_dataset(nc) as other:  # as another tool opens it, CF decoding on
        assert other["phi_mean"].dims == ("phi0", "omega", "sigma") and other["phi_mean"].attrs["units"] == "rad"
        assert other["mode"].attrs["flag_meanings"].split() == ref.categories["mode"]
    assert [p.name for p in tmp_path.iterdir()] == ["small.nc"]  # no temporary left


def test_mpajax_plot_reads_netcdf_and_refuses_corrupted_files(sweep_file, tmp_path, capsys):
    """`mpajax plot FILE.nc` draws as from the .npz; a truncated file, a byte flipped inside an array and a
    file of another format are each one line, exit 2, no figure."""
    pytest.importorskip("xarray")
    from mpajax._dataset import read_arrays, write_sweep
    from mpajax.cli import main

    nc = tmp_path / "s.nc"
    write_sweep(nc, read_arrays(sweep_file))
    assert main(["plot", str(nc), "--var", "mode", "--plot", str(tmp_path / "m.png")]) == 0
    raw = sweep_file.read_bytes()
    flipped = bytearray(raw)
    flipped[len(raw) // 2] ^= 0xFF  # inside an array's bytes: the zip's CRC check fails
    bad = {"cut.npz": raw[: len(raw) // 2], "flip.npz": bytes(flipped), "cut.nc": nc.read_bytes()[:600],
           "text.npz": b"not an archive"}
    capsys.readouterr()
    for name, data in bad.items():
        (tmp_path / name).write_bytes(data)
        assert main(["plot", str(tmp_path / name), "--plot", str(tmp_path / "bad.png")]) == 2, name
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"mpajax: error: {tmp_path / name}: not a readable"), err
    assert not (tmp_path / "bad.png").exists()
    with pytest.raises(ValueError, match="truncated or altered"):  # the library's load_sweep: the same one line
        mpajax.load_sweep(tmp_path / "cut.npz")


def test_mpajax_plot_dpi_and_title(sweep_file, tmp_path, capsys):
    """`--dpi` sets a raster figure's resolution and `--title` its title ('' for none, $...$ mathtext); bad
    values: one line, exit 2, no file."""
    import struct

    from mpajax._plotcmd import plot_sweep
    from mpajax.cli import main

    def pixels(path):
        return struct.unpack(">II", path.read_bytes()[16:24])  # the PNG header's width and height

    lo, hi = tmp_path / "lo.png", tmp_path / "hi.png"
    assert main(["plot", str(sweep_file), "--dpi", "60", "--plot", str(lo)]) == 0
    assert main(["plot", str(sweep_file), "--dpi", "180", "--title", r"my map, $\alpha$ = 1", "--plot", str(hi)]) == 0
    (w1, h1), (w2, h2) = pixels(lo), pixels(hi)
    assert abs(w2 - 3 * w1) <= 3 and abs(h2 - 3 * h1) <= 3, (w1, h1, w2, h2)
    ds = mpajax.load_sweep(sweep_file)
    assert plot_sweep(ds, title="my map").get_suptitle() == "my map"
    assert plot_sweep(ds, title="").get_suptitle() == ""
    assert sweep_file.name in plot_sweep(ds).get_suptitle()  # the default says which file it is
    capsys.readouterr()
    for argv, needle in [(["--dpi", "0"], "--dpi 0: allowed a number of dots per inch from 10 to 1200"),
                         (["--dpi", "1e5"], "--dpi 100000: allowed"), (["--dpi", "x"], "--dpi"),
                         (["--title", r"$\frac{1$"], "not valid mathtext"),
                         (["--title", "a\tb"], "without control characters")]:
        assert main(["plot", str(sweep_file), *argv, "--plot", str(tmp_path / "bad.png")]) == 2, argv
        err = capsys.readouterr().err.strip()
        assert needle in err and len(err.splitlines()) == 1, err
    assert not list(tmp_path.glob("bad*"))
