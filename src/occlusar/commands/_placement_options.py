"""Placement options shared by `composite` and `export` (--position/--rotation/--scale/--placement, then
--at/--yaw/--obj-up/--obj-units/--anchor), turned into one `Placement` per OBJ by the same code, so an exported
object stands where composite draws it."""

from __future__ import annotations

from ..errors import InputError


def placed_from_options(ws, cfg, at, yaw, obj_up, obj_units, anchor) -> list:
    """cfg.placements with --at/--yaw/--obj-up/--obj-units/--anchor composed on top (composite.placement)."""
    from ..composite.placement import resolve_placements

    reqs = placement_requests(len(cfg.virtual), at, yaw, obj_up, obj_units, anchor)
    return resolve_placements(ws, cfg.virtual, cfg.placements, reqs, cfg.mesh)


def placement_requests(n: int, at, yaw, obj_up, obj_units, anchor) -> list:
    """One composite.placement.PlacementRequest per OBJ from the --at/--yaw/--obj-up/--obj-units/--anchor
    options (each given once for all, or once per OBJ)."""
    from ..composite.placement import PlacementRequest
    from ..render.placement import parse_at

    return [
        PlacementRequest(parse_at(a) if a else None, y, u, un, an)
        for a, y, u, un, an in zip(
            per_object(at, n, "at"),
            per_object(yaw, n, "yaw"),
            per_object(obj_up, n, "obj-up"),
            per_object(obj_units, n, "obj-units"),
            per_object(anchor, n, "anchor"),
        )
    ]


def per_object(values: tuple, n: int, what: str) -> list:
    """A per-object option as one value per OBJ: none given, one for all, or exactly one each."""
    if not values:
        return [None] * n
    if len(values) == 1:
        return list(values) * n
    if len(values) != n:
        raise InputError(f"--{what} given {len(values)} times for {n} --virtual objects (give it once or per object)")
    return list(values)


def placements_from_options(virtual, position, rotation, scale, placement_json):
    """One Placement per OBJ: the JSON's (if any), then the command-line options on top."""
    from ..render.virtual import Placement, parse_triple

    n = len(virtual)
    base = _placement_base(placement_json, virtual) if placement_json else [None] * n
    out = []
    for b, p, r, s in zip(
        base, per_object(position, n, "position"), per_object(rotation, n, "rotation"), per_object(scale, n, "scale")
    ):
        if s is not None and not s > 0:
            raise InputError(f"--scale must be positive, got {s}")
        opt = Placement(
            parse_triple(p, "position") if p else (0.0, 0.0, 0.0),
            parse_triple(r, "rotation") if r else (0.0, 0.0, 0.0),
            1.0 if s is None else float(s),
        )
        if b is not None:  # world_from_object = M_options @ M_json
            opt = Placement(matrix=tuple(map(tuple, opt.world_from_object() @ b.world_from_object())))
        out.append(opt)
    return out


def _placement_base(path, virtual) -> list:
    """The placements of --placement FILE: a versioned placement file (the studio's, render.placement_file),
    or the older JSON of one placement or one per OBJ name."""
    import json
    from pathlib import Path

    from ..render.placement_file import is_placement_file, matrices_for, read_placement_file
    from ..render.virtual import Placement, read_placement_json

    try:
        versioned = is_placement_file(json.loads(Path(path).read_text()))
    except (OSError, ValueError):
        versioned = False  # read_placement_json names the problem
    if not versioned:
        return read_placement_json(path, virtual)
    objects, _ = read_placement_file(path)
    return [Placement(matrix=tuple(map(tuple, M))) for M in matrices_for(objects, virtual, str(path))]
