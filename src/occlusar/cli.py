"""The `occlusar` command line: a click group whose commands live in `occlusar.commands.<name>`.

Each command module defines one click command named `command`; it builds a config, opens the
workspace, calls the stage's `run_*` function and prints a summary. Every failure reaches the user as
one line on stderr and a non-zero exit code: `OcclusarError` (expected: bad input, a stage that cannot
produce its result) with its own message and code, an `OSError` (disk full, permissions) naming the path,
anything else as "unexpected <Type>" (exit 1, traceback with -v). "interrupted" (exit 130) is for Ctrl-C
only.
"""

from __future__ import annotations

import errno
import functools
import importlib
import logging
import os
import pkgutil
import re
import sys
import traceback
from pathlib import Path

import click

from . import __version__, commands
from .errors import OcclusarError

log = logging.getLogger("occlusar")

EXIT_UNEXPECTED = 1
EXIT_INTERRUPTED = 130

# Output-like parameters of the commands, named in a disk-full message when the OSError has no path.
_OUTPUT_PARAMS = ("output", "out", "workspace", "masks_dir", "poses_out", "poses_path", "compare")
_run: dict = {"verbose": 0, "params": {}, "end_promptly": False}
_NO_ARGS_IS_HELP = getattr(click.exceptions, "NoArgsIsHelpError", ())  # click >= 8.2


class _LazyGroup(click.Group):
    """Finds commands as modules of `occlusar.commands`, importing one only when it is used."""

    def list_commands(self, ctx):
        return sorted(
            m.name.replace("_", "-") for m in pkgutil.iter_modules(commands.__path__) if not m.name.startswith("_")
        )

    def get_command(self, ctx, name):
        if name not in self.list_commands(ctx):
            return None
        mod = importlib.import_module(f"{commands.__name__}.{name.replace('-', '_')}")
        return _noting_params(mod.command)


def _noting_params(cmd: click.Command) -> click.Command:
    """Wrap the command's callback once so that the error handler knows its parameters."""
    if cmd.callback is not None and not getattr(cmd.callback, "_notes_params", False):
        callback = cmd.callback

        @functools.wraps(callback)
        def noting(*args, **kwargs):
            _run["params"] = kwargs
            return callback(*args, **kwargs)

        noting._notes_params = True
        cmd.callback = noting
    return cmd


def _configure_logging(verbosity: int) -> None:
    level = {-1: logging.WARNING, 0: logging.INFO}.get(verbosity, logging.DEBUG)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s" if verbosity > 0 else "%(message)s"))
    root = logging.getLogger("occlusar")
    root.handlers[:] = [handler]
    root.setLevel(level)
    logging.getLogger().setLevel(logging.WARNING)


@click.group(cls=_LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="occlusar")
@click.option("-v", "--verbose", count=True, help="More log output (-vv for debug); tracebacks of unexpected errors.")
@click.option("-q", "--quiet", is_flag=True, help="Only warnings and errors.")
@click.pass_context
def cli(ctx: click.Context, verbose: int, quiet: bool) -> None:
    """occlusar: real scenes as invisible depth masks under virtual objects, on the CPU."""
    ctx.ensure_object(dict)
    ctx.obj["quiet"] = quiet
    _run["verbose"] = 0 if quiet else verbose
    _configure_logging(-1 if quiet else verbose)


def end_promptly() -> None:
    """Called by a command when everything it writes is written and closed, no thread or process of its own is
    left and nothing it needs runs at exit: when the command line is the process's own entry (`main()` without
    arguments: the console script, `python -m occlusar`), the process then ends with `os._exit` once the
    command returns, after flushing stdout, stderr and the log handlers, instead of tearing the interpreter down
    (freeing every module of OpenCV, pycolmap, Open3D, numba, SciPy: a few tenths of a CPU second after
    reconstruct's last stage). A `main(argv)` call inside a process (the tests) returns as before."""
    _run["end_promptly"] = True


def _exit_now(code: int) -> None:
    """Flush what the process wrote, then end it with `code` without the interpreter's teardown."""
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe or stream: nothing more can reach it
            pass
    os._exit(code)


def _fail(message: str, code: int, color: str = "red") -> None:
    click.secho(message, fg=color, err=True)
    sys.exit(code)


def _interrupted() -> None:
    _fail("interrupted; finished stages are kept, rerun to resume", EXIT_INTERRUPTED, "yellow")


