"""The `occlusar` command line: a click group whose commands live in `occlusar.commands.<name>`.

Each command module defines one click command named `command`; it builds a config, opens the
workspace, calls the stage's `run_*` function and prints a summary. Expected failures raise
`OcclusarError`, which reaches the user as one line on stderr and a non-zero exit code.
"""

from __future__ import annotations

import importlib
import logging
import pkgutil
import sys

import click

from . import __version__, commands
from .errors import OcclusarError

log = logging.getLogger("occlusar")


class _LazyGroup(click.Group):
    """Finds commands as modules of `occlusar.commands`, importing one only when it is used."""

    def list_commands(self, ctx):
        return sorted(m.name.replace("_", "-") for m in pkgutil.iter_modules(commands.__path__)
                      if not m.name.startswith("_"))

    def get_command(self, ctx, name):
        if name not in self.list_commands(ctx):
            return None
        mod = importlib.import_module(f"{commands.__name__}.{name.replace('-', '_')}")
        return mod.command


def _configure_logging(verbosity: int) -> None:
    level = {-1: logging.WARNING, 0: logging.INFO}.get(verbosity, logging.DEBUG)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s" if verbosity > 0
                                           else "%(message)s"))
    root = logging.getLogger("occlusar")
    root.handlers[:] = [handler]
    root.setLevel(level)
    logging.getLogger().setLevel(logging.WARNING)


@click.group(cls=_LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="occlusar")
@click.option("-v", "--verbose", count=True, help="More log output (-vv for debug).")
@click.option("-q", "--quiet", is_flag=True, help="Only warnings and errors.")
@click.pass_context
def cli(ctx: click.Context, verbose: int, quiet: bool) -> None:
    """occlusar: real scenes as invisible depth masks under virtual objects, on the CPU."""
    ctx.ensure_object(dict)
    ctx.obj["quiet"] = quiet
    _configure_logging(-1 if quiet else verbose)


def main(argv: list[str] | None = None) -> None:
    """Console entry point: runs the group, turning OcclusarError and Ctrl-C into one line + exit code."""
    try:
        cli.main(args=argv, prog_name="occlusar", standalone_mode=False)
    except OcclusarError as e:
        click.secho(f"error: {e}", fg="red", err=True)
        sys.exit(e.exit_code)
    except click.exceptions.Abort:
        click.secho("interrupted; finished stages are kept, rerun to resume", fg="yellow", err=True)
        sys.exit(130)
    except KeyboardInterrupt:
        click.secho("interrupted; finished stages are kept, rerun to resume", fg="yellow", err=True)
        sys.exit(130)
    except click.ClickException as e:
        e.show()
        sys.exit(e.exit_code)
    except click.exceptions.Exit as e:
        sys.exit(e.exit_code)


if __name__ == "__main__":
    main()
