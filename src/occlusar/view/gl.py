"""A lean offscreen renderer of plain arrays through EGL and OpenGL directly (no pyrender, no trimesh).

`ArrayRenderer` draws what the compositor draws: virtual objects given as `Primitive` arrays (positions,
normals, vertex colours, a base colour, optionally a texture) and the scene as depth masks (vertices and
faces), with occlusar's own shader (`shaders/shaded.*`) for `render_rgba` and flat `render`, and the
depth-only shader for `render_depth`; `render_factor` draws the shadows' factor on the scene's depth masks
(`shaders/factor.*`, the compositor's light pass). It draws exactly what `offscreen.Renderer` draws for the
same meshes: the same shader sources (pyrender's preprocessor rules), vertex layout, GL state per draw
(blending, face culling), draw order (solid then transparent, each farthest first, ties in insertion order),
4x multisample framebuffer grown to the largest viewport asked for, resolve and depth linearisation. It saves
the start-up the compositor's first frame waited for (importing trimesh and pyrender, ~1 CPU s) and
pyrender's scene traversal at every render.

A mesh given as a trimesh (`add_mesh`: the moving pass's textured plates) is drawn by an `offscreen.Renderer`
made on first use, in a GL context of its own: a render then asks for names of one renderer only.

Frames: world coordinates for every pose; cameras are OpenCV (x right, y down, z forward) with K in
COLMAP's pixel convention (pixel (i, j) covers [i, i+1) x [j, j+1)), as `offscreen.Renderer`.
"""

from __future__ import annotations

import ctypes
import os
import re
from dataclasses import dataclass

import numpy as np

from ..geometry import invert, opengl_from_opencv_pose

SHADER_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "shaders")


@dataclass
class Primitive:
    """One drawable part of a mesh, as arrays (mesh frame).

    positions (N, 3) float32; normals (N, 3) float32 or None; colors (N, 4) float32 in [0, 1] or None;
    texcoords (N, 2) float32 or None, with `texture` (H, W, 3 or 4) uint8 (row 0 = the image's top);
    indices (M, 3) uint32 or None (then every 3 positions are a triangle); base_color (4,) float32;
    `blend`: alpha blending on (pyrender's BLEND alpha mode); `transparent`: drawn after the solid ones;
    `double_sided`: no back-face culling in colour renders.
    """

    positions: np.ndarray
    normals: np.ndarray | None = None
    colors: np.ndarray | None = None
    texcoords: np.ndarray | None = None
    texture: np.ndarray | None = None
    indices: np.ndarray | None = None
    base_color: np.ndarray = None
    blend: bool = True
    transparent: bool = False
    double_sided: bool = False

    def __post_init__(self):
        if self.base_color is None:
            self.base_color = np.ones(4, np.float32)


def depth_mask_primitive(vertices: np.ndarray, faces: np.ndarray) -> Primitive:
    """A mesh that writes depth but no colour (transparent black), shared vertices, no normals."""
    return Primitive(
        positions=np.asarray(vertices, np.float32),
        indices=np.asarray(faces, np.uint32),
        base_color=np.zeros(4, np.float32),
        blend=False,
        double_sided=True,
    )


@dataclass(eq=False)
class FactorMaps:
    """The light-space maps `ArrayRenderer.render_factor` looks each pixel's surface point up in (see
    `composite.shadows.ShadowMaps.darkening`, the same lookups): the contact map (S, S, 2) float32
    [darkening, surface depth] and the key light's (S', S', 4) float32 [darkening (3), surface depth] or
    None, each with its camera (K (3, 3) COLMAP convention, cam_from_world (4, 4)); the objects' size (m,
    the depth tests' tolerances) and the frame's gamma. Uploaded as float textures at their first render."""

    contact: np.ndarray
    contact_K: np.ndarray
    contact_cam_from_world: np.ndarray
    key: np.ndarray | None
    key_K: np.ndarray | None
    key_cam_from_world: np.ndarray | None
    object_size: float
    gamma: float


def warm_up_factor_maps(key: bool = True) -> FactorMaps:
    """Tiny maps for `prepare(more=...)`: the factor's program made and drawn once before the run; `key`:
    with a key light's map (else the contact shadow's alone: its own program)."""
    K = np.array([[2.0, 0.0, 1.0], [0.0, 2.0, 1.0], [0.0, 0.0, 1.0]])
    contact = np.zeros((2, 2, 2), np.float32)
    if not key:
        return FactorMaps(contact, K, np.eye(4), None, None, None, 1.0, 2.2)
    return FactorMaps(contact, K, np.eye(4), np.zeros((2, 2, 4), np.float32), K, np.eye(4), 1.0, 2.2)


def _preprocess(text: str, defines: dict) -> str:
    """pyrender's shader preprocessing: #ifdef/#ifndef of the define names, then each name replaced by its
    value in the text (the same source, so the same compiled program)."""
    text = re.sub(
        r"#ifdef\s+([a-zA-Z_][a-zA-Z_0-9]*)\s*$",
        lambda m: "#if 1" if m.group(1) in defines else "#if 0",
        text,
        flags=re.MULTILINE,
    )
    text = re.sub(
        r"#ifndef\s+([a-zA-Z_][a-zA-Z_0-9]*)\s*$",
        lambda m: "#if 0" if m.group(1) in defines else "#if 1",
        text,
        flags=re.MULTILINE,
    )
    for name, value in defines.items():
        text = text.replace(name, str(value))
    return text


def _pyrender_shader(name: str) -> str:
    """The text of one of pyrender's shaders, found without importing pyrender."""
    import importlib.util

    spec = importlib.util.find_spec("pyrender")
    folder = list(spec.submodule_search_locations)[0]
    with open(os.path.join(folder, "shaders", name)) as f:
        return f.read()


_SOURCES: dict[str, str] = {}


def _source(name: str) -> str:
    if name not in _SOURCES:
        if name.startswith(("shaded.", "factor.")):
            with open(os.path.join(SHADER_DIR, name)) as f:
                _SOURCES[name] = f.read()
        else:
            _SOURCES[name] = _pyrender_shader(name)
    return _SOURCES[name]


