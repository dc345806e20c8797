"""The offscreen renderer (occlusar.view.offscreen.Renderer): metric depth in OpenCV camera axes,
the compositor's ambient + key-light shading, and depth-mask meshes drawn in the same pass."""

import numpy as np
import trimesh

from occlusar.geometry import se3
from occlusar.view.offscreen import Renderer


def test_depth_of_box_face_is_metric():
    r = Renderer(64, 48)
    r.add_mesh("box", trimesh.creation.box((1, 1, 1)))
    K = np.array([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]])
    depth = r.render_depth(K, se3(np.eye(3), [0, 0, 3]), 64, 48)
    assert abs(depth[24, 32] - 2.5) < 1e-3
    assert depth[0, 0] == 0
    # a box shifted right in the world appears to the right in the image (x right, OpenCV axes)
    r.remove_mesh("box")
    r.add_mesh("box", trimesh.creation.box((0.2, 0.2, 0.2)), pose=se3(np.eye(3), [0.5, 0.3, 0]))
    depth = r.render_depth(K, se3(np.eye(3), [0, 0, 3]), 64, 48)
    ys, xs = np.nonzero(depth)
    assert abs(xs.mean() - (32 + 50 * 0.5 / 2.9)) < 1.5 and abs(ys.mean() - (24 + 50 * 0.3 / 2.9)) < 1.5
    r.close()


def _plane(normal_tilt_deg: float, color):
    """A 2 x 2 square at z = 0 (facing +z) tilted about the y axis, with one base colour."""
    import math

    m = trimesh.creation.box((2.0, 2.0, 1e-3))
    a = math.radians(normal_tilt_deg)
    R = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    m.apply_transform(se3(R, [0, 0, 0]))
    m.visual.face_colors = color
    return m


def test_compositor_shading_is_ambient_plus_key_light_from_the_camera():
    """render_rgba: base x (ambient + key x |cos|); a face looking at the camera shows its base colour."""
    r = Renderer(64, 48)
    K = np.array([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]])
    from scipy.spatial.transform import Rotation

    G = se3(Rotation.from_euler("xyz", [50, -30, 20], degrees=True).as_matrix(), [0.3, -0.2, 0.1])
    # camera at z = +3 looking down -z at the square; the whole set moved by G (no world axis is special)
    cfw = se3(np.diag([1.0, -1.0, -1.0]), [0, 0, 3]) @ np.linalg.inv(G)
    base = np.array([200, 100, 40])
    for tilt, ambient, key in [(0, 0.45, 0.55), (60, 0.45, 0.55), (60, 0.2, 0.3)]:
        r.add_mesh("sq", _plane(tilt, [*base, 255]), pose=G)
        rgba, depth = r.render_rgba(K, cfw, 64, 48, lambert=(ambient, key))
        expect = base * (ambient + key * np.cos(np.radians(tilt)))
        assert np.all(np.abs(rgba[24, 32, :3].astype(float) - expect) <= 2.0), (tilt, rgba[24, 32], expect)
        assert rgba[24, 32, 3] == 255 and (tilt != 0 or abs(depth[24, 32] - 3.0) < 1e-2)
        unlit, _ = r.render_rgba(K, cfw, 64, 48, lambert=None)
        assert np.all(np.abs(unlit[24, 32, :3].astype(int) - base) <= 1)
        r.remove_mesh("sq")
    r.close()


def test_depth_mask_in_the_same_pass_writes_transparent_black_and_hides_what_is_behind():
    r = Renderer(64, 48)
    K = np.array([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]])
    cfw = se3(np.diag([1.0, -1.0, -1.0]), [0, 0, 3])
    r.add_mesh("virtual", _plane(0, [30, 200, 30, 255]))  # z = 0, 3 from the camera
    mask = trimesh.creation.box((1.0, 1.0, 1e-3), transform=se3(np.eye(3), [0.5, 0, 1.0]))  # nearer, right half
    r.add_depth_mask("real", mask)
    rgba, _ = r.render_rgba(K, cfw, 64, 48)
    assert tuple(rgba[24, 40]) == (0, 0, 0, 0)  # behind the mask: nothing drawn, background untouched
    assert rgba[24, 20, 3] == 255 and rgba[24, 20, 1] > 150  # beside it: the virtual square
    r.close()


