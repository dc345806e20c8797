"""One reusable offscreen renderer: colour and metric depth of trimesh meshes from OpenCV cameras.

A pyrender mesh bound to one OffscreenRenderer cannot be drawn by another, so a `Renderer` owns one
OffscreenRenderer for its lifetime and resizes its viewport as needed.
"""

from __future__ import annotations

import numpy as np

from ..geometry import invert, opengl_from_opencv_pose
from .compat import import_pyrender


class Renderer:
    """Renders named meshes from a pinhole camera given by K (3, 3) and cam_from_world (4, 4)."""

    def __init__(self, width: int = 640, height: int = 480, ambient: float = 0.35):
        self.pyrender = import_pyrender()
        self._r = self.pyrender.OffscreenRenderer(width, height)
        self.scene = self.pyrender.Scene(bg_color=[0, 0, 0, 0], ambient_light=[ambient] * 3)
        self._nodes: dict[str, list] = {}
        self._cam_node = None
        self._light_node = None

    def add_mesh(self, name: str, mesh, smooth: bool = False, pose: np.ndarray | None = None) -> None:
        """Add a trimesh.Trimesh or trimesh.Scene under `name` (world frame; `pose` = world_from_mesh)."""
        import trimesh

        pr = self.pyrender
        geoms = mesh.dump() if isinstance(mesh, trimesh.Scene) else [mesh]
        pose = np.eye(4) if pose is None else pose
        self._nodes[name] = [self.scene.add(pr.Mesh.from_trimesh(g, smooth=smooth), name=name, pose=pose)
                             for g in geoms]

    def add_depth_mask(self, name: str, mesh, pose: np.ndarray | None = None) -> None:
        """Add a mesh that writes depth but no colour: it renders as transparent black (0, 0, 0, 0).

        The "DepthMask" of AR compositing: drawn with the other meshes, it hides what lies behind it
        and leaves the background where it is nearest. Black, fully metallic, opaque with base alpha 0:
        the PBR shader gives exactly zero diffuse, specular and ambient colour, and alpha 0.
        """
        import trimesh

        pr = self.pyrender
        plain = trimesh.Trimesh(np.asarray(mesh.vertices), np.asarray(mesh.faces), process=False)
        mat = pr.MetallicRoughnessMaterial(baseColorFactor=[0.0, 0.0, 0.0, 0.0], metallicFactor=1.0,
                                           roughnessFactor=1.0, alphaMode="OPAQUE", doubleSided=True)
        pose = np.eye(4) if pose is None else pose
        self._nodes[name] = [self.scene.add(pr.Mesh.from_trimesh(plain, material=mat, smooth=False),
                                            name=name, pose=pose)]

    def set_pose(self, name: str, pose: np.ndarray) -> None:
        """Move the mesh `name` (world_from_mesh, 4x4)."""
        for n in self._nodes[name]:
            self.scene.set_pose(n, pose)

    def remove_mesh(self, name: str) -> None:
        for n in self._nodes.pop(name, []):
            self.scene.remove_node(n)

    @property
    def names(self) -> list[str]:
        return list(self._nodes)

    def _set_visible(self, names: set[str] | None) -> None:
        for name, nodes in self._nodes.items():
            for n in nodes:
                n.mesh.is_visible = names is None or name in names

    def _setup(self, K: np.ndarray, cam_from_world: np.ndarray, width: int, height: int,
               light: float, znear: float, zfar: float) -> None:
        pr = self.pyrender
        if self._r.viewport_width != width or self._r.viewport_height != height:
            self._r.viewport_width, self._r.viewport_height = width, height
        # K is in COLMAP's pixel convention, like the reconstruction's cameras: pixel (i, j) covers
        # [i, i+1) x [j, j+1), its centre at (i+0.5, j+0.5). pyrender's IntrinsicsCamera uses the same.
        cam = pr.IntrinsicsCamera(fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2], znear=znear, zfar=zfar)
        pose_gl = opengl_from_opencv_pose(invert(cam_from_world))
        if self._cam_node is not None:
            self.scene.remove_node(self._cam_node)
            self.scene.remove_node(self._light_node)
        self._cam_node = self.scene.add(cam, pose=pose_gl)
        self._light_node = self.scene.add(pr.DirectionalLight(color=np.ones(3), intensity=light), pose=pose_gl)

    def render(self, K: np.ndarray, cam_from_world: np.ndarray, width: int, height: int,
               only: list[str] | None = None, light: float = 2.5, znear: float = 0.01, zfar: float = 1000.0,
               flat: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Colour (H, W, 3) uint8 and depth (H, W) float32, metres along the optical axis (0 = empty).

        `only` restricts the drawn meshes to those names. A directional light shines from the camera;
        `flat` renders unlit base colours (textures, vertex colours) as they are.
        """
        self._setup(K, cam_from_world, width, height, light, znear, zfar)
        self._set_visible(None if only is None else set(only))
        flags = self.pyrender.RenderFlags.FLAT if flat else self.pyrender.RenderFlags.NONE
        color, depth = self._r.render(self.scene, flags=flags)
        self._set_visible(None)
        return np.ascontiguousarray(color[..., :3]), depth.astype(np.float32)

    def render_rgba(self, K: np.ndarray, cam_from_world: np.ndarray, width: int, height: int,
                    only: list[str] | None = None, light: float = 2.5, znear: float = 0.01,
                    zfar: float = 1000.0, flat: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Premultiplied colour + coverage (H, W, 4) uint8 and depth (H, W) float32 metres (0 = empty).

        The background is transparent black, so after the 4x multisample resolve the RGB of a silhouette
        pixel is colour x coverage and alpha is the coverage: blend as `rgb + (1 - a) * frame` (no halo).
        """
        self._setup(K, cam_from_world, width, height, light, znear, zfar)
        self._set_visible(None if only is None else set(only))
        flags = self.pyrender.RenderFlags.RGBA | (self.pyrender.RenderFlags.FLAT if flat else 0)
        color, depth = self._r.render(self.scene, flags=flags)
        self._set_visible(None)
        return np.ascontiguousarray(color), depth.astype(np.float32)

    def render_depth(self, K: np.ndarray, cam_from_world: np.ndarray, width: int, height: int,
                     only: list[str] | None = None, znear: float = 0.01, zfar: float = 1000.0) -> np.ndarray:
        """Depth only (H, W) float32 metres along the optical axis, 0 where nothing was drawn."""
        self._setup(K, cam_from_world, width, height, 1.0, znear, zfar)
        self._set_visible(None if only is None else set(only))
        depth = self._r.render(self.scene, flags=self.pyrender.RenderFlags.DEPTH_ONLY)
        self._set_visible(None)
        return depth.astype(np.float32)

    def close(self) -> None:
        self._r.delete()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
