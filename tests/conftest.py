import importlib.util
from pathlib import Path

import jax
import pytest

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")

import mpajax  # noqa: E402,F401  (after the config, as a user script would)


@pytest.fixture
def experiment():
    """experiments/<name>.py loaded as a module (the scripts are not a package)."""

    def load(name: str):
        path = Path(__file__).resolve().parents[1] / "experiments" / f"{name}.py"
        spec = importlib.util.spec_from_file_location(f"experiment_{name}", path)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod

    return load


class RunStopped(Exception):
    """Raised by the ``stop_at_first_progress`` stream."""


class _StopAtFirstProgress:
    def write(self, s):
        if s.strip():
            raise RunStopped(s)

    def flush(self):
        pass


@pytest.fixture
def stop_at_first_progress():
    """(stream, exception): a progress stream that raises at the first line it is given. Long runs print
    progress after each finished (and saved) block, so this stops a run there, as a kill would."""
    return _StopAtFirstProgress(), RunStopped