class _Egl:
    """A surfaceless EGL context (OpenGL 4.1 core) on the first EGL device, as pyrender's EGL platform."""

    def __init__(self):
        os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
        from OpenGL import EGL as egl
        from OpenGL import arrays

        self.egl = egl
        devices = self._devices()
        if devices:
            get_platform_display = self._func("eglGetPlatformDisplayEXT", egl.EGLDisplay)
            self.display = get_platform_display(0x313F, devices[0], None)  # EGL_PLATFORM_DEVICE_EXT
        else:
            self.display = egl.eglGetDisplay(egl.EGL_DEFAULT_DISPLAY)
        major, minor, n = ctypes.c_long(), ctypes.c_long(), ctypes.c_long()
        if not egl.eglInitialize(self.display, major, minor):
            raise RuntimeError("EGL: cannot initialise the display")
        config_attributes = arrays.GLintArray.asArray(
            [
                egl.EGL_SURFACE_TYPE, egl.EGL_PBUFFER_BIT, egl.EGL_BLUE_SIZE, 8, egl.EGL_RED_SIZE, 8,
                egl.EGL_GREEN_SIZE, 8, egl.EGL_DEPTH_SIZE, 24, egl.EGL_COLOR_BUFFER_TYPE, egl.EGL_RGB_BUFFER,
                egl.EGL_RENDERABLE_TYPE, egl.EGL_OPENGL_BIT, egl.EGL_CONFORMANT, egl.EGL_OPENGL_BIT, egl.EGL_NONE,
            ]
        )  # fmt: skip
        context_attributes = arrays.GLintArray.asArray(
            [
                egl.EGL_CONTEXT_MAJOR_VERSION, 4, egl.EGL_CONTEXT_MINOR_VERSION, 1,
                egl.EGL_CONTEXT_OPENGL_PROFILE_MASK, egl.EGL_CONTEXT_OPENGL_CORE_PROFILE_BIT, egl.EGL_NONE,
            ]
        )  # fmt: skip
        configs = (egl.EGLConfig * 1)()
        if not egl.eglChooseConfig(self.display, config_attributes, configs, 1, n) or n.value < 1:
            raise RuntimeError("EGL: no usable configuration")
        if not egl.eglBindAPI(egl.EGL_OPENGL_API):
            raise RuntimeError("EGL: cannot bind the OpenGL API")
        self.context = egl.eglCreateContext(self.display, configs[0], egl.EGL_NO_CONTEXT, context_attributes)
        self.make_current()

    def _func(self, name: str, restype, *argtypes):
        address = self.egl.eglGetProcAddress(name)
        if address is None:
            return None
        proto = ctypes.CFUNCTYPE(restype)
        proto.argtypes = argtypes
        return proto(address)

    def _devices(self) -> list:
        from OpenGL._opaque import opaque_pointer_cls

        query = self._func("eglQueryDevicesEXT", self.egl.EGLBoolean)
        if query is None:
            return []
        device_t = opaque_pointer_cls("EGLDeviceEXT")
        n = self.egl.EGLint()
        if not query(0, None, ctypes.pointer(n)) or n.value < 1:
            return []
        devices = (device_t * n.value)()
        if not query(n.value, devices, ctypes.pointer(n)) or n.value < 1:
            return []
        return [devices[i] for i in range(n.value)]

    def release(self) -> None:
        """Make no context current in this thread (so that another thread can take this one)."""
        egl = self.egl
        egl.eglMakeCurrent(self.display, egl.EGL_NO_SURFACE, egl.EGL_NO_SURFACE, egl.EGL_NO_CONTEXT)

    def make_current(self) -> None:
        egl = self.egl
        if not egl.eglMakeCurrent(self.display, egl.EGL_NO_SURFACE, egl.EGL_NO_SURFACE, self.context):
            raise RuntimeError("EGL: cannot make the context current")

    def close(self) -> None:
        """Destroy the context. The display (one per device, shared by every context of the process, also
        pyrender's) is left initialised: terminating it would end the other renderers' contexts; one of
        pyrender's renderers closing may have ended it already, with this context (nothing left to free)."""
        from OpenGL.error import GLError

        egl = self.egl
        if self.display is not None and self.context is not None:
            try:
                egl.eglMakeCurrent(self.display, egl.EGL_NO_SURFACE, egl.EGL_NO_SURFACE, egl.EGL_NO_CONTEXT)
                egl.eglDestroyContext(self.display, self.context)
            except GLError:
                pass
        self.context = self.display = None


class _GpuPrimitive:
    """A `Primitive` uploaded: its vertex array (pyrender's layout: interleaved position, normal, texcoord,
    colour at locations 0, 1, ...; an identity instance matrix after them), index buffer and texture."""

    def __init__(self, GL, prim: Primitive):
        self.prim = prim
        parts, sizes, self.locations = [np.asarray(prim.positions, np.float32)], [3], {}
        for key, arr, size in (
            ("NORMAL_LOC", prim.normals, 3),
            ("TEXCOORD_0_LOC", prim.texcoords, 2),
            ("COLOR_0_LOC", prim.colors, 4),
        ):
            if arr is not None:
                self.locations[key] = len(sizes)
                parts.append(np.asarray(arr, np.float32))
                sizes.append(size)
        self.locations["INST_M_LOC"] = len(sizes)
        data = np.ascontiguousarray(np.hstack(parts).astype(np.float32).ravel())
        self.vao = GL.glGenVertexArrays(1)
        GL.glBindVertexArray(self.vao)
        self.buffers = list(np.atleast_1d(GL.glGenBuffers(3 if prim.indices is not None else 2)))
        GL.glBindBuffer(GL.GL_ARRAY_BUFFER, self.buffers[0])
        GL.glBufferData(GL.GL_ARRAY_BUFFER, data.nbytes, data, GL.GL_STATIC_DRAW)
        stride, offset = 4 * sum(sizes), 0
        for i, size in enumerate(sizes):
            GL.glVertexAttribPointer(i, size, GL.GL_FLOAT, GL.GL_FALSE, stride, ctypes.c_void_p(4 * offset))
            GL.glEnableVertexAttribArray(i)
            offset += size
        inst = np.ascontiguousarray(np.eye(4, dtype=np.float32).ravel())
        GL.glBindBuffer(GL.GL_ARRAY_BUFFER, self.buffers[1])
        GL.glBufferData(GL.GL_ARRAY_BUFFER, inst.nbytes, inst, GL.GL_STATIC_DRAW)
        for i in range(4):
            idx = i + len(sizes)
            GL.glEnableVertexAttribArray(idx)
            GL.glVertexAttribPointer(idx, 4, GL.GL_FLOAT, GL.GL_FALSE, 64, ctypes.c_void_p(16 * i))
            GL.glVertexAttribDivisor(idx, 1)
        if prim.indices is not None:
            idx = np.ascontiguousarray(np.asarray(prim.indices, np.uint32).ravel())
            self.count = idx.size
            GL.glBindBuffer(GL.GL_ELEMENT_ARRAY_BUFFER, self.buffers[2])
            GL.glBufferData(GL.GL_ELEMENT_ARRAY_BUFFER, idx.nbytes, idx, GL.GL_STATIC_DRAW)
        else:
            self.count = len(prim.positions)
        GL.glBindVertexArray(0)
        self.texture = None
        if prim.texture is not None and prim.texcoords is not None:
            self.texture = _upload_texture(GL, prim.texture)
            self.locations["HAS_BASE_COLOR_TEX"] = 1

    def delete(self, GL) -> None:
        GL.glDeleteVertexArrays(1, [self.vao])
        GL.glDeleteBuffers(len(self.buffers), self.buffers)
        if self.texture is not None:
            GL.glDeleteTextures([self.texture])


