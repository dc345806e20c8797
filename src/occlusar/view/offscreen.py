"""One reusable offscreen renderer: colour and metric depth of trimesh meshes from OpenCV cameras.

A pyrender mesh bound to one OffscreenRenderer cannot be drawn by another, so a `Renderer` owns one
OffscreenRenderer for its lifetime and resizes its viewport as needed.

Two shadings. `render` uses pyrender's PBR shader (the synthetic generator's photos). `render_rgba`, the
compositor's, uses occlusar's own shader (`shaders/shaded.*`, installed in place of pyrender's FLAT
program): base colour x (ambient + key x |cos|) with the key light shining from the camera, or the base
colour unlit. It costs llvmpipe a fraction of the PBR shader, so the virtual objects and the scene's
depth mask are drawn together in one pass.
"""

from __future__ import annotations

import os

import numpy as np

from ..geometry import invert, opengl_from_opencv_pose
from .compat import import_pyrender

SHADER_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "shaders")


def _program_cache(pyrender):
    """A pyrender ShaderProgramCache that serves FLAT-pass programs from occlusar's `shaded.*` shaders.

    `lambert` (None = unlit, else (ambient, key), or a light with a `shader_defines()` dict: world-frame
    lighting, see `render_rgba`) is read when a program is requested, so each shading is a cached program.
    Every other pass keeps pyrender's own shaders.
    """
    from pyrender.shader_program import ShaderProgramCache

    class _Cache(ShaderProgramCache):
        lambert: tuple[float, float] | None = None

        def __init__(self):
            super().__init__()
            self._ours = ShaderProgramCache(shader_dir=SHADER_DIR)

        def get_program(self, vertex_shader, fragment_shader, geometry_shader=None, defines=None):
            if fragment_shader != "flat.frag":
                return super().get_program(vertex_shader, fragment_shader, geometry_shader, defines)
            defines = dict(defines or {})
            if hasattr(self.lambert, "shader_defines"):
                defines.update(OCCLUSAR_LIT=1, **self.lambert.shader_defines())
            elif self.lambert is not None:
                defines.update(
                    OCCLUSAR_LAMBERT=1, OCCLUSAR_AMBIENT=f"{self.lambert[0]:.6f}", OCCLUSAR_KEY=f"{self.lambert[1]:.6f}"
                )
            return self._ours.get_program("shaded.vert", "shaded.frag", None, defines)

        def clear(self):
            super().clear()
            self._ours.clear()

    return _Cache()


def _cache_uniform_locations(pyrender) -> None:
    """pyrender's `ShaderProgram.set_uniform` with each uniform's location asked of GL once per program.

    pyrender looks every location up again at every call (about ten a mesh per render); the values are set
    as before. The cache belongs to the program object (one GL context) and is dropped when its program id
    changes (a program re-made after deletion). Installed once per process.
    """
    from pyrender import shader_program as sp

    if getattr(sp.ShaderProgram, "_occlusar_locations", False):
        return
    gl = sp  # the module's own namespace (from OpenGL.GL import *)

    def set_uniform(self, name, value, unsigned=False):
        try:
            cache = self.__dict__.get("_uniform_locations")
            if cache is None or cache[0] != self._program_id:
                cache = self._uniform_locations = (self._program_id, {})
            loc = cache[1].get(name)
            if loc is None:
                loc = cache[1][name] = gl.glGetUniformLocation(self._program_id, name)
            if loc == -1:
                raise ValueError(f"Invalid shader variable: {name}")
            if isinstance(value, np.ndarray):
                if value.ndim == 1:
                    if np.issubdtype(value.dtype, np.unsignedinteger) or unsigned:
                        dtype, value = "u", value.astype(np.uint32)
                    elif np.issubdtype(value.dtype, np.integer):
                        dtype, value = "i", value.astype(np.int32)
                    else:
                        dtype, value = "f", value.astype(np.float32)
                    self._FUNC_MAP[(value.shape[0], dtype)](loc, 1, value)
                else:
                    self._FUNC_MAP[(value.shape[0], value.shape[1])](loc, 1, gl.GL_TRUE, value)
            elif isinstance(value, float):
                gl.glUniform1f(loc, value)
            elif isinstance(value, int):  # bool too, as pyrender (its bool branch is never reached)
                (gl.glUniform1ui if unsigned else gl.glUniform1i)(loc, int(value))
            else:
                raise ValueError("Invalid data type")
        except Exception:  # pyrender ignores a uniform a shader does not use
            pass

    sp.ShaderProgram.set_uniform = set_uniform
    sp.ShaderProgram._occlusar_locations = True


