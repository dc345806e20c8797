import numpy as np
import trimesh

from occlusar.geometry import se3
from occlusar.render.compat import import_pyrender
from occlusar.render.offscreen import Renderer


def test_mesh_bounds_works_on_numpy2():
    pyrender = import_pyrender()
    m = pyrender.Mesh.from_trimesh(trimesh.creation.box((1, 2, 3)))
    assert np.allclose(m.bounds, [[-0.5, -1, -1.5], [0.5, 1, 1.5]])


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
