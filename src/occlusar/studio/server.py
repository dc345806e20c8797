"""The studio's web app on viser: the workspace's scene in the page, clicks and the gizmo turned into
placements, the known distance, the placement file and a server-side render of the composite.

viser serves its prebuilt three.js client from its wheel (no network) and talks to the page over one
websocket; every callback here runs on viser's threads, behind `_guarded`, so a failing request shows one
line in the page and in the log, and the server keeps running.
"""

from __future__ import annotations

import logging
import shlex
import threading
import time
from pathlib import Path

import numpy as np

from ..atomic import remove_stale_temporaries
from ..composite.config import CompositeConfig
from ..composite.frames import composite_one
from ..composite.occluder import load_occluder
from ..composite.placement import anchor_point, photo_view
from ..errors import InputError, OcclusarError
from ..pipeline.known_distance import apply_known_distance, from_scene_points
from ..render.placement import parse_at
from ..render.placement_file import read_placement_file, write_placement_file
from ..render.virtual import Placement, load_virtual
from ..workspace import Workspace
from . import scene as wsscene
from .objects import Instance, Model, Placements, composite_command, equivalent_options, load_model, point_text
from .picking import drop_point, photo_pixel, surface_point, view_focal_px
from .safety import SavedFile, is_local, workspace_file, writer_of
from .transport import limited_serving
from .watch import VideoFrames, run_occlusar, video_html

log = logging.getLogger(__name__)

PLACEMENT_NAME = "placement.json"
CLICK_MODES = ("place a new object", "move the selected object", "measure a distance")
WATCH_S = 2.0