def test_renders_at_changing_sizes_and_poses_equal_a_fresh_renderer_s():
    """One renderer drawing patches of several sizes and poses in turn (its framebuffer grown, not re-made,
    the camera node moved, not re-added) gives the same colour, coverage and depth, bit for bit, as a new
    renderer for each patch."""
    box = trimesh.creation.box((1.0, 0.6, 0.8))
    box.visual.face_colors = [180, 90, 30, 255]
    wall = trimesh.creation.box((3.0, 3.0, 0.05))
    jobs = []
    for k, (w, h) in enumerate([(64, 32), (96, 64), (32, 32), (96, 64), (64, 96), (64, 32)]):
        K = np.array([[70.0, 0, w / 2 - 3], [0, 70.0, h / 2 + 2], [0, 0, 1]])
        jobs.append((K, se3(np.eye(3), [0.05 * k, -0.03 * k, 3.0 + 0.1 * k]), w, h, k % 2 == 0))

    def draw(r, K, cfw, w, h, with_wall):
        only = ["box"] + (["wall"] if with_wall else [])
        rgba, depth = r.render_rgba(K, cfw, w, h, only=only, znear=0.1, zfar=20.0)
        return rgba, depth, r.render_depth(K, cfw, w, h, only=["box"], znear=0.1, zfar=20.0)

    def scene(r):
        r.add_mesh("box", box)
        r.add_depth_mask("wall", wall, pose=se3(np.eye(3), [0.4, 0.0, 0.3]))

    expected = []
    for job in jobs:  # one renderer at a time (pyrender's EGL contexts do not outlive each other's deletion)
        fresh = Renderer(job[2], job[3])
        scene(fresh)
        expected.append(draw(fresh, *job))
        fresh.close()
    one = Renderer(64, 48)
    scene(one)
    for job, want in zip(jobs, expected, strict=True):
        got = draw(one, *job)
        for a, b in zip(got, want, strict=True):
            assert a.shape == b.shape and np.array_equal(a, b)
        assert got[0][..., 3].any() and (got[0][..., 3] == 0).any()  # the box in view, partly hidden
    one.close()


def test_lean_forward_pass_draws_what_pyrender_s_own_pass_draws():
    """The renderer's own FLAT / depth-only pass (`_LeanForwardPass`) against pyrender's: two objects at
    different distances, one half transparent, and a depth mask, lit and unlit, bit for bit; a colour
    render without depth gives the same colour and None."""
    import pyrender

    near = trimesh.creation.box((0.6, 0.6, 0.6))
    near.visual.face_colors = [200, 40, 40, 128]
    far = trimesh.creation.icosphere(2, radius=0.7)
    far.visual.face_colors = [40, 160, 220, 255]
    wall = trimesh.creation.box((0.8, 3.0, 0.05))
    K = np.array([[60.0, 0, 40], [0, 60.0, 30], [0, 0, 1]])
    cfw = se3(np.eye(3), [0.1, -0.05, 3.0])

    def draws(r):
        r.add_mesh("near", near, pose=se3(np.eye(3), [-0.3, 0.0, -0.5]))
        r.add_mesh("far", far, pose=se3(np.eye(3), [0.2, 0.1, 0.4]))
        r.add_depth_mask("wall", wall, pose=se3(np.eye(3), [0.5, 0.0, -0.2]))
        out = [r.render_rgba(K, cfw, 80, 60, lambert=lam) for lam in [(0.45, 0.55), None, (0.2, 0.3)]]
        out.append((r.render_depth(K, cfw, 80, 60, only=["far", "wall"]),))
        return [a for pair in out for a in pair]

    lean = Renderer(80, 60)
    got = draws(lean)
    color, none = lean.render_rgba(K, cfw, 80, 60, depth=False)
    lean.close()
    own = Renderer(80, 60)
    inner = own._r._renderer
    inner._forward_pass = pyrender.Renderer._forward_pass.__get__(inner)  # pyrender's own pass back
    want = draws(own)
    own.close()
    assert none is None and np.array_equal(color, got[0])
    for a, b in zip(got, want, strict=True):
        assert a.shape == b.shape and np.array_equal(a, b)
    assert got[0][..., 3].any() and (got[0][..., 3] == 0).any() and (got[0][..., 3] == 128).any()


def test_renderer_leaves_pyrender_s_viewer_unimported():
    """pyrender's on-screen viewer (pyglet) is never loaded by an offscreen renderer: it costs start-up time."""
    import subprocess
    import sys

    code = (
        "import sys; from occlusar.view import offscreen; offscreen._without_viewer(); "
        "pyrender = offscreen.import_pyrender(); print(','.join(m for m in ('pyglet', 'pyrender.trackball') if m in sys.modules), "
        "hasattr(pyrender, 'OffscreenRenderer'))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["True"], out.stdout
