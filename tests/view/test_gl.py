"""The array renderer (occlusar.view.gl.ArrayRenderer) draws exactly what the pyrender renderer draws, and
the readers that feed it (plain OBJ, binary PLY) match trimesh or step aside."""

import numpy as np
import pytest
import trimesh

from occlusar.geometry import cam_from_world_looking_at
from occlusar.render.composite import OcclusionRenderer
from occlusar.render.obj_arrays import read_plain_obj
from occlusar.render.ply_arrays import read_plain_ply
from occlusar.view import gl
from occlusar.view.offscreen import Renderer
from tests.gl_scene import objects_and_real

W, H = 96, 72
K = np.array([[80.0, 0, 48.0], [0, 80.0, 36.0], [0, 0, 1]])


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return objects_and_real(tmp_path_factory.mktemp("objs"))


def test_plain_obj_gives_pyrenders_arrays_and_no_trimesh_scene(scene):
    objects, _ = scene
    for o in objects:
        assert o.primitives is not None and o._scene is None
        pr = gl_primitive = o.primitives[0]
        from occlusar.view.compat import import_pyrender

        ref = import_pyrender().Mesh.from_trimesh(o.scene.dump()[0], smooth=False).primitives[0]
        assert np.array_equal(gl_primitive.positions, ref.positions.astype(np.float32))
        assert np.array_equal(pr.normals, ref.normals.astype(np.float32))
        assert np.array_equal(pr.base_color, ref.material.baseColorFactor)
        assert np.array_equal(o._bounds(), np.asarray(o.scene.bounds))


def test_array_renderer_draws_the_pyrender_renderers_pixels(scene):
    """render_occluded (one pass with depth masks), render (colour + depth, then scene depth), unlit colour:
    every pixel and depth equal, from four poses."""
    objects, real = scene
    a = OcclusionRenderer(K, W, H, objects, real, chunk_faces=200)
    b = OcclusionRenderer(K, W, H, objects, real, renderer=Renderer(W, H), chunk_faces=200)
    assert isinstance(a.renderer, gl.ArrayRenderer) and len(a.scene_chunks) > 1
    try:
        drawn = 0
        for eye in ([1.6, -1.4, 1.0], [-1.2, -1.5, 0.6], [0.2, 1.8, 1.4], [1.9, 0.3, 0.4]):
            cfw = cam_from_world_looking_at(eye, [0.0, 0.0, 0.2])
            for pa, pb in zip(a.render_occluded(cfw), b.render_occluded(cfw), strict=True):
                assert pa.roi == pb.roi
                assert np.array_equal(pa.rgb, pb.rgb) and np.array_equal(pa.alpha, pb.alpha)
                assert np.array_equal(pa.depth, pb.depth)
                drawn += np.count_nonzero(pa.alpha)
            la, lb = a.render(cfw), b.render(cfw)
            for f in ("rgb", "alpha", "depth", "real_depth"):
                assert np.array_equal(getattr(la, f), getattr(lb, f)), f
            ca, za = a.renderer.render_rgba(K, cfw, W, H, only=a.names, lambert=None, znear=a.znear, zfar=a.zfar)
            cb, zb = b.renderer.render_rgba(K, cfw, W, H, only=a.names, lambert=None, znear=a.znear, zfar=a.zfar)
            assert np.array_equal(ca, cb) and np.array_equal(za, zb)
        assert drawn > 1000
    finally:
        a.close()
        b.close()


def test_prepared_renderer_is_handed_over_once_and_draws_the_same(scene):
    objects, real = scene
    gl.prepare(W, H)
    a = OcclusionRenderer(K, W, H, objects, real)
    assert gl.take_prepared() is None  # taken by the compositor above
    b = OcclusionRenderer(K, W, H, objects, real)
    try:
        cfw = cam_from_world_looking_at([1.6, -1.4, 1.0], [0.0, 0.0, 0.2])
        (pa,), (pb,) = a.render_occluded(cfw), b.render_occluded(cfw)
        assert np.count_nonzero(pa.alpha) > 100
        assert np.array_equal(pa.rgb, pb.rgb) and np.array_equal(pa.alpha, pb.alpha)
    finally:
        a.close()
        b.close()


