"""Ray casting of one triangle mesh (Open3D's `RaycastingScene`, an embree BVH on the CPU): the one caster.

One `MeshCaster` per mesh answers every "what does a ray from here hit" question the pipeline asks:

- `depth_image(K, cam_from_world, w, h)`: exact z depth (H, W) float32 at every pixel centre of a pinhole
  camera, COLMAP's pixel convention (pixel (row r, col c) is at (c + 0.5, r + 0.5) in K): ground-truth depth
  and masks of the generator, visibility of true points in benchmarks.
- `depth_map(camera, cam_from_world)` / `depth_at(camera, cam_from_world, xy)`: z depth (and normals) at the
  pixel centres or at OpenCV pixels of an `occlusar.camera.Camera`, distortion undone (the tracker's lifting).
- `front_depth(K, cam_from_world, xy)`: depth where rays meet a face turned towards the camera, passing
  through back faces as a renderer that culls them does (maps rendered from a mesh).
- `cast(origins, dirs)`: first hits (t, normals) of any rays; `exact_hit(origin, direction)`: one ray's hit
  in float64 on the face the BVH found (placing an object on a surface); `distance(points)`: unsigned
  distance to the surface (mesh metrics).

Frames: origins, directions, points and normals are in the mesh's (world) frame; `cam_from_world` (4, 4)
has OpenCV camera axes. Depths are along the optical axis (rays with camera z = 1, so t is the depth).

Every Open3D call goes through `native_call_budget`: Open3D holds the GIL while it casts (a Python thread
gets no turn), so a thread watchdog like rgbd's CallBudget cannot interrupt a call that never returns;
faulthandler's timer runs in its own native thread and ends the process past the budget (exit code 1, the
stacks of every thread on stderr) instead of letting it hang forever. A stage killed this way stays
"running" in its workspace and is redone by the next run. The timer is armed lazily and cancelled by an idle
watcher thread (`native_call_budget`), so a guarded cast costs what an unguarded one does.
"""

from __future__ import annotations

import contextlib
import faulthandler
import os
import threading
import time
from collections.abc import Iterator

import numpy as np

from ..camera import Camera

CAST_BUDGET_S = 300.0
"""Seconds an Open3D call may take (at least half of them) before the process is ended; a full 4K frame casts
in about a second."""


class _NativeTimer:
    """One faulthandler timer shared by every guarded call of the process, armed lazily and cancelled by an
    idle watcher: arming and cancelling start and join faulthandler's thread, and a join next to Open3D's
    spinning worker threads cost 20 ms per cast of 5000 rays here (1 ms unguarded)."""

    def __init__(self):
        self.lock = threading.Lock()
        self.deadline = 0.0  # monotonic time the armed timer fires (0: not armed)
        self.in_flight = 0
        self.last_exit = 0.0
        self.watcher: threading.Thread | None = None

    def enter(self, seconds: float) -> None:
        with self.lock:
            self.in_flight += 1
            now = time.monotonic()
            if self.deadline - now < seconds / 2:  # every call gets at least half of its budget
                faulthandler.dump_traceback_later(seconds, exit=True, file=2)
                self.deadline = now + seconds
            if self.watcher is None:
                self.watcher = threading.Thread(target=self._watch, name="cast-budget", daemon=True)
                self.watcher.start()

    def exit(self) -> None:
        with self.lock:
            self.in_flight -= 1
            self.last_exit = time.monotonic()

    def _watch(self) -> None:
        # cancels the timer once no call has been in flight for IDLE_S; it needs the GIL, so while a call
        # that holds it hangs, this never runs and the timer fires
        while True:
            time.sleep(IDLE_S)
            with self.lock:
                if self.deadline and self.in_flight == 0 and time.monotonic() - self.last_exit >= IDLE_S:
                    faulthandler.cancel_dump_traceback_later()
                    self.deadline = 0.0

    def reset_after_fork(self) -> None:
        self.lock, self.deadline, self.in_flight, self.watcher = threading.Lock(), 0.0, 0, None


IDLE_S = 0.05
"""The timer is cancelled this long after the last guarded call returned."""
_timer = _NativeTimer()
os.register_at_fork(after_in_child=_timer.reset_after_fork)  # a child has no timer thread


@contextlib.contextmanager
def native_call_budget(seconds: float = CAST_BUDGET_S) -> Iterator[None]:
    """End the process (faulthandler: stacks on stderr, exit code 1) if the body runs past its budget.

    For native calls that hold the GIL and may never return; 0 = no budget. The budget is between
    `seconds` / 2 and `seconds` (one timer serves nested and concurrent calls and is re-armed when less than
    half is left). Until the idle watcher cancels it (IDLE_S after the last call), the timer would also end
    a non-guarded call that holds the GIL for that long right after a cast.
    """
    if seconds <= 0:
        yield
        return
    _timer.enter(seconds)
    try:
        yield
    finally:
        _timer.exit()