def _upload_texture(GL, image: np.ndarray) -> int:
    """An RGB(A) uint8 texture as pyrender uploads one: flipped to GL's bottom row first, mipmapped,
    linear / linear-mipmap-linear filtering, repeat wrapping."""
    image = np.asarray(image, np.uint8)
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    fmt = GL.GL_RGBA if image.shape[2] == 4 else GL.GL_RGB
    tex = GL.glGenTextures(1)
    GL.glBindTexture(GL.GL_TEXTURE_2D, tex)
    data = np.ascontiguousarray(np.flip(image, axis=0).ravel())
    GL.glTexImage2D(GL.GL_TEXTURE_2D, 0, fmt, image.shape[1], image.shape[0], 0, fmt, GL.GL_UNSIGNED_BYTE, data)
    GL.glGenerateMipmap(GL.GL_TEXTURE_2D)
    GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_MAG_FILTER, GL.GL_LINEAR)
    GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_MIN_FILTER, GL.GL_LINEAR_MIPMAP_LINEAR)
    GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_WRAP_S, GL.GL_REPEAT)
    GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_WRAP_T, GL.GL_REPEAT)
    GL.glTexParameterfv(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_BORDER_COLOR, np.full(4, 255, np.uint8))
    GL.glBindTexture(GL.GL_TEXTURE_2D, 0)
    return tex


def _upload_float_texture(GL, image: np.ndarray) -> int:
    """A (S, S, 2 or 4) float32 map as a float texture (row 0 at t = 0, as the array's row 0 is the map's
    v = 0): bilinear filtering, no mipmaps, 0 outside (OpenCV's remap with a constant 0 border)."""
    image = np.ascontiguousarray(image, np.float32)
    internal, fmt = (GL.GL_RG32F, GL.GL_RG) if image.shape[2] == 2 else (GL.GL_RGBA32F, GL.GL_RGBA)
    tex = GL.glGenTextures(1)
    GL.glBindTexture(GL.GL_TEXTURE_2D, tex)
    GL.glPixelStorei(GL.GL_UNPACK_ALIGNMENT, 4)
    GL.glTexImage2D(GL.GL_TEXTURE_2D, 0, internal, image.shape[1], image.shape[0], 0, fmt, GL.GL_FLOAT, image.ravel())
    GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_MAG_FILTER, GL.GL_LINEAR)
    GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_MIN_FILTER, GL.GL_LINEAR)
    GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_WRAP_S, GL.GL_CLAMP_TO_BORDER)
    GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_WRAP_T, GL.GL_CLAMP_TO_BORDER)
    GL.glTexParameterfv(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_BORDER_COLOR, np.zeros(4, np.float32))
    GL.glBindTexture(GL.GL_TEXTURE_2D, 0)
    return tex


class _Program:
    """A linked program and its uniform locations (asked of GL once)."""

    def __init__(self, GL, vertex: str, fragment: str):
        from OpenGL.GL import shaders

        vao = GL.glGenVertexArrays(1)  # PyOpenGL validates a program against a bound vertex array
        GL.glBindVertexArray(vao)
        self.id = shaders.compileProgram(
            shaders.compileShader(vertex, GL.GL_VERTEX_SHADER), shaders.compileShader(fragment, GL.GL_FRAGMENT_SHADER)
        )
        GL.glBindVertexArray(0)
        GL.glDeleteVertexArrays(1, [vao])
        self._locations: dict[str, int] = {}
        self.factor_maps = None  # the `FactorMaps` whose uniforms a factor program holds (`_factor_uniforms`)

    def location(self, GL, name: str) -> int:
        loc = self._locations.get(name)
        if loc is None:
            loc = self._locations[name] = GL.glGetUniformLocation(self.id, name)
        return loc


@dataclass
class _Node:
    name: str
    primitives: list[_GpuPrimitive]
    pose: np.ndarray
    visible: bool = True

    @property
    def transparent(self) -> bool:
        return any(p.prim.transparent for p in self.primitives)


