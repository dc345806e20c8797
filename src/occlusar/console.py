"""Shared terminal helpers: progress bars over images and frames, and end-of-run summaries."""

from __future__ import annotations

import os
import sys

import click


class SilentBar:
    """What `progress` returns when the bar is hidden: the calls the pipeline makes on a tqdm bar, doing
    nothing. Importing tqdm (and the importlib.metadata it reads its version with) costs tens of CPU
    milliseconds before a command's first frame; a hidden bar needs neither."""

    def __init__(self, iterable=None):
        self._iterable = iterable

    def __iter__(self):
        return iter(self._iterable if self._iterable is not None else ())

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        return None

    def update(self, n: int = 1) -> None:
        return None

    def set_postfix(self, *args, **kwargs) -> None:
        return None

    def close(self) -> None:
        return None


def progress_shown() -> bool:
    """Whether bars are drawn: stderr is a terminal, or OCCLUSAR_PROGRESS=1 (the studio reads the bar)."""
    try:
        tty = sys.stderr.isatty()
    except (AttributeError, ValueError):  # no stderr, or a closed one: nowhere to draw a bar
        tty = False
    return tty or os.environ.get("OCCLUSAR_PROGRESS") == "1"


def progress(iterable=None, total: int | None = None, desc: str = "", unit: str = "it", **kw):
    """A tqdm bar on stderr when `progress_shown()`, else a `SilentBar` over the same iterable."""
    if not progress_shown():
        return SilentBar(iterable)
    from tqdm import tqdm

    return tqdm(
        iterable,
        total=total,
        desc=desc,
        unit=unit,
        leave=False,
        dynamic_ncols=True,
        file=sys.stderr,
        **kw,
    )


def summary(title: str, rows: list[tuple[str, object]]) -> None:
    """Print a titled two-column summary to stdout."""
    click.secho(title, bold=True)
    width = max((len(k) for k, _ in rows), default=0)
    for k, v in rows:
        click.echo(f"  {k:<{width}}  {v}")