class MeshCaster:
    """First-hit ray casting of one triangle mesh; see the module docstring for what it answers.

    vertices : (V, 3) float, world frame; faces : (F, 3) int. Building the BVH takes ~0.1 s per 100k faces;
    casting a few thousand rays takes well under a millisecond, so build one per mesh and reuse it.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, budget_s: float = CAST_BUDGET_S):
        import open3d as o3d

        self._o3d = o3d
        self.budget_s = float(budget_s)
        self.vertices = np.ascontiguousarray(vertices, np.float64)
        self.faces = np.ascontiguousarray(faces, np.int64)
        self.scene = o3d.t.geometry.RaycastingScene()
        with native_call_budget(self.budget_s):
            self.scene.add_triangles(
                o3d.core.Tensor(np.ascontiguousarray(vertices, np.float32)),
                o3d.core.Tensor(np.ascontiguousarray(faces, np.uint32)),
            )
        self._pixel_dirs: dict = {}  # pinhole K -> directions of its pixel centres (the last one asked)
        self._camera_dirs: dict = {}  # Camera -> directions of its pixel centres (the last one asked)

    @classmethod
    def from_trimesh(cls, mesh, budget_s: float = CAST_BUDGET_S) -> MeshCaster:
        """Caster of a trimesh.Trimesh (or a Scene, concatenated in its world frame)."""
        import trimesh

        if isinstance(mesh, trimesh.Scene):
            mesh = mesh.to_geometry() if hasattr(mesh, "to_geometry") else mesh.dump(concatenate=True)
        return cls(np.asarray(mesh.vertices), np.asarray(mesh.faces), budget_s)

    # ---- rays -----------------------------------------------------------------------------------

    def cast_rays(self, rays: np.ndarray) -> dict:
        """Open3D's answer (numpy arrays: t_hit (N,) float32, inf = miss; primitive_ids (N,) uint32;
        primitive_normals (N, 3) float32) for rays (N, 6) float32 (origin, direction), within the budget."""
        with native_call_budget(self.budget_s):
            ans = self.scene.cast_rays(self._o3d.core.Tensor(np.ascontiguousarray(rays, np.float32)))
        return {k: v.numpy() for k, v in ans.items()}

    def occluded(self, rays: np.ndarray, tfar: float = np.inf) -> np.ndarray:
        """(N,) bool: a face at t in (0, tfar] along rays (N, 6) float32 (origin, direction), within the budget.
        Embree's any-hit query (Open3D's `test_occlusions`): it stops at the first face found, so it costs less
        than `cast_rays` where only whether something is hit matters."""
        with native_call_budget(self.budget_s):
            ans = self.scene.test_occlusions(
                self._o3d.core.Tensor(np.ascontiguousarray(rays, np.float32)), tfar=float(tfar)
            )
        return ans.numpy()

    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """First hits of rays (N, 3) + (N, 3): t (N,) float64 in units of |dir| (inf = no hit), unit face
        normals (N, 3) float64, world frame."""
        if len(dirs) == 0:
            return np.zeros(0), np.zeros((0, 3))
        rays = np.empty((len(dirs), 6), np.float32)
        rays[:, :3] = origins
        rays[:, 3:] = dirs
        ans = self.cast_rays(rays)
        return ans["t_hit"].astype(np.float64), ans["primitive_normals"].astype(np.float64)

    def exact_hit(self, origin, direction) -> tuple[float, np.ndarray, int] | None:
        """Nearest hit of one ray (either side of a face): (t, point (3,), face index), or None on a miss.

        origin (3,), direction (3,) any length (t in its units). The BVH finds the face in float32; t is then
        the float64 intersection with that face's plane, so a hit is as exact as the mesh itself.
        """
        o, d = np.asarray(origin, np.float64).reshape(3), np.asarray(direction, np.float64).reshape(3)
        if len(self.faces) == 0:
            return None
        ans = self.cast_rays(np.r_[o, d][None].astype(np.float32))
        if not np.isfinite(ans["t_hit"][0]):
            return None
        f = int(ans["primitive_ids"][0])
        a, b, c = self.vertices[self.faces[f]]
        n = np.cross(b - a, c - a)
        t = float(n @ (a - o) / (n @ d))
        return t, o + t * d, f

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Unsigned distance (N,) float64 from points (N, 3) to the surface."""
        with native_call_budget(self.budget_s):
            d = self.scene.compute_distance(self._o3d.core.Tensor(np.asarray(points, np.float32)))
        return d.numpy().astype(np.float64)

    # ---- pinhole cameras, COLMAP pixel convention -----------------------------------------------

    def pixel_rays(self, K: np.ndarray, cam_from_world: np.ndarray, width: int, height: int) -> np.ndarray:
        """Rays (H*W, 6) float32 through every pixel centre: origin, direction with camera z = 1 (world frame).

        K (3, 3) COLMAP convention. One ray set can be cast onto several meshes (`depth_of_rays`).
        """
        R, t = cam_from_world[:3, :3].astype(np.float32), cam_from_world[:3, 3]
        key = (width, height, *np.asarray(K).ravel().round(9))
        if key not in self._pixel_dirs:
            u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
            pix = np.stack([u, v, np.ones_like(u)], -1).reshape(-1, 3)
            self._pixel_dirs = {key: (pix @ np.linalg.inv(K).T).astype(np.float32)}  # z component 1
        d_cam = self._pixel_dirs[key]
        rays = np.empty((len(d_cam), 6), np.float32)
        rays[:, :3] = (-R.T.astype(np.float64) @ t).astype(np.float32)
        np.matmul(d_cam, R, out=rays[:, 3:])  # rows: R^T d
        return rays

    def depth_of_rays(self, rays: np.ndarray, width: int, height: int) -> np.ndarray:
        """Depth (H, W) float32 of `pixel_rays` (their t, camera z = 1), 0 where nothing is hit."""
        t_hit = self.cast_rays(rays)["t_hit"]
        t_hit[~np.isfinite(t_hit)] = 0
        return t_hit.reshape(height, width)

    def depth_image(self, K: np.ndarray, cam_from_world: np.ndarray, width: int, height: int) -> np.ndarray:
        """Depth (H, W) float32 metres along the optical axis at the pixel centres, 0 where nothing is hit."""
        return self.depth_of_rays(self.pixel_rays(K, cam_from_world, width, height), width, height)

    def front_depth(
        self, K: np.ndarray, cam_from_world: np.ndarray, xy: np.ndarray, passes: int = 4
    ) -> tuple[np.ndarray, np.ndarray]:
        """xy (N, 2) COLMAP pixels -> depth (N,) along the optical axis (0 = no hit) and |cos| (N,) of the ray
        with the surface, at the first face turned towards the camera.

        Back-facing hits are passed through (cast again from just beyond them, at most `passes` times), as a
        renderer culling back faces does: a view from behind a wall sees what lies beyond it.
        """
        R, t = cam_from_world[:3, :3], cam_from_world[:3, 3]
        d_world = (np.c_[xy, np.ones(len(xy))] @ np.linalg.inv(K).T) @ R  # camera z = 1: t is the depth
        z, cos = np.zeros(len(xy)), np.zeros(len(xy))
        start = np.zeros(len(xy))
        todo = np.arange(len(xy))
        unit = d_world / np.linalg.norm(d_world, axis=1, keepdims=True)
        for _ in range(passes):
            if len(todo) == 0:
                break
            rays = np.empty((len(todo), 6), np.float32)
            rays[:, :3] = (-R.T @ t) + start[todo, None] * d_world[todo]
            rays[:, 3:] = d_world[todo]
            hit = self.cast_rays(rays)
            th = hit["t_hit"].astype(float)
            n = hit["primitive_normals"].astype(float)
            ok = np.isfinite(th)
            c = np.sum(n * unit[todo], 1)
            front = ok & (c < 0)
            idx = todo[front]
            z[idx], cos[idx] = start[idx] + th[front], -c[front]
            back = ok & (c >= 0)
            start[todo[back]] += th[back] + 1e-4 * (start[todo[back]] + th[back] + 1.0)
            todo = todo[back]
        return z, cos

    # ---- occlusar cameras, OpenCV pixel convention ----------------------------------------------

    def depth_at(self, camera: Camera, cam_from_world: np.ndarray, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """z depth (N,) (0 = no hit) and unit normals (N, 3) in the camera frame at OpenCV pixels xy (N, 2)."""
        rays = camera_rays(camera, xy)
        R, t = cam_from_world[:3, :3], cam_from_world[:3, 3]
        t_hit, n_world = self.cast(np.broadcast_to(-R.T @ t, rays.shape), rays @ R)  # rows: R^T d, z_cam(d) = 1
        z = np.where(np.isfinite(t_hit), t_hit, 0.0)
        return z, n_world @ R.T

    def depth_map(self, camera: Camera, cam_from_world: np.ndarray) -> np.ndarray:
        """Depth (H, W) float32 along the optical axis at every pixel centre of `camera` (sized), 0 = no hit."""
        w, h = camera.size
        key = (w, h, *camera.params(), *camera.dist_array)
        if key not in self._camera_dirs:
            u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
            self._camera_dirs = {key: camera_rays(camera, np.stack([u.ravel(), v.ravel()], 1))}
        rays = self._camera_dirs[key]
        R, t = cam_from_world[:3, :3], cam_from_world[:3, 3]
        t_hit, _ = self.cast(np.broadcast_to(-R.T @ t, rays.shape), rays @ R)
        return np.where(np.isfinite(t_hit), t_hit, 0.0).astype(np.float32).reshape(h, w)


def camera_rays(camera: Camera, xy: np.ndarray) -> np.ndarray:
    """Camera-frame ray directions (N, 3) with z = 1 through OpenCV pixels xy (N, 2), distortion undone."""
    import cv2

    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    if len(xy) == 0:
        return np.zeros((0, 3))
    if np.any(camera.dist_array != 0):
        n = cv2.undistortPoints(xy.reshape(-1, 1, 2), camera.K_opencv, camera.dist_array).reshape(-1, 2)
    else:
        fx, fy, cx, cy = camera.params()
        n = np.c_[(xy[:, 0] - (cx - 0.5)) / fx, (xy[:, 1] - (cy - 0.5)) / fy]  # params() are COLMAP's
    return np.c_[n, np.ones(len(n))]