class ArrayRenderer:
    """Renders named meshes (lists of `Primitive`) from a pinhole camera given by K (3, 3) and
    cam_from_world (4, 4); the interface of `offscreen.Renderer` that the compositor and its passes use."""

    def __init__(self, width: int = 640, height: int = 480, ambient: float = 0.35):
        self._egl = _Egl()
        from OpenGL import GL

        self.GL = _UncheckedGL(GL)
        self.ambient = ambient
        self._nodes: dict[str, _Node] = {}
        self._programs: dict[tuple, _Program] = {}
        self._fb = None  # (fb, colour rb, depth rb, fb_ms, colour rb ms, depth rb ms)
        self._fb_dims = (0, 0)
        self._other: object | None = None  # offscreen.Renderer for trimesh meshes, made on first use
        self._other_names: set[str] = set()
        self._factor_held = None  # (FactorMaps, its textures) of `render_factor`, uploaded once
        self._resize(width, height)

    # -- meshes --------------------------------------------------------------------------------------
    def add_primitives(self, name: str, primitives: list[Primitive], pose: np.ndarray | None = None) -> None:
        """Add a mesh made of `primitives` under `name` (`pose` = world_from_mesh, default identity)."""
        self._current()
        gpu = [_GpuPrimitive(self.GL, p) for p in primitives]
        self._nodes[name] = _Node(name, gpu, np.eye(4) if pose is None else np.asarray(pose, np.float64))

    def add_depth_mask(self, name: str, mesh, pose: np.ndarray | None = None) -> None:
        """Add a mesh (anything with .vertices (N, 3) and .faces (M, 3)) that writes depth but no colour."""
        self.add_primitives(name, [depth_mask_primitive(mesh.vertices, mesh.faces)], pose)

    def add_mesh(self, name: str, mesh, smooth: bool = False, pose: np.ndarray | None = None, material=None) -> None:
        """A list of `Primitive` as `add_primitives`; a trimesh is drawn by an `offscreen.Renderer` of its own
        (see the module docstring)."""
        if isinstance(mesh, (list, tuple)) and all(isinstance(p, Primitive) for p in mesh):
            self.add_primitives(name, list(mesh), pose)
            return
        self._pyrender().add_mesh(name, mesh, smooth=smooth, pose=pose, material=material)
        self._other_names.add(name)

    def material_of(self, name: str):
        return self._pyrender().material_of(name)

    def _pyrender(self):
        if self._other is None:
            from .offscreen import Renderer

            self._other = Renderer(self._fb_dims[0], self._fb_dims[1], self.ambient)
        return self._other

    def set_pose(self, name: str, pose: np.ndarray) -> None:
        """Move the mesh `name` (world_from_mesh, 4x4)."""
        if name in self._other_names:
            self._other.set_pose(name, pose)
        else:
            self._nodes[name].pose = np.asarray(pose, np.float64)

    def remove_mesh(self, name: str) -> None:
        """Forget the mesh `name` (nothing to free once the renderer is closed)."""
        if name in self._other_names:
            self._other_names.discard(name)
            if self._other is not None:
                self._other.remove_mesh(name)
            return
        node = self._nodes.pop(name, None)
        if node is not None and self._egl is not None:
            self._current()
            for p in node.primitives:
                p.delete(self.GL)

    @property
    def names(self) -> list[str]:
        return list(self._nodes) + [n for n in self._other.names] if self._other is not None else list(self._nodes)

    def _routed(self, only: list[str] | None) -> bool:
        """Whether a render of `only` goes to the trimesh meshes' renderer (all its names are there)."""
        if not self._other_names:
            return False
        if only is None:
            raise ValueError("a render of every mesh mixes array and trimesh meshes: name the meshes to draw")
        theirs = [n for n in only if n in self._other_names]
        if theirs and len(theirs) != len(only):
            raise ValueError("one render cannot draw array meshes and trimesh meshes together")
        return bool(theirs)

    # -- renders -------------------------------------------------------------------------------------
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
        multisample: bool = True,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Colour (H, W, 3) uint8 and depth (H, W) float32 (0 = empty), unlit base colours (`flat`); the
        lit (PBR) render is `offscreen.Renderer`'s alone. `multisample=False`: drawn into the single-sample
        buffer, one sample at each pixel's centre (no resolve; a trimesh mesh's render is pyrender's, as is)."""
        if self._routed(only):
            return self._other.render(K, cam_from_world, width, height, only, light, znear, zfar, flat)
        if not flat:
            raise NotImplementedError("ArrayRenderer draws flat and occlusar-shaded renders only")
        color, depth = self._draw(
            K, cam_from_world, width, height, only, znear, zfar, "flat", None, True, multisample=multisample
        )
        return np.ascontiguousarray(color[..., :3]), depth

    def render_rgba(
        self,
        K: np.ndarray,
        cam_from_world: np.ndarray,
        width: int,
        height: int,
        only: list[str] | None = None,
        lambert=(0.45, 0.55),
        znear: float = 0.01,
        zfar: float = 1000.0,
        depth: bool = True,
        colour: bool = True,
    ) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Premultiplied colour + coverage (H, W, 4) uint8 and depth (H, W) float32; see
        `offscreen.Renderer.render_rgba`. `colour=False`: the depth alone is read back (colour None), of the
        same draw (its programs, so the same depth values and driver state)."""
        if self._routed(only):
            out = self._other.render_rgba(
                K, cam_from_world, width, height, only, lambert, znear, zfar, depth or not colour
            )
            return out if colour else (None, out[1])
        if lambert is not None and not hasattr(lambert, "shader_defines"):
            lambert = (float(lambert[0]), float(lambert[1]))
        if not colour:
            return None, self._draw(K, cam_from_world, width, height, only, znear, zfar, "rgba", lambert, True, False)
        return self._draw(K, cam_from_world, width, height, only, znear, zfar, "rgba", lambert, depth)

    def render_rgba_then(
        self,
        K: np.ndarray,
        cam_from_world: np.ndarray,
        width: int,
        height: int,
        only: list[str],
        then: list[str],
        lambert=(0.45, 0.55),
        znear: float = 0.01,
        zfar: float = 1000.0,
        depth: bool = True,
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        """`render_rgba` of `only` (colour (H, W, 4), depth or None) and of `only` + `then` (colour), the
        second drawn over the first's multisample buffer instead of from scratch: `then` with the depth test
        <= (what a render of both gives where `then` is drawn first with <, the same samples). For solid
        meshes (depth masks in `then`); a transparent one or a trimesh mesh renders both from scratch."""
        names = list(only) + list(then)
        if self._routed(names) or any(n in self._nodes and self._nodes[n].transparent for n in names):
            first = self.render_rgba(K, cam_from_world, width, height, only, lambert, znear, zfar, depth)
            return (*first, self.render_rgba(K, cam_from_world, width, height, names, lambert, znear, zfar, False)[0])
        if lambert is not None and not hasattr(lambert, "shader_defines"):
            lambert = (float(lambert[0]), float(lambert[1]))
        rgba, z = self._draw(K, cam_from_world, width, height, only, znear, zfar, "rgba", lambert, depth)
        over = self._draw(K, cam_from_world, width, height, then, znear, zfar, "rgba", lambert, False, over=True)[0]
        return rgba, z, over

    def render_depth(
        self,
        K: np.ndarray,
        cam_from_world: np.ndarray,
        width: int,
        height: int,
        only: list[str] | None = None,
        znear: float = 0.01,
        zfar: float = 1000.0,
        culled: bool = True,
    ) -> np.ndarray:
        """Depth only (H, W) float32 metres along the optical axis, 0 where nothing was drawn. `culled`: every
        back face culled; False: the faces a colour render draws (a double-sided mesh's both sides, a depth
        mask's among them), the same depth as `render_rgba`'s up to rounding, without its shading."""
        if self._routed(only):
            return self._other.render_depth(K, cam_from_world, width, height, only, znear, zfar)
        return self._draw(K, cam_from_world, width, height, only, znear, zfar, "depth", None, True, culled=culled)

    def render_factor(
        self,
        K: np.ndarray,
        cam_from_world: np.ndarray,
        width: int,
        height: int,
        only: list[str],
        maps: FactorMaps,
        znear: float = 0.01,
        zfar: float = 1000.0,
        grey: bool = False,
    ) -> np.ndarray:
        """The shadows' factor (H, W, 3) uint8 (x 255, gamma-encoded; (H, W, 1) with `grey`: the red channel
        alone) of the meshes `only` (the scene's depth masks) looked up in `maps` (`FactorMaps`), 255 where
        nothing is drawn. Drawn without multisampling: each pixel's point is the surface at its centre, as
        a depth render's pixel unprojected. Array meshes only."""
        GL = self.GL
        self._current()
        w, h = int(width), int(height)
        self._resize(w, h)
        key_tex, contact_tex = self._factor_textures(maps)
        GL.glActiveTexture(GL.GL_TEXTURE0)
        GL.glBindTexture(GL.GL_TEXTURE_2D, key_tex)
        GL.glActiveTexture(GL.GL_TEXTURE1)
        GL.glBindTexture(GL.GL_TEXTURE_2D, contact_tex)
        # the single-sample buffer, drawn directly; cleared to 1 (no darkening where nothing is drawn)
        self._draw_nodes(
            K,
            cam_from_world,
            w,
            h,
            only,
            znear,
            zfar,
            "factor" if maps.key is not None else "factor_contact",
            None,
            False,
            self._fb[0],
            (1.0, 1.0, 1.0, 1.0),
            lambda program: self._factor_uniforms(program, maps),
        )
        GL.glBindTexture(GL.GL_TEXTURE_2D, 0)
        GL.glActiveTexture(GL.GL_TEXTURE0)
        GL.glBindTexture(GL.GL_TEXTURE_2D, 0)
        GL.glFlush()
        GL.glDisable(GL.GL_SCISSOR_TEST)
        GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, self._fb[0])
        GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 1)
        if grey:
            out = _read_pixels(GL, w, h, GL.GL_RED, GL.GL_UNSIGNED_BYTE, np.uint8, 1)[..., None]
        else:
            out = _read_pixels(GL, w, h, GL.GL_RGB, GL.GL_UNSIGNED_BYTE, np.uint8, 3)
        GL.check()
        return np.ascontiguousarray(np.flip(out, axis=0))

    def _factor_textures(self, maps: FactorMaps) -> tuple[int, int]:
        """The key and contact textures of `maps` (uploaded at its first render, the previous maps' freed);
        without a key map, a 1 x 1 one of zeros (the same sampler formats: one program state)."""
        held = self._factor_held
        if held is not None and held[0] is maps:
            return held[1]
        if held is not None:
            self.GL.glDeleteTextures(list(held[1]))
        key = maps.key if maps.key is not None else np.zeros((1, 1, 4), np.float32)
        textures = (_upload_float_texture(self.GL, key), _upload_float_texture(self.GL, maps.contact))
        self._factor_held = (maps, textures)
        return textures

    def _factor_uniforms(self, program: _Program, maps: FactorMaps) -> None:
        """The maps' uniforms of a factor program: set once per program and maps (a program keeps its
        uniforms' values; the same maps are drawn every frame of a run)."""
        if program.factor_maps is maps:
            return
        program.factor_maps = maps
        GL = self.GL

        def camera(prefix: str, K, cfw, side: int) -> None:
            _matrix(GL, program.location(GL, f"{prefix}_from_world"), np.asarray(cfw, np.float64))
            k = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2]], np.float64) / side
            GL.glUniform4f(program.location(GL, f"{prefix}_k"), *k)

        has_key = maps.key is not None
        GL.glUniform1i(program.location(GL, "has_key"), int(has_key))
        if has_key:
            camera("key", maps.key_K, maps.key_cam_from_world, maps.key.shape[0])
        camera("contact", maps.contact_K, maps.contact_cam_from_world, maps.contact.shape[0])
        GL.glUniform1i(program.location(GL, "key_tex"), 0)
        GL.glUniform1i(program.location(GL, "contact_tex"), 1)
        GL.glUniform1f(program.location(GL, "object_size"), float(maps.object_size))
        GL.glUniform1f(program.location(GL, "inv_gamma"), 1.0 / float(maps.gamma))

    def _current(self) -> None:
        self._egl.make_current()  # another renderer's context may be the current one (Mesa: cheap if not)

    def _resize(self, w: int, h: int) -> None:
        """The framebuffers at least w x h (grown, never shrunk), scissored to the w x h corner."""
        GL = self.GL
        if self._fb is None or w > self._fb_dims[0] or h > self._fb_dims[1]:
            grown = (max(w, self._fb_dims[0]), max(h, self._fb_dims[1])) if self._fb is not None else (w, h)
            if self._fb is not None:
                GL.glDeleteFramebuffers(2, [self._fb[0], self._fb[3]])
                GL.glDeleteRenderbuffers(4, [self._fb[1], self._fb[2], self._fb[4], self._fb[5]])
            cb, db = GL.glGenRenderbuffers(2)
            GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, cb)
            GL.glRenderbufferStorage(GL.GL_RENDERBUFFER, GL.GL_RGBA, *grown)
            GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, db)
            GL.glRenderbufferStorage(GL.GL_RENDERBUFFER, GL.GL_DEPTH_COMPONENT24, *grown)
            fb = GL.glGenFramebuffers(1)
            GL.glBindFramebuffer(GL.GL_DRAW_FRAMEBUFFER, fb)
            GL.glFramebufferRenderbuffer(GL.GL_DRAW_FRAMEBUFFER, GL.GL_COLOR_ATTACHMENT0, GL.GL_RENDERBUFFER, cb)
            GL.glFramebufferRenderbuffer(GL.GL_DRAW_FRAMEBUFFER, GL.GL_DEPTH_ATTACHMENT, GL.GL_RENDERBUFFER, db)
            cbm, dbm = GL.glGenRenderbuffers(2)
            GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, cbm)
            GL.glRenderbufferStorageMultisample(GL.GL_RENDERBUFFER, 4, GL.GL_RGBA, *grown)
            GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, dbm)
            GL.glRenderbufferStorageMultisample(GL.GL_RENDERBUFFER, 4, GL.GL_DEPTH_COMPONENT24, *grown)
            fbm = GL.glGenFramebuffers(1)
            GL.glBindFramebuffer(GL.GL_DRAW_FRAMEBUFFER, fbm)
            GL.glFramebufferRenderbuffer(GL.GL_DRAW_FRAMEBUFFER, GL.GL_COLOR_ATTACHMENT0, GL.GL_RENDERBUFFER, cbm)
            GL.glFramebufferRenderbuffer(GL.GL_DRAW_FRAMEBUFFER, GL.GL_DEPTH_ATTACHMENT, GL.GL_RENDERBUFFER, dbm)
            self._fb, self._fb_dims = (fb, cb, db, fbm, cbm, dbm), grown
        GL.glEnable(GL.GL_SCISSOR_TEST)
        GL.glScissor(0, 0, w, h)

    def _program(self, gp: _GpuPrimitive, kind: str, lambert) -> _Program:
        """The program of a primitive for a render kind ("rgba" / "flat": occlusar's shader, "depth")."""
        if kind in ("depth", "factor", "factor_contact"):
            key = (kind, gp.locations["INST_M_LOC"])
        else:
            key = (kind, tuple(sorted(gp.locations.items())), _shading_key(lambert))
        program = self._programs.get(key)
        if program is None:
            defines = {k: v for k, v in gp.locations.items() if k != "HAS_BASE_COLOR_TEX"}
            # pyrender's defines for a scene without lights, in its order (they name nothing in these shaders)
            defines.update(MAX_DIRECTIONAL_LIGHTS=0, MAX_SPOT_LIGHTS=0, MAX_POINT_LIGHTS=0)
            if kind == "depth":
                vs, fs = "mesh_depth.vert", "mesh_depth.frag"
            elif kind in ("factor", "factor_contact"):
                vs, fs = "factor.vert", "factor.frag"
                if kind == "factor_contact":  # no key map: its lookup compiled out (llvmpipe runs both sides)
                    defines["CONTACT_ONLY"] = 1
            else:
                vs, fs = "shaded.vert", "shaded.frag"
                if "HAS_BASE_COLOR_TEX" in gp.locations:
                    defines["HAS_BASE_COLOR_TEX"] = 1
                defines["USE_METALLIC_MATERIAL"] = 1
                if hasattr(lambert, "shader_defines"):
                    defines.update(OCCLUSAR_LIT=1, **lambert.shader_defines())
                elif lambert is not None:
                    defines.update(
                        OCCLUSAR_LAMBERT=1, OCCLUSAR_AMBIENT=f"{lambert[0]:.6f}", OCCLUSAR_KEY=f"{lambert[1]:.6f}"
                    )
            program = self._programs[key] = _Program(
                self.GL, _preprocess(_source(vs), defines), _preprocess(_source(fs), defines)
            )
        return program

    def _draw(
        self,
        K,
        cam_from_world,
        w,
        h,
        only,
        znear,
        zfar,
        kind,
        lambert,
        want_depth,
        want_colour=True,
        over=False,
        multisample=True,
        culled=True,
    ):
        """`over`: drawn over the multisample buffer's last draw (not cleared), with the depth test <=;
        `multisample=False`: drawn into the single-sample buffer and read from it (no resolve); `culled`
        (a depth render): every back face culled, else as in a colour render."""
        self._current()
        w, h = int(w), int(h)
        self._resize(w, h)
        self._draw_nodes(
            K,
            cam_from_world,
            w,
            h,
            only,
            znear,
            zfar,
            kind,
            lambert,
            over,
            self._fb[3 if multisample else 0],
            culled=culled,
        )
        GL = self.GL
        GL.glFlush()
        out = self._read(w, h, znear, zfar, kind == "depth" or not want_colour, want_depth, multisample)
        GL.check()
        return out

    def _draw_nodes(
        self,
        K,
        cam_from_world,
        w,
        h,
        only,
        znear,
        zfar,
        kind,
        lambert,
        over,
        framebuffer,
        clear=(0.0, 0.0, 0.0, 0.0),
        uniforms=None,
        culled=True,
    ) -> None:
        """Draw the meshes `only` (None: all) into `framebuffer` (w x h): solid then transparent, each
        farthest first (ties in insertion order), with `kind`'s programs; `over`: not cleared, the depth test
        <= (else cleared to `clear`, <); `uniforms(program)`: a program's own uniforms, set once per draw;
        `culled=False`: a depth render culls the back faces a colour render culls, not every one."""
        GL = self.GL
        GL.glBindFramebuffer(GL.GL_DRAW_FRAMEBUFFER, framebuffer)
        GL.glViewport(0, 0, w, h)
        GL.glEnable(GL.GL_DEPTH_TEST)
        GL.glDepthMask(GL.GL_TRUE)
        GL.glDepthFunc(GL.GL_LEQUAL if over else GL.GL_LESS)
        GL.glDepthRange(0.0, 1.0)
        GL.glClearColor(*clear)
        if not over:
            GL.glClear(GL.GL_COLOR_BUFFER_BIT | GL.GL_DEPTH_BUFFER_BIT)
        GL.glEnable(GL.GL_MULTISAMPLE)
        pose_gl = opengl_from_opencv_pose(invert(cam_from_world))
        V = np.linalg.inv(pose_gl)
        P = _projection(K, w, h, znear, zfar)
        cam_pos = pose_gl[:3, 3]
        wanted = None if only is None else set(only)
        solid, trans = [], []
        for node in self._nodes.values():
            if wanted is None or node.name in wanted:
                (trans if node.transparent else solid).append((-np.linalg.norm(node.pose[:3, 3] - cam_pos), node))
        solid.sort(key=lambda e: e[0])
        trans.sort(key=lambda e: e[0])
        depth_only = kind == "depth"
        ready: set[int] = set()
        for _, node in solid + trans:
            for gp in node.primitives:
                program = self._program(gp, kind, lambert)
                GL.glUseProgram(program.id)
                if id(program) not in ready:
                    _matrix(GL, program.location(GL, "V"), V)
                    _matrix(GL, program.location(GL, "P"), P)
                    loc = program.location(GL, "cam_pos")
                    if loc != -1:
                        GL.glUniform3f(loc, *cam_pos)
                    if uniforms is not None:
                        uniforms(program)
                    ready.add(id(program))
                self._draw_primitive(GL, program, gp, node.pose, depth_only or kind.startswith("factor"), culled)
        GL.glUseProgram(0)

    @staticmethod
    def _draw_primitive(
        GL, program: _Program, gp: _GpuPrimitive, pose: np.ndarray, depth_only: bool, culled: bool = True
    ) -> None:
        _matrix(GL, program.location(GL, "M"), pose)
        GL.glBindVertexArray(gp.vao)
        prim = gp.prim
        if not depth_only:
            if gp.texture is not None:
                GL.glActiveTexture(GL.GL_TEXTURE0)
                GL.glBindTexture(GL.GL_TEXTURE_2D, gp.texture)
                loc = program.location(GL, "material.base_color_texture")
                if loc != -1:
                    GL.glUniform1i(loc, 0)
            loc = program.location(GL, "material.base_color_factor")
            if loc != -1:
                GL.glUniform4f(loc, *np.asarray(prim.base_color, np.float32))
            GL.glEnable(GL.GL_BLEND)
            if prim.blend:  # colour "over"; alpha accumulated as "over" too (see compat)
                GL.glBlendFuncSeparate(GL.GL_SRC_ALPHA, GL.GL_ONE_MINUS_SRC_ALPHA, GL.GL_ONE, GL.GL_ONE_MINUS_SRC_ALPHA)
            else:
                GL.glBlendFunc(GL.GL_ONE, GL.GL_ZERO)
            GL.glPolygonMode(GL.GL_FRONT_AND_BACK, GL.GL_FILL)
            if prim.double_sided:
                GL.glDisable(GL.GL_CULL_FACE)
            else:
                GL.glEnable(GL.GL_CULL_FACE)
                GL.glCullFace(GL.GL_BACK)
        else:
            if culled or not prim.double_sided:
                GL.glEnable(GL.GL_CULL_FACE)
            else:
                GL.glDisable(GL.GL_CULL_FACE)
            GL.glEnable(GL.GL_BLEND)
            GL.glCullFace(GL.GL_BACK)
            GL.glBlendFunc(GL.GL_ONE, GL.GL_ZERO)
            GL.glPolygonMode(GL.GL_FRONT_AND_BACK, GL.GL_FILL)
        GL.glDisable(GL.GL_PROGRAM_POINT_SIZE)
        if prim.indices is not None:
            draw = GL.raw("GL_3_1", "glDrawElementsInstanced")  # PyOpenGL's wrapper converts the offset
            draw(GL.GL_TRIANGLES, gp.count, GL.GL_UNSIGNED_INT, ctypes.c_void_p(0), 1)
        else:
            GL.glDrawArraysInstanced(GL.GL_TRIANGLES, 0, gp.count, 1)
        GL.glBindVertexArray(0)

    def _read(self, w: int, h: int, znear: float, zfar: float, depth_only: bool, want_depth: bool, multisample=True):
        """The multisample buffer's w x h corner resolved and read back: colour (h, w, 4) uint8 (None for a
        depth-only render) and depth linearised as pyrender does it (None unless asked for);
        `multisample=False`: the single-sample buffer's, drawn directly, read as it is."""
        GL = self.GL
        if multisample:
            GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, self._fb[3])
            GL.glBindFramebuffer(GL.GL_DRAW_FRAMEBUFFER, self._fb[0])
            if not depth_only:  # a depth-only render's colour is never read: not resolved either
                GL.glBlitFramebuffer(0, 0, w, h, 0, 0, w, h, GL.GL_COLOR_BUFFER_BIT, GL.GL_LINEAR)
            if want_depth or depth_only:
                GL.glBlitFramebuffer(0, 0, w, h, 0, 0, w, h, GL.GL_DEPTH_BUFFER_BIT, GL.GL_NEAREST)
        GL.glDisable(GL.GL_SCISSOR_TEST)
        GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, self._fb[0])
        depth = None
        if want_depth or depth_only:
            GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 1)
            d = np.flip(_read_pixels(GL, w, h, GL.GL_DEPTH_COMPONENT, GL.GL_FLOAT, np.float32, 1), axis=0)
            depth = _linear_depth(d, znear, zfar)
        if depth_only:
            return depth
        GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 1)
        color = np.ascontiguousarray(
            np.flip(_read_pixels(GL, w, h, GL.GL_RGBA, GL.GL_UNSIGNED_BYTE, np.uint8, 4), axis=0)
        )
        return color, depth

    def _warm_up(self, lambert, more=()) -> None:
        """Draw a triangle with an object's layout and one with a depth mask's, in each kind of render the
        compositor asks for first (see `prepare`), and in colour renders shaded by each of `more` (other
        `lambert` values: a light's shaders; a `FactorMaps`: the shadows' factor on the depth mask), then
        forget them."""
        tri = np.array([[-4.0, -4.0, 1.0], [4.0, -4.0, 1.0], [0.0, 4.0, 1.0]], np.float32)
        normals = np.tile(np.array([0.0, 0.0, -1.0], np.float32), (3, 1))
        self.add_primitives("warm:object", [Primitive(tri, normals=normals, base_color=np.ones(4, np.float32))])
        self.add_primitives("warm:mask", [depth_mask_primitive(tri * [1, 1, 2], np.array([[0, 1, 2]]))])
        names = ["warm:object", "warm:mask"]
        # tiny draws: llvmpipe generates each pipeline state's code at its first draw, whatever its size (a
        # draw over the whole framebuffer costs more, and the first frame's renders no less after it)
        K = np.array([[16.0, 0.0, 8.0], [0.0, 16.0, 8.0], [0.0, 0.0, 1.0]])
        for depth in (True, False):
            self.render_rgba(K, np.eye(4), 16, 16, only=names, lambert=lambert, znear=0.01, zfar=100.0, depth=depth)
        for shading in more:  # the same draws in other programs: one each (the reads and resolves are made)
            if isinstance(shading, FactorMaps):  # the shadows' factor on the scene's depth masks
                self.render_factor(K, np.eye(4), 16, 16, ["warm:mask"], shading, znear=0.01, zfar=100.0)
                continue
            self.render_rgba(K, np.eye(4), 16, 16, only=names, lambert=shading, znear=0.01, zfar=100.0)
        self.render_depth(K, np.eye(4), 16, 16, only=names, znear=0.01, zfar=100.0)
        for name in names:
            self.remove_mesh(name)

    def close(self) -> None:
        if self._other is not None:  # its context only: the process's EGL display is this renderer's too
            try:
                self._other.close(keep_display=True)
            except TypeError:
                self._other.close()
            self._other = None
        self._other_names.clear()
        if self._egl is not None:
            self._egl.close()
            self._egl = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


