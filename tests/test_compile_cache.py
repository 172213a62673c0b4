"""The command line's persistent JAX compilation cache: on by default in the user's cache folder, off on request."""

import os
import subprocess
import sys

from mpajax.cli.main import COMPILE_CACHE_ENV, compile_cache_dir


def test_where_the_cache_goes(monkeypatch, tmp_path):
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    monkeypatch.delenv(COMPILE_CACHE_ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert compile_cache_dir() == str(tmp_path / "mpajax" / "jax")
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert compile_cache_dir() == str(tmp_path / "home" / ".cache" / "mpajax" / "jax")
    for off in ("0", "off", "false"):
        monkeypatch.setenv(COMPILE_CACHE_ENV, off)
        assert compile_cache_dir() is None
    monkeypatch.setenv(COMPILE_CACHE_ENV, str(tmp_path / "mine"))
    assert compile_cache_dir() == str(tmp_path / "mine")
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "jax-own"))  # the user's own choice wins
    assert compile_cache_dir() is None


def test_a_command_fills_the_cache_and_a_second_run_reads_it(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("JAX_COMPILATION_CACHE_DIR", COMPILE_CACHE_ENV,
                                                             "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS")}
    env["XDG_CACHE_HOME"] = str(tmp_path)
    # every program, however fast it compiles (the test code generator's are below the CLI's 0.1 s threshold)
    env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    cmd = [sys.executable, "-m", "mpajax.cli", "simulate", "--preset", "fig5", "--t-final", "0.2", "--json"]
    first = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert first.returncode == 0, first.stderr
    cache = tmp_path / "mpajax" / "jax"
    entries = set(os.listdir(cache))
    assert entries, "nothing cached"
    second = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert second.returncode == 0 and second.stdout == first.stdout
    assert set(os.listdir(cache)) == entries  # every program came from the cache: nothing new written
