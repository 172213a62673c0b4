"""The package's shape: what importing it costs, float64, the version."""

import subprocess
import sys


def _run(code: str, **env) -> str:
    import os

    e = os.environ | env
    e.pop("JAX_ENABLE_X64", None)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=e,
                          timeout=120).stdout.strip()


def test_cli_parser_imports_no_jax():
    # `mpajax --help` builds every subcommand's parser; JAX loads only when a subcommand runs
    code = ("import sys; from mpajax.cli.main import build_parser; build_parser(); "
            "print(sorted(m for m in sys.modules if m == 'jax' or m.startswith(('jax.', 'equinox', 'diffrax'))))")
    assert _run(code) == "[]"


def test_importing_mpajax_enables_float64_unless_asked_not_to():
    code = "import mpajax, jax.numpy as jnp; print(jnp.asarray(1.0).dtype)"
    assert _run(code) == "float64"
    assert _run("import jax, mpajax, jax.numpy as jnp; print(jnp.asarray(1.0).dtype)") == "float64"
    assert _run(code, MPAJAX_X64="0") == "float32"


def test_version_flag_matches_the_installed_metadata():
    from importlib import metadata

    import mpajax

    out = subprocess.run([sys.executable, "-m", "mpajax.cli", "--version"], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0
    assert out.stdout.strip() == f"mpajax {metadata.version('mpajax')}" == f"mpajax {mpajax.__version__}"