_PREPARED: dict = {}


def prepare(width: int, height: int, lambert=(0.45, 0.55), more=()) -> None:
    """Start making an `ArrayRenderer` (framebuffer width x height) in a thread of its own, for
    `take_prepared` to hand over. `more`: other shadings (`lambert` values: a light's `ShaderLight`s; a
    `FactorMaps`, for `render_factor`'s program) whose programs are made and drawn there too (else at the
    run's first draw in them, on its clock).

    The thread imports OpenGL, initialises EGL and Mesa's rasteriser, links the programs of an object
    (normals, `lambert` shading) and of a depth mask, and draws each once (a tiny colour + depth render
    and a depth-only one), so that the driver's code for them is generated (llvmpipe compiles each
    pipeline state at its first draw); then it releases the context. Most of that is native code outside
    the GIL: it overlaps what the calling thread does meanwhile (reading the inputs, loading the tracker)
    instead of delaying the first frame. Once per process; a renderer nobody takes is never used.
    """
    import threading
    from concurrent.futures import Future

    if "future" in _PREPARED:
        return
    future: Future = Future()
    jobs = _PREPARED["jobs"] = _Jobs()
    _PREPARED["future"] = future

    def work():
        from ..thread_names import name_native

        name_native()
        r = None
        try:
            r = ArrayRenderer(width, height)
            jobs.run(r)  # those asked for by now first: their work in other threads overlaps the warm-up
            r._warm_up(lambert, more)
            jobs.run(r, last=True)
            r._egl.release()
            future.set_result(r)
        except BaseException as e:  # no EGL here, or a driver error: `take_prepared` makes one itself
            jobs.run(None, last=True)
            future.set_exception(e)

    threading.Thread(target=work, name="gl-prepare", daemon=True).start()


