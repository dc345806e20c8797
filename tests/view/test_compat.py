"""pyrender through occlusar.view.compat: the NumPy 2 alias and the alpha blending fix."""

import numpy as np
import trimesh

from occlusar.geometry import se3
from occlusar.view.compat import import_pyrender
from occlusar.view.offscreen import Renderer


def test_mesh_bounds_works_on_numpy2():
    pyrender = import_pyrender()
    m = pyrender.Mesh.from_trimesh(trimesh.creation.box((1, 2, 3)))
    assert np.allclose(m.bounds, [[-0.5, -1, -1.5], [0.5, 1, 1.5]])


def test_a_semi_transparent_material_keeps_its_alpha_over_transparent_black():
    """pyrender's blend squared alpha (0.5 -> 0.25); the compat fix keeps it, premultiplied colour unchanged."""
    r = Renderer(64, 48)
    K = np.array([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]])
    cfw = se3(np.diag([1.0, -1.0, -1.0]), [0, 0, 3])
    glass = trimesh.creation.box((2.0, 2.0, 1e-3))  # a 2 x 2 square at z = 0, facing the camera
    glass.visual.face_colors = [200, 100, 40, 128]
    r.add_mesh("glass", glass)
    rgba, _ = r.render_rgba(K, cfw, 64, 48, lambert=None)
    assert abs(int(rgba[24, 32, 3]) - 128) <= 1
    assert np.all(np.abs(rgba[24, 32, :3].astype(int) - [100, 50, 20]) <= 1)
    r.close()


def test_meshes_at_equal_depth_are_drawn_in_the_order_they_were_added():
    """pyrender kept mesh nodes in a set, so where surfaces tie in depth the winner changed from run to run;
    with the insertion-ordered node set the first mesh added is drawn first and wins the depth test."""
    r = Renderer(32, 24)
    K = np.array([[25.0, 0, 16], [0, 25.0, 12], [0, 0, 1]])
    cfw = se3(np.diag([1.0, -1.0, -1.0]), [0, 0, 3])
    colours = [[255 - 20 * i, 20 * i, (97 * i) % 256, 255] for i in range(12)]
    for i, c in enumerate(colours):  # twelve copies of one square, each its own colour
        square = trimesh.creation.box((2.0, 2.0, 1e-3))
        square.visual.face_colors = c
        r.add_mesh(f"square{i}", square)
    r.remove_mesh("square0")  # a removed node leaves the order of the others as it was
    rgb, _ = r.render(K, cfw, 32, 24, flat=True)
    assert np.all(np.abs(rgb[12, 16].astype(int) - colours[1][:3]) <= 1)
    r.add_mesh("square0", trimesh.creation.box((2.0, 2.0, 1e-3)))  # added last: drawn last, hidden
    assert np.array_equal(r.render(K, cfw, 32, 24, flat=True)[0], rgb)
    r.close()
