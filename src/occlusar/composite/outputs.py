"""What a composite writes: its outputs claimed before any work (all the same way), and its recorded config.

Every output the options ask for (`outputs_of`: the video, masks, poses, tracking states, comparison video,
preview image) is claimed by `claim_outputs` before anything is read or written: `video_io.claim_output`
refuses a path that would replace what this command did not write. "Written by this command" is the
workspace's record of earlier runs of the stage (`written_before`), and for the preview image a marker in
the PNG itself (`composite.preview`), since a preview is no workspace stage.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import InputError
from ..video_io import claim_output, output_kind
from ..workspace import Workspace, config_dict
from .config import CompositeConfig

STAGE = "composite"
RGBD_STAGE = "rgbd_composite"

WHAT = {
    "output": "output",
    "masks_dir": "masks folder",
    "poses_out": "poses file",
    "compare": "comparison video",
    "states": "states file",
    "preview": "preview image",
    "moving_masks": "moving masks folder",
}
"""The name of each output in messages, by its CompositeConfig field."""
_KIND = {"masks_dir": "masks", "poses_out": "poses", "states": "states", "preview": "image", "moving_masks": "masks"}
"""`video_io.claim_output` kinds; output and compare: a video or a PNG folder, by name."""
STATES_HEADER = "frame,state,inliers,rms_px"
"""First line of a states CSV (`track.states.write_states`)."""

NOT_RECORDED = ("overwrite", "force", "workspace", "map_dir", "preview", "placement_requests")
"""Options left out of the recorded config: they change no output (or, for the placement requests, are
recorded as the placements they resolve to)."""


def outputs_of(cfg: CompositeConfig, preview: bool = False) -> dict[str, Path]:
    """{field: path} of the outputs cfg asks for: output, masks_dir, poses_out, compare, states; with
    `preview`, only the preview image (a preview run writes nothing else)."""
    if preview:
        return {"preview": Path(cfg.preview)}
    out = {"output": Path(cfg.output)}
    for k in ("masks_dir", "poses_out", "compare", "states", "moving_masks"):
        if getattr(cfg, k) is not None:
            out[k] = Path(getattr(cfg, k))
    return out


def claim_outputs(
    ws: Workspace,
    cfg: CompositeConfig,
    mesh_path: Path | None = None,
    stage: str = STAGE,
    preview: bool = False,
    written: set[Path] | None = None,
) -> None:
    """Refuse, before any work, outputs that would replace what this command did not write.

    See `video_io.claim_output`; the outputs that the last finished run of `stage` recorded in `ws` are
    this command's own and are replaced without --overwrite (a rerun with other options); `written`: more
    paths known to be this command's (the preview image's marker). A states file must also look like one.
    """
    inputs = (cfg.video, *cfg.virtual, cfg.poses_in, cfg.mesh, mesh_path)
    outs = outputs_of(cfg, preview)
    for key, path in outs.items():
        full = path.resolve()
        if full == ws.root or full in ws.root.parents:
            raise InputError(f"{WHAT[key]} {path} is the workspace (or holds it); give a new name")
    seen: dict[Path, str] = {}
    for key, path in outs.items():
        full = path.resolve()
        if full in seen:
            raise InputError(f"{WHAT[key]} and {WHAT[seen[full]]} are the same path {path}")
        seen[full] = key
    mine = written_before(ws, stage) | {Path(p).resolve() for p in (written or ())}
    for key, path in outs.items():
        claim_output(
            path,
            _KIND.get(key) or output_kind(path),
            WHAT[key],
            cfg.overwrite,
            inputs,
            written_before=path.resolve() in mine,
        )
        if key == "states" and path.is_file() and not _looks_like_states(path):
            raise InputError(f"{WHAT[key]} {path} is not a tracking states file; give a new name")


def _looks_like_states(path: Path) -> bool:
    try:
        with open(path, encoding="utf-8") as f:
            return f.readline().strip() in ("", STATES_HEADER)
    except (OSError, UnicodeDecodeError):
        return False


def written_before(ws: Workspace, stage: str) -> set[Path]:
    """The output paths that finished runs of `stage` in this workspace wrote (its record keeps the list)."""
    rec = ws.stage(stage)
    if rec is None or rec.status != "done":
        return set()
    paths = [p for p in rec.outputs.values() if isinstance(p, str)] + list(rec.stats.get("written", []))
    return {ws.path(p).resolve() for p in paths}


def written_list(ws: Workspace, stage: str, cfg: CompositeConfig, limit: int = 50) -> list[str]:
    """For the stage's stats: the outputs of this run and of earlier ones (most recent first, at most `limit`)."""
    now = [str(p.resolve()) for p in outputs_of(cfg).values()]
    old = [str(p) for p in written_before(ws, stage) if str(p) not in now]
    return (now + sorted(old))[:limit]


def recorded_outputs(cfg: CompositeConfig) -> dict[str, Path]:
    """The stage record's outputs: {field: absolute path} of what this run wrote."""
    return {k: p.resolve() for k, p in outputs_of(cfg).items()}


def stage_config(cfg: CompositeConfig, placements: list | None = None, tracker: bool = True) -> dict:
    """The recorded config: every option that changes an output (not `NOT_RECORDED`), the placements as
    resolved (`placements`, else cfg's), the tracker's options only when it runs (`tracker`), the states
    file only when asked for."""
    d = {k: v for k, v in config_dict(cfg).items() if k not in NOT_RECORDED}
    if placements is not None:
        d["placements"] = [config_dict(p) for p in placements]
    if not tracker:
        d.pop("tracker")
    if cfg.states is None:
        d.pop("states")
    return d