def on_prepared(job) -> bool:
    """Have `job(renderer)` run in `prepare`'s thread, its context current, on the renderer it is making,
    before `take_prepared` hands that over: right after the renderer is made when asked for by then, else
    once its programs are warmed up (`job(None)` if it cannot be made). True when taken; False where no
    renderer is being prepared (none asked for, or already handed over): the caller does the work itself.
    The job removes what it adds and raises nothing (an exception is dropped). A depth render there is
    the run's renderer's own: the same driver state, programs and pixels, without a second GL context
    (whose first draws generate their code again) or a wait on the run's GL thread."""
    jobs = _PREPARED.get("jobs")
    return jobs is not None and jobs.add(job)


class _Jobs:
    """`on_prepared`'s jobs of one `prepare`: taken until its last `run`."""

    def __init__(self):
        import threading

        self.lock, self.todo, self.open = threading.Lock(), [], True

    def add(self, job) -> bool:
        with self.lock:
            if self.open:
                self.todo.append(job)
            return self.open

    def run(self, renderer, last: bool = False) -> None:
        while True:
            with self.lock:
                todo, self.todo = self.todo, []
                if last and not todo:
                    self.open = False
            if not todo:
                return
            for job in todo:
                try:
                    job(renderer)
                except Exception:  # the job's own fallback covers it
                    pass


