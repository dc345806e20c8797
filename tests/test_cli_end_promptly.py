"""A command that asks for it (`cli.end_promptly`) ends the process without the interpreter's teardown when the
command line is the process's entry (`main()` without arguments), with its exit code and all its output; a
`main(argv)` call inside a process returns as before, and a failing command exits as before."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from occlusar import cli
from occlusar.errors import InputError

CHILD = textwrap.dedent(
    """
    import atexit, sys
    import click
    from occlusar import cli
    from occlusar.errors import InputError

    @click.command("probe")
    @click.option("--fail", is_flag=True)
    @click.option("--prompt/--no-prompt", default=True)
    def probe(fail, prompt):
        sys.stdout.write("x" * 200_000)  # no newline: still in the buffer when the command returns
        click.echo("done", err=True)
        if prompt:
            cli.end_promptly()
        if fail:
            raise InputError("probe failed")

    cli._LazyGroup.get_command = lambda self, ctx, name: cli._noting_params(probe) if name == "probe" else None
    mark = sys.argv[1]
    atexit.register(lambda: open(mark, "w").write("torn down"))
    sys.argv = ["occlusar", "probe", *sys.argv[2:]]
    cli.main()
    """
)


def _child(tmp_path, *args):
    mark = tmp_path / "teardown"
    p = subprocess.run([sys.executable, "-c", CHILD, str(mark), *args], capture_output=True, text=True, timeout=60)
    return p, mark.exists()


def test_process_entry_ends_promptly_with_all_output(tmp_path):
    p, torn_down = _child(tmp_path)
    assert p.returncode == 0, p.stderr
    assert p.stdout == "x" * 200_000
    assert p.stderr.strip() == "done"
    assert not torn_down  # os._exit: the interpreter's exit handlers did not run


def test_without_the_request_the_interpreter_exits_as_before(tmp_path):
    p, torn_down = _child(tmp_path, "--no-prompt")
    assert p.returncode == 0 and p.stdout == "x" * 200_000
    assert torn_down


def test_a_failing_command_exits_as_before(tmp_path):
    p, torn_down = _child(tmp_path, "--fail")
    assert p.returncode == InputError.exit_code
    assert p.stderr.strip().splitlines()[-1] == "error: probe failed"
    assert p.stdout == "x" * 200_000
    assert torn_down


def test_main_with_arguments_returns(monkeypatch):
    calls = []

    import click

    @click.command("probe")
    def probe():
        calls.append(1)
        cli.end_promptly()

    monkeypatch.setattr(cli._LazyGroup, "get_command", lambda self, ctx, name: probe if name == "probe" else None)
    cli.main(["probe"])  # inside this process: returns, the process goes on
    assert calls == [1]


@pytest.mark.parametrize("fails", [False, True])
def test_reconstruct_asks_to_end_promptly_only_when_it_succeeds(tmp_path, monkeypatch, fails):
    from occlusar.commands import reconstruct

    def fake(*args, **kwargs):
        if fails:
            raise InputError("no photos")

    monkeypatch.setattr(reconstruct, "_reconstruct", fake)
    (tmp_path / "photos").mkdir()
    if fails:
        with pytest.raises(SystemExit):
            cli.main(["reconstruct", str(tmp_path / "photos"), "-w", str(tmp_path / "ws")])
    else:
        cli.main(["reconstruct", str(tmp_path / "photos"), "-w", str(tmp_path / "ws")])
    assert cli._run["end_promptly"] is (not fails)