class _GrowingFramebuffer:
    """pyrender's offscreen framebuffer, made once at the largest size asked for instead of at every new size.

    pyrender deletes and re-creates its framebuffers (a 4x multisample pair and a resolve pair) whenever the
    viewport changes size, which the compositor's patches do several times a frame. Installed on a pyrender
    `Renderer`, this keeps buffers at least as large as the viewport (grown when needed) and draws, clears
    (scissored), resolves and reads back only the viewport's corner of them: the same pixels.
    The depth read back is linearised as pyrender does it (same float32 arithmetic), without its masked
    assignments; a colour render with the renderer's `occlusar_read_depth` False neither resolves nor reads
    depth (None in its place).
    """

    @staticmethod
    def install(renderer) -> None:
        renderer._configure_main_framebuffer = lambda: _GrowingFramebuffer._configure(renderer)
        renderer._read_main_framebuffer = lambda scene, flags: _GrowingFramebuffer._read(renderer, scene, flags)

    @staticmethod
    def _configure(r) -> None:
        from OpenGL import GL

        w, h = r.viewport_width, r.viewport_height
        cap = r._main_fb_dims
        if r._main_fb is not None and (w > cap[0] or h > cap[1]):
            grown = (max(w, cap[0]), max(h, cap[1]))
            r._delete_main_framebuffer()
        else:
            grown = (w, h)
        if r._main_fb is None:
            r.viewport_width, r.viewport_height = grown  # pyrender's own allocation, at the grown size
            try:
                type(r)._configure_main_framebuffer(r)
            finally:
                r.viewport_width, r.viewport_height = w, h
        GL.glEnable(GL.GL_SCISSOR_TEST)  # the clear that follows touches the viewport only
        GL.glScissor(0, 0, w, h)

    @staticmethod
    def _read(r, scene, flags):
        from OpenGL import GL

        pr = import_pyrender()
        w, h = r.viewport_width, r.viewport_height
        want_depth = bool(flags & pr.RenderFlags.DEPTH_ONLY) or getattr(r, "occlusar_read_depth", True)
        GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, r._main_fb_ms)
        GL.glBindFramebuffer(GL.GL_DRAW_FRAMEBUFFER, r._main_fb)
        GL.glBlitFramebuffer(0, 0, w, h, 0, 0, w, h, GL.GL_COLOR_BUFFER_BIT, GL.GL_LINEAR)
        if want_depth:
            GL.glBlitFramebuffer(0, 0, w, h, 0, 0, w, h, GL.GL_DEPTH_BUFFER_BIT, GL.GL_NEAREST)
        GL.glDisable(GL.GL_SCISSOR_TEST)
        GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, r._main_fb)
        depth = _GrowingFramebuffer._depth(GL, scene, w, h) if want_depth else None
        if flags & pr.RenderFlags.DEPTH_ONLY:
            return depth
        rgba = bool(flags & pr.RenderFlags.RGBA)
        buf = GL.glReadPixels(0, 0, w, h, GL.GL_RGBA if rgba else GL.GL_RGB, GL.GL_UNSIGNED_BYTE)
        color = np.flip(np.frombuffer(buf, dtype=np.uint8).reshape(h, w, 4 if rgba else 3), axis=0)
        return color, depth

    @staticmethod
    def _depth(GL, scene, w: int, h: int) -> np.ndarray:
        """The resolved depth buffer's (h, w) corner read back and linearised (float32, 0 = nothing drawn)."""
        buf = GL.glReadPixels(0, 0, w, h, GL.GL_DEPTH_COMPONENT, GL.GL_FLOAT)
        d = np.flip(np.frombuffer(buf, dtype=np.float32).reshape(h, w), axis=0)
        inf = d == 1.0
        d = 2.0 * d - 1.0
        z_near, z_far = scene.main_camera_node.camera.znear, scene.main_camera_node.camera.zfar
        with np.errstate(divide="ignore", invalid="ignore"):  # at the far plane (replaced by 0 below)
            if z_far is None:
                lin = 2 * z_near / (1.0 - d)
            else:
                lin = (2.0 * z_near * z_far) / (z_far + z_near - d * (z_far - z_near))
        return np.where(inf, np.float32(0.0), lin).astype(np.float32, copy=False)