def take_prepared() -> ArrayRenderer | None:
    """The renderer `prepare` made (waited for, made current in the calling thread), or None."""
    _PREPARED.pop("jobs", None)
    future = _PREPARED.pop("future", None)
    if future is None:
        return None
    try:
        r = future.result()
    except Exception:
        return None
    r._current()
    return r


class _UncheckedGL:
    """PyOpenGL's `OpenGL.GL` for this renderer's own calls, without the glGetError PyOpenGL makes after
    every call (~3.5 us each, ~240 calls a composited frame): an entry point that is a plain ctypes function
    is a copy of it without that check; wrappers, constants and the rest are PyOpenGL's own. `check()`
    makes the check once, after each render, so an error still raises. PyOpenGL's functions themselves
    (pyrender's) keep their checks: the check is an attribute of each function object, and the copies are
    this namespace's alone."""

    def __init__(self, GL):
        self._GL = GL

    def __getattr__(self, name: str):
        value = _without_check(getattr(self._GL, name))
        setattr(self, name, value)  # looked up once
        return value

    def raw(self, module: str, name: str):
        """The entry point `name` of `OpenGL.raw.GL.VERSION.<module>` (no argument conversion), unchecked."""
        key = f"raw:{name}"
        f = self.__dict__.get(key)
        if f is None:
            import importlib

            f = _without_check(getattr(importlib.import_module(f"OpenGL.raw.GL.VERSION.{module}"), name))
            self.__dict__[key] = f
        return f

    def check(self) -> None:
        """Raise PyOpenGL's GLError if a call since the last check failed."""
        err = self.glGetError()
        if err != self._GL.GL_NO_ERROR:
            from OpenGL.error import GLError

            raise GLError(err, (), description=f"OpenGL error 0x{err:04x} in a render")


