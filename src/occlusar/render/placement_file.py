"""The placement file: where each virtual object stands, as the studio saves it and `--placement` reads it.

Version 1 (JSON, written atomically)::

    {
      "format": "occlusar-placement",
      "version": 1,
      "units": "metres",                  # the scene frame's units when saved (or "reconstruction units")
      "objects": [                         # in the order of the --virtual options that go with it
        {"name": "stove",                  # a label; unique within the file
         "obj": "/abs/path/stove.obj",     # the OBJ file (its file name must match the --virtual given)
         "at": "1.2,0.4,0",                # --at: x,y,z in scene coordinates, or PHOTO:u,v
         "yaw_deg": 30.0, "scale": 1.0,    # --yaw, --scale
         "obj_up": "y", "obj_units": "m", "anchor": "base",   # --obj-up, --obj-units, --anchor
         "scene_from_object": [[...4x4...]]}                  # the resulting placement: what composite uses
      ]
    }

`scene_from_object` is `render.placement.scene_from_object(S(scale), at point, yaw, obj_up, obj_units,
bounds)`: the same matrix `composite --at X --yaw Y --scale S --obj-up U --obj-units N --anchor A` builds, so
the file and those options (`cli_options`) place an object identically. A file of another format or a
newer version is refused with one line.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..atomic import write_json
from ..errors import InputError
from .placement import OBJ_UNITS, OBJ_UP, parse_at, scene_from_object

FORMAT = "occlusar-placement"
VERSION = 1
ANCHORS = ("origin", "base")


@dataclass(frozen=True)
class PlacedObject:
    """One object of a placement file: the CLI's placement options and the 4x4 they give."""

    name: str
    obj: str
    at: str
    yaw_deg: float = 0.0
    scale: float = 1.0
    obj_up: str = "y"
    obj_units: str = "m"
    anchor: str = "origin"
    scene_from_object: tuple | None = None

    def matrix(self) -> np.ndarray:
        """scene_from_object (4, 4) float64."""
        return np.asarray(self.scene_from_object, dtype=np.float64)

    def cli_options(self) -> list[str]:
        """The composite options that place this object the same way (after its --virtual)."""
        return [
            "--at",
            self.at,
            "--yaw",
            _num(self.yaw_deg),
            "--scale",
            _num(self.scale),
            "--obj-up",
            self.obj_up,
            "--obj-units",
            self.obj_units,
            "--anchor",
            self.anchor,
        ]


def _num(v: float) -> str:
    return repr(float(v))  # shortest text that reads back as the same float


def place(
    name: str,
    obj: str | Path,
    anchor_point,
    at_text: str,
    yaw_deg: float = 0.0,
    scale: float = 1.0,
    obj_up: str = "y",
    obj_units: str = "m",
    anchor: str = "origin",
    bounds=None,
) -> PlacedObject:
    """A PlacedObject standing on `anchor_point` (3,), scene frame, with its matrix computed as composite does.

    bounds : (2, 3) the OBJ's bounding box (OBJ coordinates), needed with anchor "base".
    """
    if anchor not in ANCHORS:
        raise InputError(f"anchor must be one of {', '.join(ANCHORS)}, got {anchor!r}")
    if not (math.isfinite(scale) and scale > 0):
        raise InputError(f"scale must be a positive number, got {scale!r}")
    S = np.diag([scale, scale, scale, 1.0])
    M = scene_from_object(
        S,
        np.asarray(anchor_point, np.float64),
        float(yaw_deg),
        obj_up,
        obj_units,
        bounds=bounds if anchor == "base" else None,
    )
    return PlacedObject(
        name, str(obj), at_text, float(yaw_deg), float(scale), obj_up, obj_units, anchor, tuple(map(tuple, M.tolist()))
    )


def write_placement_file(path: str | Path, objects: list[PlacedObject], units: str) -> Path:
    """Write the objects to `path` (version 1, atomically); returns the path."""
    names = [o.name for o in objects]
    if len(set(names)) != len(names):
        raise InputError(f"placement file: object names must be unique, got {names}")
    data = {
        "format": FORMAT,
        "version": VERSION,
        "units": units,
        "objects": [
            {k: (list(map(list, v)) if k == "scene_from_object" else v) for k, v in asdict(o).items()} for o in objects
        ],
    }
    write_json(Path(path), data)
    return Path(path)