def _quat_wxyz(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(np.asarray(R, np.float64)).as_quat()
    return np.array([w, x, y, z])


def _similarity_parts(M: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(s, wxyz, t) of a similarity (4, 4) = [s R | t]."""
    M = np.asarray(M, np.float64)
    s = float(np.cbrt(np.linalg.det(M[:3, :3])))
    return s, _quat_wxyz(M[:3, :3] / s), M[:3, 3].copy()


def _glb(scene) -> bytes:
    import io

    with io.BytesIO() as buf:
        scene.export(buf, file_type="glb")
        return buf.getvalue()


class Studio:
    """One studio session on one workspace. `start()` serves it; `stop()` ends it."""

    def __init__(
        self, workspace: Path, virtual: list[Path], video: Path | None = None, host: str = "127.0.0.1", port: int = 8080
    ):
        root = Path(workspace)
        if not wsscene.has_workspace(root):
            raise InputError(
                f"{root} is not an occlusar workspace (no manifest.json); run `occlusar reconstruct` first or pass -w"
            )
        self.ws = Workspace(root)
        self.video = Path(video) if video is not None else None
        self.host, self.port = host, int(port)
        self.mesh = wsscene.pick_mesh(self.ws)
        self.models: dict[str, Model] = {}
        for v in virtual:
            m = load_model(Path(v))
            self.models[str(m.path)] = m
        self.placements = Placements()
        self.selected: str | None = None
        self.measure: list[np.ndarray] = []
        self.looking_through: str | None = None
        self._frustum_click = 0.0
        self._writer: str | None = writer_of(self.ws.lock_path)
        self._busy = False
        self._placement_changed = False
        self._compositing = False
        self._stop = threading.Event()
        self._lock = threading.RLock()  # viser runs callbacks on a pool of threads: one request at a time
        self.server = None
        self.placement_path = workspace_file(self.ws.root, PLACEMENT_NAME)
        self.saved = SavedFile(self.placement_path)
        self.restored = self._restore()

    # ---- life ----------------------------------------------------------------------------------
    def start(self) -> str:
        """Serve the page; returns its URL."""
        import viser

        with limited_serving(lambda line: self._say(line, error=True)):
            self.server = viser.ViserServer(host=self.host, port=self.port, label="occlusar studio", verbose=False)
        self.server.scene.set_up_direction("+z")
        self._build_gui()
        self._load_scene()
        self.server.scene.on_click()(lambda ev: self._guarded("click", self._clicked, ev))
        threading.Thread(target=self._watch_lock, daemon=True, name="studio-lock-watch").start()
        return self.url

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.server.get_port()}"

    def stop(self) -> None:
        self._stop.set()
        if self.server is not None:
            self.server.stop()

    @property
    def read_only(self) -> bool:
        return self._writer is not None or self._busy

    def _guarded(self, what: str, fn, *args, locked: bool = True):
        """Run one request; a failure becomes one line in the page and the log, never a dead server.
        Requests run one at a time (`locked`): two pages clicking at once must not both take one free object
        name or save while the other edits; the long ones (set scale, composite) lock only their edits."""
        try:
            if not locked:
                return fn(*args)
            with self._lock:
                return fn(*args)
        except OcclusarError as e:
            self._say(f"{what}: {e}", error=True)
        except Exception as e:  # noqa: BLE001 - the server outlives any one request
            log.debug("studio %s failed", what, exc_info=True)  # the traceback with -vv
            self._say(f"{what} failed: unexpected {type(e).__name__}: {' '.join(str(e).split())}", error=True)
        return None

    def _say(self, text: str, error: bool = False) -> None:
        (log.warning if error else log.info)("%s", text)
        if self.server is not None:
            self.gui_status.content = ("**error:** " if error else "") + text

    # ---- restoring a saved placement ---------------------------------------------------------------
    def _restore(self) -> list[str]:
        """Objects of the workspace's saved placement file (their OBJs loaded too); lines on what failed."""

        if self.placement_path.parent.is_dir():
            remove_stale_temporaries(self.placement_path.parent)  # a studio killed mid-save left its temporary
        self.saved.mark_read()
        if not self.placement_path.is_file():
            return []
        try:
            objects, _ = read_placement_file(self.placement_path)
        except InputError as e:
            return [str(e)]
        lines = []
        for o in objects:
            key = str(Path(o.obj).resolve())
            if key not in self.models:
                try:
                    self.models[key] = load_model(Path(o.obj))
                except InputError as e:
                    lines.append(str(e))
        lines += self.placements.load(objects, self.models)
        return lines

    def load_saved(self) -> list[str]:
        """Replace the objects with those of the saved placement file (another studio may have saved it);
        returns the lines on objects that could not be restored."""
        if not self.placement_path.is_file():
            raise InputError(f"no saved placement yet ({self.placement_path})")
        for name in list(self.placements.items):
            self.server.scene.remove_by_name(f"/objects/{_node(name)}")
        self.selected = None
        lines = self._restore()
        self._placement_changed = False
        for name in self.placements.items:
            self._draw(name)
        self._draw_gizmo()
        self._sync_selected()
        self._refresh_write_controls()
        self._say(" ".join(lines) or f"loaded {len(self.placements.items)} objects from {self.placement_path}")
        return lines

    # ---- GUI ----------------------------------------------------------------------------------
    def _build_gui(self) -> None:
        gui = self.server.gui
        self.gui_banner = gui.add_markdown(self._banner_text())
        self.gui_status = gui.add_markdown(" ".join(self.restored) or "Click the mesh to place an object.")
        with gui.add_folder("Place"):
            names = sorted(m.name for m in self.models.values()) or ["(no --virtual objects)"]
            self.gui_model = gui.add_dropdown("Object", tuple(names))
            self.gui_mode = gui.add_dropdown("Click does", CLICK_MODES)
            self.gui_placed = gui.add_dropdown("Selected", tuple(self.placements.items) or ("(none)",))
            self.gui_up = gui.add_dropdown("OBJ up", ("y", "z"))
            self.gui_units = gui.add_dropdown("OBJ units", ("m", "cm", "mm"))
            self.gui_anchor = gui.add_dropdown("Stands on", ("base", "origin"))
            self.gui_yaw = gui.add_number("Yaw (deg)", 0.0, step=1.0)
            self.gui_scale = gui.add_number("Scale", 1.0, min=1e-6, step=0.01)
            self.gui_snap = gui.add_button("Snap to floor")
            self.gui_dup = gui.add_button("Duplicate")
            self.gui_remove = gui.add_button("Remove")
        with gui.add_folder("Scale"):
            self.gui_measure = gui.add_markdown("Pick *measure a distance*, click two points.")
            self.gui_distance = gui.add_number("Distance (m)", 1.0, min=1e-9, step=0.001)
            self.gui_set_scale = gui.add_button("Set scale")
        with gui.add_folder("Photos"):
            photos = tuple(p.name for p in self.photos) or ("(no photos)",)
            self.gui_photo = gui.add_dropdown("Photo", photos)
            self.gui_show_photos = gui.add_checkbox("Show the photos", True)
            self.gui_look = gui.add_button("Look through")
            self.gui_free = gui.add_button("Free view")
            self.gui_render = gui.add_button("Render composite")
        self._build_video_gui()
        with gui.add_folder("Save"):
            self.gui_save = gui.add_button("Save placement")
            self.gui_load = gui.add_button("Load saved")
            self.gui_command = gui.add_markdown(self._command_text())
        self._wire_gui()
        self._sync_selected()

    def _build_video_gui(self) -> None:
        """With --video and its poses from an earlier `composite --poses`: a frame slider and a render button."""

        self.frames = None
        if self.video is None:
            return
        poses = wsscene.video_poses(self.ws, self.video)
        with self.server.gui.add_folder("Video"):
            self.gui_composite = self.server.gui.add_button("Composite the video")
            self.gui_progress = self.server.gui.add_progress_bar(0.0)
            self.gui_result = self.server.gui.add_html("")
            self.gui_composite.on_click(lambda _: self._guarded("composite", self._start_composite))
            if poses is None:
                self.server.gui.add_markdown(
                    f"No poses for {self.video.name} yet: composite it once with "
                    "`--poses FILE` and the frames can be shown here."
                )
                return
            self.frames = VideoFrames(self.ws, self.video, poses)
            self.gui_frame = self.server.gui.add_slider("Frame", 0, max(self.frames.count - 1, 0), 1, 0)
            self.gui_render_frame = self.server.gui.add_button("Render frame")
            self.gui_render_frame.on_click(
                lambda _: self._guarded("render frame", self._render_frame, int(self.gui_frame.value))
            )

    def _wire_gui(self) -> None:
        g = self._guarded
        self.gui_placed.on_update(lambda _: g("select", self._select, self.gui_placed.value))
        for w in (self.gui_up, self.gui_units, self.gui_anchor, self.gui_yaw, self.gui_scale):
            w.on_update(lambda _: g("edit", self._edit_selected))
        self.gui_snap.on_click(lambda _: g("snap", self._snap))
        self.gui_dup.on_click(lambda _: g("duplicate", self._duplicate))
        self.gui_remove.on_click(lambda _: g("remove", self._remove))
        self.gui_set_scale.on_click(lambda _: g("set scale", self._set_scale))
        self.gui_look.on_click(lambda ev: g("look through", self._look_through, ev.client, self.gui_photo.value))
        self.gui_free.on_click(lambda ev: g("free view", self._free_view, ev.client))
        self.gui_render.on_click(lambda ev: g("render", self._render, self.gui_photo.value))
        self.gui_save.on_click(lambda _: g("save", self.save))
        self.gui_load.on_click(lambda _: g("load", self.load_saved))
        self.gui_show_photos.on_update(lambda _: g("photos", self._show_frustums, self.looking_through))

    def _banner_text(self) -> str:
        units = wsscene.scene_units(self.ws)
        head = f"**{self.ws.root.name}** · scene in {units}"
        if hasattr(self, "grid_step"):
            head += f" · floor grid (z = 0): cells of {self.grid_step:g} {'m' if units == 'metres' else 'units'}"
        if self._placement_changed:
            head += f"\n\n**{self.placement_path.name} was saved by another studio:** Load saved to see it."
        if self._writer is not None:
            return f"**Read-only:** the workspace is being written by {self._writer}.\n\n{head}"
        if self._busy:
            return f"**Read-only** while the scale is applied.\n\n{head}"
        return head

    def _command_text(self) -> str:
        placed = self.placements.placed()
        if not placed:
            return "Nothing placed yet."
        video = str(self.video) if self.video is not None else "VIDEO"
        cmd = "occlusar " + shlex.join(composite_command(video, self.ws.root, placed, self.placement_path))
        same = "occlusar " + shlex.join(["composite", video, "-w", str(self.ws.root)] + equivalent_options(placed))
        return f"Composite with the saved file:\n```\n{cmd}\n```\nor with the same options:\n```\n{same}\n```"

    def _refresh_write_controls(self) -> None:
        for w in (self.gui_save, self.gui_set_scale):
            w.disabled = self.read_only
        self.gui_banner.content = self._banner_text()

    def _watch_lock(self) -> None:
        """Every WATCH_S: who writes the workspace, and whether another studio saved the placement."""
        while not self._stop.wait(WATCH_S):
            writer = None if self._busy else writer_of(self.ws.lock_path)
            changed = self._guarded("watch", self.saved.changed)
            if writer != self._writer or bool(changed) != self._placement_changed:
                self._writer, self._placement_changed = writer, bool(changed)
                self._guarded("lock", self._refresh_write_controls)

    # ---- the scene ----------------------------------------------------------------------------
    def _load_scene(self) -> None:
        """(Re)draw mesh, grid, photos, path and objects from the workspace."""
        sc = self.server.scene
        shown, what = wsscene.browser_mesh(self.ws, self.mesh)
        self.mesh_text = what
        # no shadows: software WebGL (a machine without a GPU) would draw every frame twice for them
        self.mesh_handle = sc.add_mesh_trimesh("/mesh", shown, cast_shadow=False, receive_shadow=False)
        lo, hi = np.asarray(self.mesh.bounds, np.float64)
        core = np.percentile(np.asarray(self.mesh.vertices)[:, :2], [10, 90], axis=0)  # the scene, not stray parts
        extent = float(np.max(core[1] - core[0]))
        self.grid_step = wsscene.grid_step(extent)
        size = 2 * max(abs(lo[:2]).max(), abs(hi[:2]).max()) + 2 * self.grid_step
        sc.add_grid(
            "/floor",
            width=size,
            height=size,
            plane="xy",
            cell_size=self.grid_step,
            section_size=10 * self.grid_step,
            position=(0.0, 0.0, 0.0),
            shadow_opacity=0.0,
        )
        self.frustum_scale = self._frustum_size()
        self.frustums = {}
        for p in self.photos:
            s, wxyz, t = _similarity_parts(p.world_from_cam)
            h = sc.add_camera_frustum(
                f"/photos/{_node(p.name)}",
                fov=p.fov_y,
                aspect=p.aspect,
                scale=self.frustum_scale,
                image=p.thumbnail,
                wxyz=wxyz,
                position=t,
                color=(40, 110, 220),
                thickness=1.5,
                thickness_units="screen",
                cast_shadow=False,
                receive_shadow=False,
            )
            h.on_click(lambda ev, name=p.name: self._guarded("photo", self._frustum_clicked, ev.client, name))
            self.frustums[p.name] = h
        path = wsscene.tracked_path(self.ws, self.video)
        if path is not None:
            sc.add_spline_catmull_rom(
                "/video_path", path, color=(230, 120, 20), thickness=3.0, thickness_units="screen"
            )
        for name in list(self.placements.items):
            self._draw(name)
        self.gui_banner.content = self._banner_text()
        self._initial_view()

    def _frustum_size(self) -> float:
        """A twentieth of the median distance from the photos to the middle of the mesh."""
        target = np.median(np.asarray(self.mesh.vertices), axis=0)
        if not self.photos:
            return 0.05 * float(np.max(self.mesh.extents))
        return 0.05 * float(np.median([np.linalg.norm(p.world_from_cam[:3, 3] - target) for p in self.photos]))

    def _initial_view(self) -> None:
        """Start behind the photos, looking at the middle of the mesh (its median vertex: outliers aside)."""
        target = np.median(np.asarray(self.mesh.vertices), axis=0)
        if self.photos:
            centres = np.array([p.world_from_cam[:3, 3] for p in self.photos])
            c = centres.mean(0)
            eye = target + 1.6 * (c - target) + np.array([0.0, 0.0, 0.3]) * np.linalg.norm(c - target)
        else:
            eye = target + np.array([0.0, -1.0, 0.7]) * float(np.max(self.mesh.extents))
        cam = self.server.initial_camera
        cam.look_at = tuple(float(v) for v in target)
        cam.position = tuple(float(v) for v in eye)
        cam.up = (0.0, 0.0, 1.0)

    @property
    def photos(self) -> list:
        if not hasattr(self, "_photos"):
            self._photos = wsscene.read_photos(self.ws)
        return self._photos

    def _draw(self, name: str) -> None:
        inst = self.placements.get(name)
        s, wxyz, t = _similarity_parts(inst.matrix())
        if not hasattr(inst.model, "_glb"):
            object.__setattr__(inst.model, "_glb", _glb(inst.model.scene))
        h = self.server.scene.add_glb(
            f"/objects/{_node(name)}",
            inst.model._glb,
            scale=s,
            wxyz=wxyz,
            position=t,
            cast_shadow=False,
            receive_shadow=False,
        )
        h.on_click(lambda _ev, n=name: self._guarded("select", self._select, n))

    def _draw_gizmo(self) -> None:
        sc = self.server.scene
        if self.selected is None:
            if getattr(self, "gizmo", None) is not None:
                self.gizmo.remove()
                self.gizmo = None
            return
        inst = self.placements.get(self.selected)
        a = np.radians(inst.yaw_deg)
        wxyz = (float(np.cos(a / 2)), 0.0, 0.0, float(np.sin(a / 2)))
        size = max(0.5 * float(np.max(inst.model.bounds[1] - inst.model.bounds[0])) * inst.scale, 0.1 * self.grid_step)
        self.gizmo = sc.add_transform_controls(
            "/gizmo",
            scale=size,
            position=inst.point,
            wxyz=wxyz,
            rotation_limits=((0.0, 0.0), (0.0, 0.0), (-1000.0, 1000.0)),
            disable_sliders=True,
        )
        self.gizmo.on_update(lambda h: self._guarded("move", self._gizmo_moved, h))

    # ---- clicks ---------------------------------------------------------------------------------
    def _frustum_clicked(self, client, name: str) -> None:
        self._frustum_click = time.monotonic()
        self.gui_photo.value = name
        self._look_through(client, name)

    def _clicked(self, ev) -> None:
        if time.monotonic() - self._frustum_click < 0.5:
            return  # the click that picked a photo's frustum
        mode = self.gui_mode.value
        point, at = self.point_under(ev.client, ev.ray_origin, ev.ray_direction)
        if point is None:
            self._say("the click hit no surface of the scene mesh", error=True)
            return
        if mode == CLICK_MODES[2]:
            self.add_measure_point(point)
        elif mode == CLICK_MODES[1] and self.selected is not None:
            self.move(self.selected, point, at)
        else:
            self.place(self.gui_model.value, point, at)

    def point_under(self, client, origin, direction) -> tuple[np.ndarray | None, str]:
        """The scene point under a click and its --at text: through the photo's pixel when looking through
        one (composite's `anchor_point` on `PHOTO:u,v`), else the view's ray on the mesh (x,y,z)."""

        if self.looking_through is not None:
            p = next(p for p in self.photos if p.name == self.looking_through)
            uv = photo_pixel(p.camera, p.world_from_cam, origin, direction)
            log.debug(
                "click while looking through %s: ray from %s (photo centre %s), pixel %s",
                p.name,
                np.asarray(origin),
                p.world_from_cam[:3, 3],
                uv,
            )
            if uv is not None:
                view = photo_view(self.ws, p.name, "studio")
                at = f"{p.name}:{uv[0] / view.scale:.3f},{uv[1] / view.scale:.3f}"
                try:
                    return anchor_point(self.ws, parse_at(at), self.mesh), at
                except InputError:
                    return None, at
        cam = client.camera
        point = surface_point(self.mesh, origin, direction, view_focal_px(cam.fov, cam.image_height or 720))
        return point, (point_text(point) if point is not None else "")

    # ---- editing --------------------------------------------------------------------------------
    def _conventions(self) -> dict:
        return {"obj_up": self.gui_up.value, "obj_units": self.gui_units.value, "anchor": self.gui_anchor.value}

    def place(self, model_name: str, point, at: str) -> Instance:
        models = [m for m in self.models.values() if m.name == model_name]
        if not models:
            raise InputError("no object to place: start the studio with --virtual OBJ")
        inst = self.placements.add(
            models[0],
            point,
            at,
            yaw_deg=float(self.gui_yaw.value),
            scale=float(self.gui_scale.value),
            **self._conventions(),
        )
        self._draw(inst.name)
        self._select(inst.name)
        self._say(f"placed {inst.name} at {at}")
        return inst

    def move(self, name: str, point, at: str | None = None) -> Instance:
        changes = {"point": point} if at is None else {"point": point, "at": at}
        inst = self.placements.update(name, **changes)
        self._draw(name)
        self._after_edit(inst)
        return inst

    def _after_edit(self, inst: Instance) -> None:
        self.gui_command.content = self._command_text()
        self._say(f"{inst.name}: at {inst.at}, yaw {inst.yaw_deg:g} deg, scale {inst.scale:g}")

    def _select(self, name: str) -> None:
        if name not in self.placements.items:
            return
        self.selected = name
        self._sync_selected()
        self._draw_gizmo()

    def _sync_selected(self) -> None:
        names = tuple(self.placements.items) or ("(none)",)
        self.gui_placed.options = names
        if self.selected in self.placements.items:
            inst = self.placements.get(self.selected)
            self._syncing = True
            try:
                self.gui_placed.value = inst.name
                self.gui_yaw.value, self.gui_scale.value = inst.yaw_deg, inst.scale
                self.gui_up.value, self.gui_units.value, self.gui_anchor.value = (
                    inst.obj_up,
                    inst.obj_units,
                    inst.anchor,
                )
            finally:
                self._syncing = False
        self.gui_command.content = self._command_text()

    def _edit_selected(self) -> None:
        if getattr(self, "_syncing", False) or self.selected is None:
            return
        try:
            inst = self.placements.update(
                self.selected,
                yaw_deg=float(self.gui_yaw.value),
                scale=float(self.gui_scale.value),
                **self._conventions(),
            )
        except InputError:
            self._sync_selected()  # the controls back to the object's values: a bad one would fail the next click
            raise
        self._draw(inst.name)
        self._draw_gizmo()
        self._after_edit(inst)

    def _gizmo_moved(self, handle) -> None:
        if self.selected is None:
            return
        w, x, y, z = np.asarray(handle.wxyz, np.float64)
        yaw = float(np.degrees(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))))
        inst = self.placements.update(self.selected, point=np.asarray(handle.position, np.float64), yaw_deg=yaw)
        self._draw(inst.name)
        self._syncing = True
        try:
            self.gui_yaw.value = round(yaw, 6)
        finally:
            self._syncing = False
        self._after_edit(inst)

    def _need_selected(self) -> str:
        if self.selected is None:
            raise InputError("select a placed object first")
        return self.selected

    def _snap(self) -> None:
        name = self._need_selected()
        inst = self.placements.get(name)
        below = drop_point(self.mesh, inst.point)
        point = below if below is not None else np.array([inst.point[0], inst.point[1], 0.0])
        self.move(name, point)
        self._draw_gizmo()

    def _duplicate(self) -> None:
        inst = self.placements.get(self._need_selected())
        width = float(np.max(inst.model.bounds[1] - inst.model.bounds[0])) * inst.scale
        new = self.placements.duplicate(inst.name, (1.2 * width, 0.0, 0.0))
        self._draw(new.name)
        self._select(new.name)
        self._after_edit(new)

    def _remove(self) -> None:
        name = self._need_selected()
        self.placements.remove(name)
        self.server.scene.remove_by_name(f"/objects/{_node(name)}")
        self.selected = None
        self._draw_gizmo()
        self._sync_selected()
        self._say(f"removed {name}")

    # ---- scale --------------------------------------------------------------------------------
    def add_measure_point(self, point) -> None:
        self.measure = (self.measure + [np.asarray(point, np.float64)])[-2:]
        sc = self.server.scene
        r = 0.01 * float(np.linalg.norm(self.mesh.extents))
        for i, p in enumerate(self.measure):
            sc.add_icosphere(f"/measure/{'ab'[i]}", radius=r, color=(230, 40, 40), position=tuple(p))
        if len(self.measure) == 2:
            sc.add_line_segments(
                "/measure/line",
                np.stack(self.measure)[None],
                colors=(230, 40, 40),
                thickness=3.0,
                thickness_units="screen",
            )
            d = float(np.linalg.norm(self.measure[1] - self.measure[0]))
            self.gui_measure.content = f"A to B: {d:.6g} {wsscene.scene_units(self.ws)}. Type their distance."
        else:
            self.gui_measure.content = "A picked; click B."

    def _set_scale(self) -> None:
        if len(self.measure) != 2:
            raise InputError("click two points on the mesh first (Click does: measure a distance)")
        if self.read_only:
            raise InputError("the workspace is read-only now")
        threading.Thread(
            target=self._guarded,
            args=("set scale", self.set_scale, float(self.gui_distance.value)),
            kwargs={"locked": False},  # set_scale locks its edits, not the stages it reruns
            daemon=True,
            name="studio-scale",
        ).start()

    def set_scale(self, metres: float) -> dict:
        """The two measured points `metres` apart: the alignment stage reruns with the known distance (then the
        dense stages the workspace has), and the page reloads the scene in metres."""

        with self._lock:
            if self._busy:
                raise InputError("the scale is being applied already")
            a, b = self.measure
            kd = from_scene_points(self.ws, a, b, metres)
            self._busy = True
            self._refresh_write_controls()
        try:
            res = apply_known_distance(self.ws, kd, progress=lambda s: self._say(f"setting the scale: {s} ..."))
        finally:
            self._busy = False
        with self._lock:
            k = res["factor"]
            self.mesh = wsscene.pick_mesh(self.ws) if res["dense"] else _scaled(self.mesh, k)
            for name, inst in list(self.placements.items.items()):
                self.placements.update(name, point=np.asarray(inst.point) * k)
            self.measure = [p * k for p in self.measure]
            if hasattr(self, "_photos"):
                del self._photos
            self._load_scene()
            self._refresh_write_controls()
            self._say(
                f"the scene frame is now in metres (x{k:.6g}); stages rerun: alignment"
                + (", " + ", ".join(res["dense"]) if res["dense"] else "")
            )
        return res

    # ---- photos and rendering -----------------------------------------------------------------
    def _look_through(self, client, name: str) -> None:
        p = next((p for p in self.photos if p.name == name), None)
        if p is None:
            raise InputError(f"no reconstructed photo {name!r}")
        R, c = p.world_from_cam[:3, :3], p.world_from_cam[:3, 3]
        with client.atomic():
            client.camera.fov = p.fov_y
            client.camera.position = c
            client.camera.look_at = c + R[:, 2] * self.frustum_scale * 10
            client.camera.up_direction = -R[:, 1]
        self._show_frustums(hide=name)  # its own frustum would frame the view and catch every click
        self.looking_through = name
        if p.thumbnail is not None:
            client.scene.set_background_image(p.thumbnail)
        self._say(f"looking through {name}: clicks are its pixels (--at {name}:u,v)")

    def _show_frustums(self, hide: str | None = None) -> None:
        for name, h in self.frustums.items():
            h.visible = name != hide and self.gui_show_photos.value

    def _free_view(self, client) -> None:
        self.looking_through = None
        self._show_frustums()
        client.scene.set_background_image(None)
        self._say("free view")

    def _render(self, photo: str) -> None:
        """The occluded composite of the placed objects over `photo`, drawn server-side by composite's own
        frame function, shown in the page."""
        self._show_image(self.render_photo(photo), f"composite over {photo}")

    def _render_frame(self, i: int) -> None:
        self._show_image(self.render_frame(i), f"composite of frame {i}")

    def _show_image(self, image: np.ndarray, label: str) -> None:
        if getattr(self, "gui_image", None) is None:
            self.gui_image = self.server.gui.add_image(image, label=label)
        else:
            self.gui_image.image = image
            self.gui_image.label = label
        self._say(f"rendered the {label}")

    def _start_composite(self) -> None:
        if self.read_only:
            raise InputError("the workspace is read-only now")
        if self._compositing:
            raise InputError("a composite of the video is running already (from this page or another)")
        self._compositing = True
        threading.Thread(
            target=self._guarded,
            args=("composite", self.composite_video),
            kwargs={"locked": False},  # composite_video locks its edits, not the child process it waits for
            daemon=True,
            name="studio-composite",
        ).start()

    def composite_video(self) -> Path:
        """`occlusar composite` of --video with the saved placement, into WS/studio/composite.mp4 (with the
        poses of the earlier composite when there are some: no tracking again), its progress in the page."""

        self._compositing = True
        try:
            with self._lock:
                self.save()  # what the command reads
                out = workspace_file(self.ws.root, "composite.mp4")
                argv = composite_command(str(self.video), self.ws.root, self.placements.placed(), self.placement_path)
                poses = self.ws.stage("composite").outputs.get("poses_out") if self.frames is not None else None
            argv += ["-o", str(out)] + (
                ["--poses-in", str(self.ws.path(poses) if not Path(poses).is_absolute() else poses)] if poses else []
            )
            self._say("composite: " + shlex.join(["occlusar", *argv]))
            self.gui_composite.disabled = True
            code, last = run_occlusar(
                argv, lambda done, total: setattr(self.gui_progress, "value", 100.0 * done / max(total, 1))
            )
        finally:
            self.gui_composite.disabled = False
            self._compositing = False
        if code != 0:
            raise InputError(f"composite failed (exit {code}): {last}")
        self.gui_progress.value = 100.0
        self.gui_result.content = video_html(out) or f"<p>wrote {out}</p>"
        self._say(f"composite written to {out}")
        return out

    def render_frame(self, i: int) -> np.ndarray:
        """(H, W, 3) uint8: the objects over frame i of --video with its composite pose, occluded by the scene."""
        if self.frames is None:
            raise InputError("no video frames with poses (--video, and an earlier composite --poses of it)")
        rgb = self.frames.frame(i)
        return self._composite_view(self.frames.camera, rgb, self.frames.cam_from_world(i))

    def render_photo(self, photo: str) -> np.ndarray:
        """(H, W, 3) uint8: the objects over the working copy of `photo`, occluded by the scene mesh."""
        import cv2

        view = photo_view(self.ws, photo, "render")
        bgr = cv2.imread(str(view.image_path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise InputError(f"cannot read the working copy {view.image_path}")
        return self._composite_view(view.camera, bgr[..., ::-1].copy(), view.cam_from_world)

    def _composite_view(self, camera, rgb: np.ndarray, cam_from_world: np.ndarray) -> np.ndarray:
        """composite.frames.composite_one of the placed objects over `rgb` seen by `camera` from cam_from_world."""

        if not self.placements.items:
            raise InputError("nothing placed to render")
        objects = [
            load_virtual(i.model.path, Placement(matrix=tuple(map(tuple, i.matrix()))), i.name)
            for i in self.placements.items.values()
        ]
        cfg = CompositeConfig(
            video=Path("."),
            virtual=[i.model.path for i in self.placements.items.values()],
            output=Path("."),
            workspace=self.ws.root,
        )
        occluder = load_occluder(self.ws, None, cfg.occluder_faces)[0]
        frame, _, _ = composite_one(
            cfg, camera.scaled_to(rgb.shape[1], rgb.shape[0], "the view"), rgb, cam_from_world, objects, occluder
        )
        return frame

    # ---- saving -------------------------------------------------------------------------------
    def save(self) -> Path:
        """Write the placement file (atomically, inside the workspace); returns its path."""

        if self.read_only:
            raise InputError(f"the workspace is read-only now ({self._writer or 'the scale is being applied'})")
        placed = self.placements.placed()
        if not placed:
            raise InputError("nothing placed to save")
        with self.saved.saving() as path:
            write_placement_file(path, placed, wsscene.scene_units(self.ws))
        self._placement_changed = False
        self.gui_command.content = self._command_text()
        self.gui_banner.content = self._banner_text()
        self._say(f"saved {self.placement_path}")
        return self.placement_path


def _node(name: str) -> str:
    """A scene-tree name for a file or object name (no '/')."""
    return "".join(c if c.isalnum() or c in "_-" else "_" for c in name)


def _scaled(mesh, k: float):
    m = mesh.copy()
    m.vertices = np.asarray(m.vertices) * k
    return m


def host_warning(host: str) -> str | None:
    """The warning to print when the studio listens beyond this machine."""
    if is_local(host):
        return None
    return (
        f"the studio listens on {host}: anyone who can reach this machine can see the workspace and save "
        "placement files into it"
    )