def _without_check(f):
    """PyOpenGL's entry point `f` as a new ctypes function of the same signature and address without the
    error check; anything else (a wrapper that converts arrays, a constant) as it is.

    An entry point is either a ctypes function, or (most of `OpenGL.GL`'s) a placeholder that PyOpenGL
    resolves at its first call with a current context (`_NullFunctionPointer.load`): that is resolved
    here the same way, with no error checker."""
    from OpenGL.platform import PLATFORM, baseplatform

    if isinstance(f, ctypes._CFuncPtr):
        g = type(f)(ctypes.cast(f, ctypes.c_void_p).value)
        g.argtypes, g.restype = f.argtypes, f.restype
        return g
    if type(f).__mro__[1] is baseplatform._NullFunctionPointer:  # not a deprecated one
        try:
            return PLATFORM.constructFunction(
                f.__name__, f.DLL, resultType=f.restype, argTypes=f.argtypes, doc=f.doc, argNames=f.argNames,
                extension=f.extension, error_checker=None,
            )  # fmt: skip
        except AttributeError:  # not in this driver: PyOpenGL's placeholder raises when called
            return f
    return f


def _matrix(GL, loc: int, m: np.ndarray) -> None:
    """A mat4 uniform from a (4, 4) row-major matrix (as float32), through the raw entry point with a
    pointer: PyOpenGL's wrapper converts the array at every call (about 8x the cost)."""
    if loc != -1:
        m = np.ascontiguousarray(m, np.float32)
        GL.raw("GL_2_0", "glUniformMatrix4fv")(loc, 1, GL.GL_TRUE, m.ctypes.data_as(ctypes.POINTER(ctypes.c_float)))


def _read_pixels(GL, w: int, h: int, fmt: int, kind: int, dtype, channels: int) -> np.ndarray:
    """glReadPixels of the bound read framebuffer's w x h corner into a new (h, w[, channels]) array,
    bottom row first (the raw entry point: PyOpenGL's wrapper copies through bytes)."""
    out = np.empty((h, w, channels) if channels > 1 else (h, w), dtype)
    GL.raw("GL_1_0", "glReadPixels")(0, 0, w, h, fmt, kind, ctypes.c_void_p(out.ctypes.data))
    return out


def _projection(K: np.ndarray, w: int, h: int, znear: float, zfar: float) -> np.ndarray:
    """pyrender's IntrinsicsCamera projection (4, 4) for a w x h viewport (COLMAP pixel convention)."""
    P = np.zeros((4, 4))
    P[0][0] = 2.0 * K[0, 0] / w
    P[1][1] = 2.0 * K[1, 1] / h
    P[0][2] = 1.0 - 2.0 * K[0, 2] / w
    P[1][2] = 2.0 * K[1, 2] / h - 1.0
    P[3][2] = -1.0
    P[2][2] = (zfar + znear) / (znear - zfar)
    P[2][3] = (2 * zfar * znear) / (znear - zfar)
    return P


def _linear_depth(d: np.ndarray, z_near: float, z_far: float) -> np.ndarray:
    """A depth buffer (h, w) in [0, 1] as metres along the optical axis (pyrender's float32 arithmetic);
    0 where nothing was drawn."""
    inf = d == 1.0
    d = 2.0 * d - 1.0
    with np.errstate(divide="ignore", invalid="ignore"):
        lin = (2.0 * z_near * z_far) / (z_far + z_near - d * (z_far - z_near))
    return np.where(inf, np.float32(0.0), lin).astype(np.float32, copy=False)


def _shading_key(lambert):
    """What selects occlusar's program besides the primitive, hashable (None = unlit)."""
    if lambert is None:
        return None
    if hasattr(lambert, "shader_defines"):
        key = getattr(lambert, "defines_key", None)
        return key if key is not None else tuple(sorted(lambert.shader_defines().items()))
    return (float(lambert[0]), float(lambert[1]))
