"""Pre-flight limits (mpajax._limits) and the controller's meaningful ranges: refused with the estimate
and the flag that overrides it."""

import math

import pytest

from mpajax import ParameterError, Params
from mpajax._limits import LimitError, check_duration, check_sweep, check_trajectory
from mpajax._settings import Settings


def test_sweep_too_big_for_memory_names_estimate_and_flag():
    with pytest.raises(LimitError, match=r"sweep of 10,000,000,000 cells needs about 3.\d+e\+03 GiB.*--max-memory"):
        check_sweep(100000 * 100000, Settings())
    est = check_sweep(100, Settings(), max_memory_gb=1.0)
    assert est["bytes"] < 2**20 and est["seconds"] < 10
    with pytest.raises(LimitError, match="--max-memory 1e-06"):
        check_sweep(10_000, Settings(), max_memory_gb=1e-6)


def test_sweep_too_long_names_estimate_and_flag():
    with pytest.raises(LimitError, match=r"would take about \d+(\.\d+)? h .*--max-hours 12"):
        check_sweep(4000 * 4000, Settings(), max_memory_gb=100.0)
    check_sweep(4000 * 4000, Settings(), max_memory_gb=100.0, max_hours=100.0, workers=2)  # overridden
    check_sweep(4000 * 4000, Settings(method="rk4"), max_memory_gb=100.0, workers=2)  # the faster method fits
    check_sweep(4000 * 4000, Settings(), max_memory_gb=100.0, platform="gpu")  # no rate known off the CPU
    with pytest.raises(LimitError, match="--jobs N"):  # a longer duration costs more per cell
        check_sweep(400 * 400, Settings(t_final=8000.0), max_memory_gb=100.0)


def test_trajectory_limits():
    with pytest.raises(LimitError, match="trajectory of 1e\\+14 samples .* needs about .*--max-memory"):
        check_trajectory(Settings(t_final=1e12))
    assert check_trajectory(Settings()) < 2**24
    for bad in (math.nan, math.inf, -1.0, 0.0):
        with pytest.raises(LimitError, match="must be a finite number of seconds > 0"):
            check_duration("--t-final", bad)
    assert check_duration("--stall-after", 0.0, allow_zero=True) == 0.0


@pytest.mark.parametrize("key, value", [("omega", 1e300), ("omega", -2000.0), ("sigma", 1e3), ("phi0", 1e6)])
def test_meaningless_controller_values(key, value):
    with pytest.raises(ParameterError, match=f"Controller.{key} = .* out of range"):
        Params().replace(**{key: value})
