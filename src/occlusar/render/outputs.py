"""What a composite reads and writes: its objects, its outputs claimed before any work, its recorded config."""

from __future__ import annotations

from pathlib import Path

from ..errors import InputError
from ..video_io import claim_output, output_kind
from ..workspace import Workspace, config_dict
from .config import CompositeConfig
from .virtual import Placement, VirtualObject, load_virtual

STAGE = "composite"


def load_objects(cfg: CompositeConfig) -> list[VirtualObject]:
    """The --virtual OBJs with their placements; InputError when none or the counts differ."""
    if not cfg.virtual:
        raise InputError("no virtual object: give at least one --virtual OBJ")
    placements = cfg.placements or [Placement()] * len(cfg.virtual)
    if len(placements) != len(cfg.virtual):
        raise InputError(f"{len(placements)} placements for {len(cfg.virtual)} --virtual objects")
    return [load_virtual(p, pl) for p, pl in zip(cfg.virtual, placements)]


def claim_outputs(ws: Workspace, cfg: CompositeConfig, mesh_path: Path | None = None,
                  stage: str = STAGE) -> None:
    """Refuse, before any work, outputs that would replace what this command did not write.

    See `video_io.claim_output`; the outputs that the last finished run of `stage` recorded in `ws` are
    this command's own and are replaced without --overwrite (a rerun with other options).
    """
    inputs = (cfg.video, *cfg.virtual, cfg.poses_in, cfg.mesh, mesh_path)
    outs = outputs_of(cfg)
    for key, path in outs.items():
        full = Path(path).resolve()
        if full == ws.root or full in ws.root.parents:
            raise InputError(f"{_WHAT[key]} {path} is the workspace (or holds it); give a new name")
    seen: dict[Path, str] = {}
    for key, path in outs.items():
        full = Path(path).resolve()
        if full in seen:
            raise InputError(f"{_WHAT[key]} and {_WHAT[seen[full]]} are the same path {path}")
        seen[full] = key
    for key, path in outs.items():
        claim_output(path, _KIND.get(key) or output_kind(path), _WHAT[key],
                     cfg.overwrite, inputs, written_before=Path(path).resolve() in written_before(ws, stage))


def written_before(ws: Workspace, stage: str) -> set[Path]:
    """The output paths that finished runs of `stage` in this workspace wrote (its record keeps the list)."""
    rec = ws.stage(stage)
    if rec is None or rec.status != "done":
        return set()
    paths = [p for p in rec.outputs.values() if isinstance(p, str)] + list(rec.stats.get("written", []))
    return {ws.path(p).resolve() for p in paths}


def written_list(ws: Workspace, stage: str, cfg: CompositeConfig, limit: int = 50) -> list[str]:
    """For the stage's stats: the outputs of this run and of earlier ones (most recent first, at most `limit`)."""
    now = [str(Path(p).resolve()) for p in outputs_of(cfg).values()]
    old = [str(p) for p in written_before(ws, stage) if str(p) not in now]
    return (now + sorted(old))[:limit]


def stage_config(cfg: CompositeConfig) -> dict:
    """The recorded config: every option but --overwrite, which changes no output."""
    return {k: v for k, v in config_dict(cfg).items() if k != "overwrite"}


_WHAT = {"output": "output", "masks_dir": "masks folder", "poses_out": "poses file", "compare": "comparison video"}
_KIND = {"masks_dir": "masks", "poses_out": "poses"}  # output and compare: a video or a PNG folder, by name


def outputs_of(cfg: CompositeConfig) -> dict:
    """{key: path} of the outputs cfg asks for (output, masks_dir, poses_out, compare)."""
    out = {"output": cfg.output}
    for k in ("masks_dir", "poses_out", "compare"):
        if getattr(cfg, k) is not None:
            out[k] = getattr(cfg, k)
    return out
