"""The objects placed in the studio: each one `composite --at ... --yaw ... --scale ...` in the making.

An object is its OBJ, the scene point it stands on (the anchor, scene frame), the pixel or point that was
clicked (`at`), yaw about up, a uniform scale and the OBJ's conventions; its 4x4 comes from
`render.placement_file.place`, the same function of the same options that composite applies. Nothing here
touches the browser: the server maps clicks and gizmo drags onto these calls.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..render.placement import AtPixel, AtPoint, parse_at
from ..render.placement_file import PlacedObject, place
from ..render.virtual import load_virtual

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Model:
    """A loaded OBJ the studio can place: its path, bounds (2, 3) in OBJ coordinates and the trimesh.Scene."""

    path: Path
    bounds: np.ndarray
    scene: object

    @property
    def name(self) -> str:
        return self.path.stem


def load_model(path: Path) -> Model:
    """An OBJ for placing; InputError (one line, from render.virtual.load_virtual) when it is unusable."""

    vo = load_virtual(Path(path))
    return Model(Path(path).resolve(), np.asarray(vo.scene.bounds, np.float64), vo.scene)


def point_text(p) -> str:
    """x,y,z with every digit of each float (what --at x,y,z reads back to the same point)."""
    return ",".join(repr(float(v)) for v in np.asarray(p, np.float64).reshape(3))


@dataclass(frozen=True)
class Instance:
    """One placed object (immutable: every edit makes a new one)."""

    name: str
    model: Model
    point: tuple[float, float, float]
    at: str
    yaw_deg: float = 0.0
    scale: float = 1.0
    obj_up: str = "y"
    obj_units: str = "m"
    anchor: str = "base"

    def placed(self) -> PlacedObject:
        return place(
            self.name,
            self.model.path,
            self.point,
            self.at,
            self.yaw_deg,
            self.scale,
            self.obj_up,
            self.obj_units,
            self.anchor,
            self.model.bounds,
        )

    def matrix(self) -> np.ndarray:
        return self.placed().matrix()


class Placements:
    """The ordered objects of one studio session, by unique name."""

    def __init__(self):
        self.items: dict[str, Instance] = {}

    def _free_name(self, stem: str) -> str:
        if stem not in self.items:
            return stem
        i = 2
        while f"{stem}_{i}" in self.items:
            i += 1
        return f"{stem}_{i}"

    def add(self, model: Model, point, at: str, **conventions) -> Instance:
        inst = Instance(self._free_name(model.name), model, tuple(map(float, point)), at, **conventions)
        inst.placed()  # refuse bad conventions now, not at save time
        self.items[inst.name] = inst
        return inst

    def get(self, name: str) -> Instance:
        if name not in self.items:
            raise InputError(f"no placed object {name!r}")
        return self.items[name]

    def update(self, name: str, **changes) -> Instance:
        """The object with `changes` (point, at, yaw_deg, scale, obj_up, obj_units, anchor); a new point
        without a new `at` becomes `at` x,y,z."""
        old = self.get(name)
        if "point" in changes:
            changes["point"] = tuple(map(float, changes["point"]))
            changes.setdefault("at", point_text(changes["point"]))
        new = replace(old, **changes)
        new.placed()
        self.items[name] = new
        return new

    def duplicate(self, name: str, offset) -> Instance:
        old = self.get(name)
        point = np.asarray(old.point) + np.asarray(offset, np.float64)
        new = replace(old, name=self._free_name(old.model.name), point=tuple(point.tolist()), at=point_text(point))
        self.items[new.name] = new
        return new

    def remove(self, name: str) -> None:
        self.get(name)
        del self.items[name]

    def placed(self) -> list[PlacedObject]:
        return [i.placed() for i in self.items.values()]

    def load(self, objects: list[PlacedObject], models: dict[str, Model]) -> list[str]:
        """Replace the objects with those of a placement file (their OBJs among `models`, by path); returns
        one line per object that could not be restored."""
        self.items.clear()
        skipped = []
        for o in objects:
            model = models.get(str(Path(o.obj).resolve()))
            if model is None:
                skipped.append(f"{o.name}: {o.obj} is not among the studio's --virtual objects")
                continue
            M = o.matrix()
            at = parse_at(o.at)
            point = tuple(float(v) for v in (at.xyz if isinstance(at, AtPoint) else M[:3, 3]))
            inst = Instance(
                self._free_name(o.name), model, point, o.at, o.yaw_deg, o.scale, o.obj_up, o.obj_units, o.anchor
            )
            if isinstance(at, AtPixel):  # the anchor of a photo pixel: where the matrix puts the anchor
                inst = replace(inst, point=_anchor_of(inst, M))
            self.items[inst.name] = inst
        return skipped


def _anchor_of(inst: Instance, M: np.ndarray) -> tuple[float, float, float]:
    """The anchor point of `M` (4, 4): M maps the object's anchor (origin or base point) onto it."""
    at_origin = replace(inst, point=(0.0, 0.0, 0.0)).matrix()
    return tuple((M[:3, 3] - at_origin[:3, 3]).tolist())


def composite_command(video: str, workspace: Path, objects: list[PlacedObject], placement_file: Path) -> list[str]:
    """The `occlusar composite` command that draws the saved placement (argv, after `occlusar`)."""
    argv = ["composite", str(video), "-w", str(workspace)]
    for o in objects:
        argv += ["--virtual", o.obj]
    return argv + ["--placement", str(placement_file)]


def equivalent_options(objects: list[PlacedObject]) -> list[str]:
    """The same placement as composite options, object by object (--virtual OBJ --at ... --yaw ...)."""
    argv = []
    for o in objects:
        argv += ["--virtual", o.obj, *o.cli_options()]
    return argv