class _LeanForwardPass:
    """pyrender's forward pass for the unlit/occlusar-shaded (FLAT) and depth-only renders with less Python.

    The same draws in the same order with the same GL state and uniforms, so the same pixels: the visible
    mesh nodes sorted as pyrender sorts them (solid, then transparent, each farthest first; Python's sort
    is stable, so sorting the visible nodes alone keeps their order), each node's pose computed once, each
    primitive's program looked up once per shading (pyrender rebuilt its defines and asked GL for the
    texture-unit count at every primitive of every render), the camera uniforms set once per program per
    render (a program keeps its uniforms). Every other render (PBR with lights, segmentation, normals,
    shadows) goes to pyrender's own pass.
    """

    @staticmethod
    def install(renderer, programs) -> None:
        pr = import_pyrender()
        rf = pr.RenderFlags
        other = rf.SEG | rf.VERTEX_NORMALS | rf.FACE_NORMALS | rf.SHADOWS_ALL
        own = renderer._forward_pass

        def forward(scene, flags, seg_node_map=None):
            if not flags & (rf.FLAT | rf.DEPTH_ONLY) or flags & other or not flags & rf.OFFSCREEN:
                return own(scene, flags, seg_node_map=seg_node_map)
            return _LeanForwardPass._pass(renderer, programs, scene, flags)

        renderer._forward_pass = forward

    @staticmethod
    def _pass(r, programs, scene, flags):
        from OpenGL import GL

        pr = import_pyrender()
        r._configure_forward_pass_viewport(flags)
        GL.glClearColor(*scene.bg_color)
        GL.glClear(GL.GL_COLOR_BUFFER_BIT | GL.GL_DEPTH_BUFFER_BIT)
        GL.glEnable(GL.GL_MULTISAMPLE)
        V, P = r._get_camera_matrices(scene)
        cam_pos = scene.get_pose(scene.main_camera_node)[:3, 3]
        shading = _shading_key(programs.lambert, flags & pr.RenderFlags.DEPTH_ONLY)
        solid, trans = [], []
        for node in scene.mesh_nodes:
            if node.mesh.is_visible:
                pose = scene.get_pose(node)
                (trans if node.mesh.is_transparent else solid).append(
                    (-np.linalg.norm(pose[:3, 3] - cam_pos), node, pose)
                )
        solid.sort(key=lambda e: e[0])
        trans.sort(key=lambda e: e[0])
        program, ready = None, set()
        for _, node, pose in solid + trans:
            for primitive in node.mesh.primitives:
                cache = primitive.__dict__.setdefault("_occlusar_programs", {})
                program = cache.get((flags, shading))
                if program is None or not program._in_context():
                    program = cache[(flags, shading)] = r._get_primitive_program(
                        primitive, flags, pr.constants.ProgramFlags.USE_MATERIAL
                    )
                program._bind()
                if id(program) not in ready:
                    program.set_uniform("V", V)
                    program.set_uniform("P", P)
                    program.set_uniform("cam_pos", cam_pos)
                    ready.add(id(program))
                r._bind_and_draw_primitive(primitive=primitive, pose=pose, program=program, flags=flags)
                r._reset_active_textures()
        if program is not None:
            program._unbind()
        GL.glFlush()
        return r._read_main_framebuffer(scene, flags)


def _shading_key(lambert, depth_only: bool):
    """What selects the FLAT program besides the primitive (`_program_cache`'s `lambert`), hashable."""
    if depth_only or lambert is None:
        return None
    if hasattr(lambert, "shader_defines"):
        key = getattr(lambert, "defines_key", None)  # a light that keeps its sorted defines (ShaderLight)
        return key if key is not None else tuple(sorted(lambert.shader_defines().items()))
    return (float(lambert[0]), float(lambert[1]))