def test_trimesh_meshes_go_to_a_renderer_of_their_own(scene):
    objects, _ = scene
    r = gl.ArrayRenderer(W, H)
    try:
        r.add_primitives("ball", objects[0].primitives)
        r.add_mesh("plate", trimesh.creation.box((1, 1, 0.1)))
        cfw = cam_from_world_looking_at([0.0, -2.0, 1.5], [0.0, 0.0, 0.0])
        rgb, depth = r.render(K, cfw, W, H, only=["plate"], flat=True)
        assert np.count_nonzero(depth) > 500 and rgb.shape == (H, W, 3)
        assert np.count_nonzero(r.render_depth(K, cfw, W, H, only=["ball"])) > 100
        with pytest.raises(ValueError):
            r.render_depth(K, cfw, W, H, only=["ball", "plate"])
    finally:
        r.close()


@pytest.mark.parametrize(
    "change",
    [
        lambda obj, mtl: (obj, mtl + "map_Kd tex.png\n"),  # a texture
        lambda obj, mtl: (obj, mtl.replace("d 1", "d 0.5")),  # transparency
        lambda obj, mtl: (obj.replace("f 1 2 3", "f 1 2 3 4"), mtl),  # a polygon
        lambda obj, mtl: (obj.replace("v 0", "v 0 0.5 0.5 0.5 ", 1), mtl),  # vertex colours
        lambda obj, mtl: (obj.replace("mtllib m.mtl", "mtllib missing.mtl"), mtl),
        lambda obj, mtl: (obj + "o second\nf 1 2 3\n", mtl),  # a second object
    ],
)
def test_plain_obj_reader_steps_aside_for_what_it_does_not_read(tmp_path, change):
    obj = "mtllib m.mtl\no a\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nusemtl m\nf 1 2 3\nf 2 4 3\n"
    mtl = "newmtl m\nKd 0.5 0.5 0.5\nd 1\n"
    assert read_plain_obj(_files(tmp_path, obj, mtl)) is not None
    obj, mtl = change(obj, mtl)
    assert read_plain_obj(_files(tmp_path, obj, mtl)) is None


def _files(folder, obj, mtl):
    (folder / "m.mtl").write_text(mtl)
    (folder / "a.obj").write_text(obj)
    return folder / "a.obj"


def test_plain_ply_reads_what_trimesh_writes(tmp_path):
    m = trimesh.creation.icosphere(1)
    m.export(tmp_path / "s.ply")
    got = read_plain_ply(tmp_path / "s.ply")
    ref = trimesh.load(tmp_path / "s.ply", force="mesh", process=False)
    assert np.array_equal(got.vertices, ref.vertices) and np.array_equal(got.faces, ref.faces)
    assert np.array_equal(got.bounds, ref.bounds) and np.isclose(got.area, ref.area)
    m.export(tmp_path / "a.ply", encoding="ascii")
    assert read_plain_ply(tmp_path / "a.ply") is None  # not binary: trimesh reads it


def test_renderer_calls_skip_pyopengls_check_but_errors_still_raise():
    from OpenGL import GL
    from OpenGL.error import GLError

    r = gl.ArrayRenderer(W, H)
    try:
        quiet = r.GL.glEnable
        assert quiet is not GL.glEnable and quiet.errcheck is None
        r.GL.glEnable(0x7FFF)  # an invalid capability: GL_INVALID_ENUM, not raised by the call itself
        with pytest.raises(GLError):
            r.GL.check()
        r.GL.check()  # the error was read: none left
        with pytest.raises(GLError):
            GL.glEnable(0x7FFF)  # PyOpenGL's own entry point (pyrender's) still checks every call
    finally:
        r.close()
