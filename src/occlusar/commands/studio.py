"""`occlusar studio`: the workspace in a local web page: see the reconstruction, click to place, set the scale."""

from __future__ import annotations

from pathlib import Path

import click


@click.command("studio")
@click.option(
    "-w",
    "--workspace",
    type=click.Path(path_type=Path),
    help="Workspace to open [default: the one workspace under ./occlusar_ws/].",
)
@click.option(
    "--virtual",
    "virtual",
    multiple=True,
    type=click.Path(path_type=Path),
    help="OBJ to place (MTL/textures beside it); repeat for several. The objects of a placement saved "
    "earlier (WS/studio/placement.json) are loaded too.",
)
@click.option(
    "--video",
    type=click.Path(path_type=Path),
    help="The video to composite: named in the composite command shown; when an earlier composite of "
    "it wrote --poses, its tracked path is drawn and a frame slider composites its frames.",
)
@click.option(
    "--host",
    default="127.0.0.1",
    show_default=True,
    help="Address to listen on; anything but this machine's loopback lets others reach the studio.",
)
@click.option("--port", type=int, default=8080, show_default=True, help="Port to listen on (0: any free one).")
def command(workspace, virtual, video, host, port):
    """Open the workspace in a local web page (viser): the textured mesh, the photos' cameras, the floor grid;
    click a surface to stand an object there (as composite --at does), set the scale from two points and their
    distance, save the placement for `composite --placement`. Serves until Ctrl-C."""
    import logging
    import time

    from ..composite.inputs import only_workspace
    from ..studio.safety import check_port
    from ..studio.server import Studio, host_warning

    log = logging.getLogger("occlusar.studio")
    root = Path(workspace) if workspace is not None else only_workspace(Path.cwd() / "occlusar_ws")
    check_port(host, port)
    warning = host_warning(host)
    if warning:
        log.warning("warning: %s", warning)
    studio = Studio(root, [Path(v) for v in virtual], video, host, port)
    url = studio.start()
    for line in studio.restored:
        log.warning("%s", line)
    if studio.read_only:
        log.warning("read-only: the workspace is being written by %s", studio._writer)
    try:  # from the line on: a Ctrl-C the moment it is printed still stops the server cleanly
        click.echo(f"occlusar studio: {url}  (workspace {studio.ws.root}; Ctrl-C to stop)")
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        studio.stop()
    click.echo("studio stopped")
