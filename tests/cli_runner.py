"""`occlusar ARGS` run for a test: in this process (its exit code) or as a subprocess (code and output).

Test functions take the `cli` fixture (tests/conftest.py); module fixtures and helpers import these."""

from __future__ import annotations

import subprocess
import sys

from occlusar.cli import main


def run_cli(*args) -> int:
    """Exit code of `occlusar ARGS` run in this process (0 when it returns)."""
    try:
        main([str(a) for a in args])
    except SystemExit as e:
        return 0 if e.code is None else e.code
    return 0


def run_cli_process(*args, cwd=None, timeout: float = 120) -> subprocess.CompletedProcess:
    """`python -m occlusar ARGS` as a child process; returncode, stdout and stderr (text)."""
    return subprocess.run(
        [sys.executable, "-m", "occlusar", *map(str, args)], capture_output=True, text=True, cwd=cwd, timeout=timeout
    )


class Cli:
    """The `cli` fixture: cli(*args) -> exit code in this process; cli.process(*args) -> CompletedProcess."""

    def __call__(self, *args) -> int:
        return run_cli(*args)

    def process(self, *args, cwd=None, timeout: float = 120) -> subprocess.CompletedProcess:
        return run_cli_process(*args, cwd=cwd, timeout=timeout)