def _os_error_line(e: OSError) -> str:
    """One line for an OSError: what went wrong and on which path (the command's outputs if it has none)."""
    what = e.strerror or str(e) or type(e).__name__
    if e.errno == errno.ENOSPC:
        what = "no space left on device"
    paths = [_final_name(p) for p in (e.filename, e.filename2) if p]
    if e.errno == errno.EEXIST and paths and Path(paths[0]).is_file():  # a folder was to be made there
        return f"error: {paths[0]} is a file, not a folder"
    if paths:
        return f"error: {what}: {' -> '.join(map(str, paths))}"
    outputs = [str(v) for k, v in _run["params"].items() if k in _OUTPUT_PARAMS and v]
    where = f" while writing {', '.join(outputs)}" if outputs else ""
    hint = "; free some space and rerun (finished stages are kept)" if e.errno == errno.ENOSPC else ""
    return f"error: {what}{where}{hint}"


def _final_name(path) -> str:
    """The output a temporary (atomic.tmp_sibling's `.tmp-<pid>-<hex>-NAME`) was written for; other paths as given."""
    p = Path(str(path))
    m = re.match(r"\.tmp-\d+-[0-9a-f]{8}-(.+)", p.name)
    return str(p.with_name(m.group(1))) if m else str(path)


def _flat(text: str) -> str:
    return " ".join(str(text).split())


def _unexpected_line(e: BaseException) -> str:
    text = _flat(str(e)) or "(no message)"
    return f"error: unexpected {type(e).__name__}: {text} (rerun with -v for the traceback)"


COMPLETE_VAR = "_OCCLUSAR_COMPLETE"
"""Click's shell completion variable: `eval "$(_OCCLUSAR_COMPLETE=bash_source occlusar)"` (or zsh_source,
fish_source) installs completion; the shell then runs occlusar with it set to bash_complete etc."""


def _shell_completion() -> None:
    """Answer a shell's completion request and exit, as click's own `main` would (main below runs the
    group through `make_context`, which does not look at the completion variable)."""
    instruction = os.environ.get(COMPLETE_VAR)
    if instruction:
        from click.shell_completion import shell_complete

        sys.exit(shell_complete(cli, {}, "occlusar", COMPLETE_VAR, instruction))


def main(argv: list[str] | None = None) -> None:
    """Console entry point: runs the group; every failure becomes one line on stderr and an exit code.

    Without `argv` (the process's entry) a command that asked for it (`end_promptly`) and succeeded ends the
    process at once."""
    args = sys.argv[1:] if argv is None else list(argv)
    _run.update(verbose=0, params={}, end_promptly=False)
    _shell_completion()
    try:
        # Not cli.main(): it turns KeyboardInterrupt and EOFError alike into click's Abort, so an
        # unexpected EOFError (a truncated file) would read as an interruption.
        with cli.make_context("occlusar", args) as ctx:
            cli.invoke(ctx)
        if argv is None and _run["end_promptly"]:
            _exit_now(0)
    except OcclusarError as e:
        _fail(f"error: {e}", e.exit_code)
    except KeyboardInterrupt:
        _interrupted()
    except click.exceptions.Exit as e:
        sys.exit(e.exit_code)
    except click.exceptions.Abort as e:  # raised by click prompts; Ctrl-C only when caused by one
        if isinstance(e.__cause__ or e.__context__, KeyboardInterrupt):
            _interrupted()
        _fail("error: aborted", EXIT_UNEXPECTED)
    except click.UsageError as e:  # click prints usage + a blank line + the error: keep it one line
        if isinstance(e, _NO_ARGS_IS_HELP):  # `occlusar` alone: the help, as click shows it
            e.show()
            sys.exit(e.exit_code)
        where = e.ctx.command_path if e.ctx is not None else "occlusar"
        _fail(f"error: {_flat(e.format_message())} (see `{where} --help`)", e.exit_code)
    except click.ClickException as e:
        _fail(f"error: {_flat(e.format_message())}", e.exit_code)
    except OSError as e:
        if e.errno == errno.EPIPE:  # stdout closed by the reader (`occlusar ... | head`): not an error
            sys.exit(EXIT_UNEXPECTED)
        if _run["verbose"] > 0:
            traceback.print_exc()
        _fail(_os_error_line(e), EXIT_UNEXPECTED)
    except Exception as e:  # noqa: BLE001 - the last resort: one line, the traceback on request
        if _run["verbose"] > 0:
            traceback.print_exc()
        _fail(_unexpected_line(e), EXIT_UNEXPECTED)


if __name__ == "__main__":
    main()