def is_placement_file(data) -> bool:
    """Whether parsed JSON `data` is a versioned placement file (not the older placement JSON)."""
    return isinstance(data, dict) and data.get("format") == FORMAT


def read_placement_file(path: str | Path) -> tuple[list[PlacedObject], str]:
    """(objects, units) of a placement file; InputError naming the file and the problem."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except OSError as e:
        raise InputError(f"cannot read placement file {path}: {e.strerror}") from e
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(f"placement file {path} is not JSON: {e}") from e
    return parse_placement_file(data, str(path))


def parse_placement_file(data, src: str) -> tuple[list[PlacedObject], str]:
    """(objects, units) from parsed JSON; InputError naming `src` on anything malformed."""
    if not is_placement_file(data):
        raise InputError(f'{src}: not an occlusar placement file (no "format": "{FORMAT}")')
    if data.get("version") != VERSION:
        raise InputError(
            f"{src}: placement file version {data.get('version')!r}; this occlusar reads version {VERSION}"
        )
    objs = data.get("objects")
    if not isinstance(objs, list):
        raise InputError(f'{src}: "objects" must be a list')
    out = [_object(o, f"{src} object {i}") for i, o in enumerate(objs)]
    return out, str(data.get("units", ""))


def _object(d, src: str) -> PlacedObject:
    if not isinstance(d, dict):
        raise InputError(f"{src}: expected a JSON object")
    unknown = set(d) - set(PlacedObject.__dataclass_fields__)
    if unknown:
        raise InputError(f"{src}: unknown keys {sorted(unknown)}")
    for k in ("name", "obj", "at", "scene_from_object"):
        if k not in d:
            raise InputError(f'{src}: missing "{k}"')
    try:
        M = np.asarray(d["scene_from_object"], dtype=np.float64)
    except (TypeError, ValueError, OverflowError):  # OverflowError: a JSON integer past float's range
        M = np.full(1, np.nan)
    if M.shape != (4, 4) or not np.all(np.isfinite(M)) or abs(np.linalg.det(M[:3, :3])) < 1e-15:
        raise InputError(f"{src}: scene_from_object must be an invertible 4x4 of numbers")
    o = PlacedObject(
        str(d["name"]),
        str(d["obj"]),
        str(d["at"]),
        _float(d.get("yaw_deg", 0.0), "yaw_deg", src),
        _float(d.get("scale", 1.0), "scale", src),
        str(d.get("obj_up", "y")),
        str(d.get("obj_units", "m")),
        str(d.get("anchor", "origin")),
        tuple(map(tuple, M.tolist())),
    )
    parse_at(o.at)
    if o.obj_up not in OBJ_UP or o.obj_units not in OBJ_UNITS or o.anchor not in ANCHORS or not o.scale > 0:
        raise InputError(
            f"{src}: obj_up must be one of {OBJ_UP}, obj_units one of {tuple(OBJ_UNITS)}, anchor one "
            f"of {ANCHORS}, scale positive"
        )
    return o


def _float(v, what: str, src: str) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError, OverflowError):
        x = float("nan")
    if isinstance(v, bool) or not math.isfinite(x):
        raise InputError(f"{src}: {what} must be a number, got {repr(v)[:40]}")
    return x


def matrices_for(objects: list[PlacedObject], virtual: list[Path], src: str) -> list[np.ndarray]:
    """The placement (4, 4) of each --virtual OBJ from the file's objects, matched in order by file name."""
    if len(objects) != len(virtual):
        raise InputError(
            f"{src} places {len(objects)} objects ({', '.join(Path(o.obj).name for o in objects)}) "
            f"but {len(virtual)} --virtual were given: give them in the file's order"
        )
    for i, (o, v) in enumerate(zip(objects, virtual)):
        if Path(o.obj).name != Path(v).name:
            raise InputError(
                f"{src}: object {i} is {Path(o.obj).name}, but --virtual {i + 1} is {Path(v).name} "
                "(give the --virtual objects in the file's order)"
            )
    return [o.matrix() for o in objects]