def _without_viewer() -> None:
    """Keep pyrender's on-screen viewer out of the process: pyrender imports it with the package, and with it
    pyglet's windowing and GLX modules, a noticeable share of a composite's start-up that an offscreen
    renderer never uses. Only before pyrender is first imported; `pyrender.Viewer` then raises."""
    import sys
    import types

    if "pyrender" in sys.modules or "pyrender.viewer" in sys.modules:
        return
    stub = types.ModuleType("pyrender.viewer")

    class Viewer:
        def __init__(self, *args, **kwargs):
            raise RuntimeError("pyrender's viewer is not loaded in this process (offscreen rendering only)")

    stub.Viewer = Viewer
    sys.modules["pyrender.viewer"] = stub


class Renderer:
    """Renders named meshes from a pinhole camera given by K (3, 3) and cam_from_world (4, 4)."""

    def __init__(self, width: int = 640, height: int = 480, ambient: float = 0.35):
        _without_viewer()
        self.pyrender = import_pyrender()
        self._r = self.pyrender.OffscreenRenderer(width, height)
        self._programs = _program_cache(self.pyrender)
        self._r._renderer._program_cache = self._programs  # pyrender 0.1.45's one program cache
        _GrowingFramebuffer.install(self._r._renderer)
        _LeanForwardPass.install(self._r._renderer, self._programs)
        _cache_uniform_locations(self.pyrender)
        self.scene = self.pyrender.Scene(bg_color=[0, 0, 0, 0], ambient_light=[ambient] * 3)
        self._nodes: dict[str, list] = {}
        self._cam_node = None
        self._light_node = None

    def add_mesh(self, name: str, mesh, smooth: bool = False, pose: np.ndarray | None = None, material=None) -> None:
        """Add a trimesh.Trimesh or trimesh.Scene under `name` (world frame; `pose` = world_from_mesh).

        `material`: a pyrender material to draw it with instead of its own (shared by meshes that share a
        texture, the texture is uploaded once); its UVs and vertex colours are kept.
        """
        import trimesh

        pr = self.pyrender
        geoms = mesh.dump() if isinstance(mesh, trimesh.Scene) else [mesh]
        pose = np.eye(4) if pose is None else pose
        self._nodes[name] = [
            self.scene.add(pr.Mesh.from_trimesh(g, smooth=smooth, material=material), name=name, pose=pose)
            for g in geoms
        ]

    def material_of(self, name: str):
        """The pyrender material of the first primitive of mesh `name` (to share with `add_mesh`)."""
        return self._nodes[name][0].mesh.primitives[0].material

    def add_depth_mask(self, name: str, mesh, pose: np.ndarray | None = None) -> None:
        """Add a mesh that writes depth but no colour: it renders as transparent black (0, 0, 0, 0).

        The "DepthMask" of AR compositing: drawn with the other meshes, it hides what lies behind it
        and leaves the background where it is nearest. Base colour and alpha 0, opaque (no blending):
        the FLAT pass writes (0, 0, 0, 0) and its depth (so does the PBR shader: black, fully metallic).
        """
        pr = self.pyrender
        mat = pr.MetallicRoughnessMaterial(
            baseColorFactor=[0.0, 0.0, 0.0, 0.0],
            metallicFactor=1.0,
            roughnessFactor=1.0,
            alphaMode="OPAQUE",
            doubleSided=True,
        )
        # shared vertices and no normals: a sixth of the vertex work of pyrender's per-face copies
        prim = pr.Primitive(
            positions=np.asarray(mesh.vertices, np.float32),
            indices=np.asarray(mesh.faces, np.uint32),
            material=mat,
            mode=pr.GLTF.TRIANGLES,
        )
        pose = np.eye(4) if pose is None else pose
        self._nodes[name] = [self.scene.add(pr.Mesh([prim]), name=name, pose=pose)]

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

    def _setup(
        self,
        K: np.ndarray,
        cam_from_world: np.ndarray,
        width: int,
        height: int,
        light: float,
        znear: float,
        zfar: float,
    ) -> None:
        pr = self.pyrender
        if self._r.viewport_width != width or self._r.viewport_height != height:
            self._r.viewport_width, self._r.viewport_height = width, height
        # K is in COLMAP's pixel convention, like the reconstruction's cameras: pixel (i, j) covers
        # [i, i+1) x [j, j+1), its centre at (i+0.5, j+0.5). pyrender's IntrinsicsCamera uses the same.
        pose_gl = opengl_from_opencv_pose(invert(cam_from_world))
        if self._cam_node is None:
            cam = pr.IntrinsicsCamera(fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2], znear=znear, zfar=zfar)
            self._cam_node = self.scene.add(cam, pose=pose_gl)
            self._light_node = self.scene.add(pr.DirectionalLight(color=np.ones(3), intensity=light), pose=pose_gl)
            return
        # the same nodes moved and re-set: adding two nodes a render cost more than the small patches' drawing
        cam = self._cam_node.camera
        cam.fx, cam.fy, cam.cx, cam.cy, cam.znear, cam.zfar = K[0, 0], K[1, 1], K[0, 2], K[1, 2], znear, zfar
        self._light_node.light.intensity = light
        self.scene.set_pose(self._cam_node, pose_gl)
        self.scene.set_pose(self._light_node, pose_gl)

    def render(
        self,
        K: np.ndarray,
        cam_from_world: np.ndarray,
        width: int,
        height: int,
        only: list[str] | None = None,
        light: float = 2.5,
        znear: float = 0.01,
        zfar: float = 1000.0,
        flat: bool = False,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Colour (H, W, 3) uint8 and depth (H, W) float32, metres along the optical axis (0 = empty).

        `only` restricts the drawn meshes to those names. A directional light shines from the camera;
        `flat` renders unlit base colours (textures, vertex colours) as they are.
        """
        self._setup(K, cam_from_world, width, height, light, znear, zfar)
        self._set_visible(None if only is None else set(only))
        self._programs.lambert = None  # FLAT here is the unlit base colour
        flags = self.pyrender.RenderFlags.FLAT if flat else self.pyrender.RenderFlags.NONE
        color, depth = self._r.render(self.scene, flags=flags)
        self._set_visible(None)
        return np.ascontiguousarray(color[..., :3]), depth.astype(np.float32)

    def render_rgba(
        self,
        K: np.ndarray,
        cam_from_world: np.ndarray,
        width: int,
        height: int,
        only: list[str] | None = None,
        lambert: tuple[float, float] | None = (0.45, 0.55),
        znear: float = 0.01,
        zfar: float = 1000.0,
        depth: bool = True,
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Premultiplied colour + coverage (H, W, 4) uint8 and depth (H, W) float32 metres (0 = empty; None
        with `depth` False: not resolved nor read back).

        Shading (occlusar's shader): base colour x (ambient + key x |cos(normal, optical axis)|) for
        `lambert` = (ambient, key), so a face that looks at the camera shows its base colour when they
        sum to 1; None = unlit base colour. The background is transparent black, so after the 4x
        multisample resolve the RGB of a silhouette pixel is colour x coverage and alpha is the
        coverage: blend as `rgb + (1 - a) * frame` (no halo). Depth-mask meshes drawn in the same pass
        hide what lies behind them and leave (0, 0, 0, 0). `lambert` may instead be a world-frame light
        (an object with `shader_defines()`, e.g. `light.shading.ShaderLight`): ambient SH plus key lights.
        """
        self._setup(K, cam_from_world, width, height, 0.0, znear, zfar)
        self._set_visible(None if only is None else set(only))
        self._programs.lambert = (
            lambert if lambert is None or hasattr(lambert, "shader_defines") else (float(lambert[0]), float(lambert[1]))
        )
        flags = self.pyrender.RenderFlags.RGBA | self.pyrender.RenderFlags.FLAT
        self._r._renderer.occlusar_read_depth = depth
        try:
            color, z = self._r.render(self.scene, flags=flags)
        finally:
            self._r._renderer.occlusar_read_depth = True
        self._set_visible(None)
        return np.ascontiguousarray(color), None if z is None else z.astype(np.float32)

    def render_depth(
        self,
        K: np.ndarray,
        cam_from_world: np.ndarray,
        width: int,
        height: int,
        only: list[str] | None = None,
        znear: float = 0.01,
        zfar: float = 1000.0,
    ) -> np.ndarray:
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
