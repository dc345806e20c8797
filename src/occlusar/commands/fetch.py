"""`occlusar fetch NAME`: download a published sample photo set into data/NAME/photos and say how to run it."""

from __future__ import annotations

from pathlib import Path

import click

from ..console import summary


@click.command("fetch")
@click.argument("name", type=click.Choice(["gravillon"]))
@click.option("--out", type=click.Path(path_type=Path), help="Photo folder (default: data/NAME/photos).")
@click.option("--url", help="Download from this URL instead (default: the published one, or $OCCLUSAR_GRAVILLON_URL).")
@click.option(
    "--zip",
    "zip_path",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Use a zip downloaded already (e.g. in a browser) instead of downloading.",
)
@click.option(
    "--timeout",
    type=click.FloatRange(1),
    default=60.0,
    show_default=True,
    help="Seconds without an answer before the download gives up.",
)
@click.option("--force", is_flag=True, help="Fetch again even when the photos are there.")
def command(name, out, url, zip_path, timeout, force):
    """Fetch sample NAME (gravillon: MicMac's 4-photo beginner set), check it, print the reconstruct command."""
    from ..data_fetch import fetch_dataset

    res = fetch_dataset(name, out, url=url, zip_path=zip_path, timeout_s=timeout, force=force)
    photos = _shown(res.photos_dir)
    summary(
        f"fetch {name}",
        [
            ("photos", f"{len(res.photos)} in {photos}" + (" (there already)" if res.already_present else "")),
            ("from", res.source),
            ("names", ", ".join(res.photos)),
        ],
    )
    click.echo(f"\nnext: occlusar reconstruct {photos} -w {name}_ws")


def _shown(p: Path) -> str:
    """The path relative to the working directory when it is inside it (what the user would type)."""
    try:
        return str(p.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(p)
