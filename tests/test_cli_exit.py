"""A reader of stdout that goes away (`mpajax ... --json | head -c 300`): no traceback, no crash file, exit 141
(what a shell reports for a writer ended by SIGPIPE), for any subcommand."""

import os
import subprocess
import sys


def test_a_closed_stdout_is_a_quiet_exit_141(tmp_path):
    """A process whose stdout pipe is closed before it writes (under 1 s: no JAX is imported). Without the
    handling the write fails at the interpreter's exit ("Exception ignored ... BrokenPipeError", exit 120)."""
    p = subprocess.Popen([sys.executable, "-m", "mpajax.cli", "--version"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, env=os.environ | {"TMPDIR": str(tmp_path)})
    p.stdout.close()  # the reader is gone before the first byte
    err = p.stderr.read().decode()
    p.wait(timeout=120)
    assert p.returncode == 141 and err == "", err
    assert list(tmp_path.iterdir()) == []  # no crash file


def test_a_broken_pipe_inside_a_subcommand_is_not_an_internal_error(tmp_path, monkeypatch, capsys):
    """In this process: a write to a closed stdout that raises inside the command (as print_json's does) is
    exit 141, nothing on stderr, no crash file."""
    import tempfile

    from mpajax.cli import main

    class Gone:
        def write(self, text):
            raise BrokenPipeError(32, "Broken pipe")

        def flush(self):
            pass

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    monkeypatch.setattr(sys, "stdout", Gone())
    assert main(["--version"]) == 141
    assert capsys.readouterr().err == "" and list(tmp_path.iterdir()) == []
