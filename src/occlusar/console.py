"""Shared terminal helpers: progress bars over images and frames, and end-of-run summaries."""

from __future__ import annotations

import sys

import click
from tqdm import tqdm


def progress(iterable=None, total: int | None = None, desc: str = "", unit: str = "it", **kw):
    """A tqdm bar on stderr, hidden when stderr is not a terminal unless OCCLUSAR_PROGRESS=1."""
    import os

    disable = not (sys.stderr.isatty() or os.environ.get("OCCLUSAR_PROGRESS") == "1")
    return tqdm(
        iterable,
        total=total,
        desc=desc,
        unit=unit,
        disable=disable,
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
