"""Placement on real surfaces: ray casting, OBJ conventions, yaw, composition (render.placement)."""

import cv2
import numpy as np
import pytest

from occlusar.errors import InputError
from occlusar.geometry import cam_from_world_looking_at, se3
from occlusar.render.placement import (
    AtPixel,
    AtPoint,
    base_point,
    conventions_matrix,
    parse_at,
    pixel_in_image,
    pixel_ray,
    ray_mesh_hit,
    refine_hit,
    rotation_z_to,
    scene_from_object,
    standing_pose,
)

K = np.array([[500.0, 0.0, 320.0], [0.0, 510.0, 240.0], [0.0, 0.0, 1.0]])


def tilted_plane():
    """A 20 m square plane of 8 x 8 x 2 triangles through p0 with unit normal n (not axis-aligned)."""
    n = np.array([0.2, -0.3, 1.0])
    n /= np.linalg.norm(n)
    p0 = np.array([0.3, -0.2, 0.05])
    g = np.linspace(-10.0, 10.0, 9)
    x, y = np.meshgrid(g, g)
    flat = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], 1)
    i = (np.arange(8)[:, None] * 9 + np.arange(8)[None, :]).ravel()
    faces = np.concatenate([np.stack([i, i + 1, i + 10], 1), np.stack([i, i + 10, i + 9], 1)])
    verts = flat @ rotation_z_to(n).T + p0
    return verts, faces, n, p0


@pytest.mark.parametrize("dist", [None, (-0.12, 0.03, 0.001, -0.0005)])
def test_ray_cast_on_a_plane_lands_on_the_plane(dist):
    verts, faces, n, p0 = tilted_plane()
    cfw = cam_from_world_looking_at([1.2, -2.5, 1.6], [0.0, 0.3, 0.0])
    rng = np.random.default_rng(3)
    for uv in rng.uniform([20, 20], [620, 460], size=(20, 2)):
        o, d = pixel_ray(K, cfw, uv, dist)
        hit = ray_mesh_hit(verts, faces, o, d)
        assert hit is not None
        t, p, _ = hit
        assert abs((p - p0) @ n) < 1e-6  # on the plane
        # and on the pixel's ray: it projects back onto the same pixel, through the same lens
        rvec = cv2.Rodrigues(cfw[:3, :3])[0]
        back = cv2.projectPoints(
            p.reshape(1, 3), rvec, cfw[:3, 3], K, np.zeros(4) if dist is None else np.asarray(dist)
        )[0].reshape(2)
        np.testing.assert_allclose(back, uv, atol=1e-6)
        # the object stands on it: its origin maps to the hit point
        T = scene_from_object(np.eye(4), anchor=p)
        np.testing.assert_allclose(T[:3, 3], p, atol=1e-12)


def test_ray_cast_takes_the_nearest_hit_in_front():
    verts, faces, n, p0 = tilted_plane()
    far = verts + 2.0 * n  # a second, parallel plane further along the ray
    V = np.concatenate([verts, far])
    F = np.concatenate([faces, faces + len(verts)])
    o = p0 + 1.0 * n  # between the two planes
    t, p, _ = ray_mesh_hit(V, F, o, -n)
    assert t == pytest.approx(1.0, abs=1e-9)
    np.testing.assert_allclose(p, p0, atol=1e-9)
    t, p, _ = ray_mesh_hit(V, F, o, n)  # the other way: the far plane, not the one behind
    assert t == pytest.approx(1.0, abs=1e-9)
    np.testing.assert_allclose(p, p0 + 2.0 * n, atol=1e-9)
    perp = np.cross(n, [1.0, 0.0, 0.0])
    assert ray_mesh_hit(V, F, o, perp) is None  # parallel to both planes
    assert ray_mesh_hit(verts, faces, p0 + 10 * n, n) is None  # pointing away
    assert ray_mesh_hit(verts, np.zeros((0, 3), int), o, -n) is None


def test_obj_y_up_becomes_scene_z_up():
    C = conventions_matrix("y", "m")
    np.testing.assert_allclose(C[:3, :3] @ [0, 1, 0], [0, 0, 1], atol=1e-15)  # OBJ up -> scene up
    np.testing.assert_allclose(C[:3, :3] @ [1, 0, 0], [1, 0, 0], atol=1e-15)
    assert np.linalg.det(C[:3, :3]) == pytest.approx(1.0)
    # Blender's y-up OBJ export maps (x, y, z) -> (x, z, -y); importing with obj-up y gives the model back
    blender = np.array([[0.3, -0.7, 1.9], [1.0, 2.0, 3.0]])
    exported = blender[:, [0, 2, 1]] * [1, 1, -1]
    np.testing.assert_allclose(exported @ C[:3, :3].T, blender, atol=1e-15)
    np.testing.assert_allclose(conventions_matrix("z", "m"), np.eye(4))


@pytest.mark.parametrize("units,factor", [("m", 1.0), ("cm", 0.01), ("mm", 0.001)])
def test_obj_units_scale_to_metres(units, factor):
    stove_height_in_units = 0.85 / factor  # an 85 cm stove modelled y-up in these units
    top = np.array([0.2 / factor, stove_height_in_units, -0.1 / factor, 1.0])
    p = scene_from_object(np.eye(4), anchor=[1.0, 2.0, 0.0], obj_up="y", obj_units=units) @ top
    np.testing.assert_allclose(p[:3], [1.2, 2.1, 0.85], atol=1e-12)


def test_bad_conventions_are_input_errors():
    with pytest.raises(InputError, match="obj-up"):
        conventions_matrix("x", "m")
    with pytest.raises(InputError, match="obj-units"):
        conventions_matrix("z", "inch")


def test_yaw_turns_about_up_through_the_anchor():
    anchor = np.array([0.5, -1.0, 0.2])
    T = standing_pose(anchor, 90.0)
    np.testing.assert_allclose(T[:3, :3] @ [1, 0, 0], [0, 1, 0], atol=1e-15)  # counter-clockwise from above
    np.testing.assert_allclose(T[:3, :3] @ [0, 0, 1], [0, 0, 1], atol=1e-15)  # still upright
    np.testing.assert_allclose(T @ [0, 0, 0, 1], [*anchor, 1], atol=1e-15)  # the origin stays on the anchor
    np.testing.assert_allclose(T @ [1, 0, 0.3, 1], [*(anchor + [0, 1, 0.3]), 1], atol=1e-15)
    T30 = standing_pose(anchor, 30.0)
    x = T30[:3, :3] @ [1, 0, 0]
    assert np.degrees(np.arctan2(x[1], x[0])) == pytest.approx(30.0)


@pytest.mark.parametrize("up", [[0, 0, 1], [0, 0, -1], [1, 0, 0], [0.3, -0.4, 0.8]], ids=str)
def test_rotation_z_to_any_up(up):
    R = rotation_z_to(up)
    np.testing.assert_allclose(R @ [0, 0, 1], np.asarray(up) / np.linalg.norm(up), atol=1e-12)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_options_compose_between_conventions_and_standing():
    """--position/--rotation/--scale act in scene units about the object's origin, after the OBJ conventions."""
    opts = se3(np.eye(3) * 2.0, [0.0, 0.0, 0.1])  # --scale 2, lifted 10 cm
    T = scene_from_object(opts, anchor=[1.0, 0.0, 0.0], yaw_deg=90.0, obj_up="y", obj_units="cm")
    p = T @ [10.0, 0.0, 0.0, 1.0]  # 10 cm along the OBJ's x
    np.testing.assert_allclose(p[:3], [1.0, 0.2, 0.1], atol=1e-12)
    np.testing.assert_allclose(scene_from_object(opts), opts)  # no placement option: the options alone


def test_parse_at():
    assert parse_at("photo_003.jpg:320,240.5") == AtPixel("photo_003.jpg", (320.0, 240.5))
    assert parse_at("sub/dir:x.jpg: 12 , 7") == AtPixel("sub/dir:x.jpg", (12.0, 7.0))
    assert parse_at("0.1,-2,3e-1") == AtPoint((0.1, -2.0, 0.3))
    assert str(parse_at("a.jpg:1.5,2")) == "a.jpg:1.5,2"


@pytest.mark.parametrize("bad", ["photo.jpg", "photo.jpg:1", "1,2", "1,2,x", ":1,2"])
def test_parse_at_rejects(bad):
    with pytest.raises(InputError, match="--at"):
        parse_at(bad)


def test_pixel_in_image():
    assert pixel_in_image((0.0, 0.0), 640, 480) and pixel_in_image((640.0, 480.0), 640, 480)
    assert not pixel_in_image((-0.1, 10), 640, 480)
    assert not pixel_in_image((10, 480.5), 640, 480)


def test_anchor_base_stands_the_bounding_box_bottom_on_the_anchor():
    """An OBJ modelled off its origin (y up, cm) stands with the centre of its base on the anchor."""
    bounds = np.array([[100.0, 50.0, -30.0], [140.0, 135.0, -10.0]])  # 40 x 85 x 20 cm, floor at y = 50
    C = conventions_matrix("y", "cm")
    np.testing.assert_allclose(base_point(bounds, C), [1.2, 0.2, 0.5], atol=1e-12)
    anchor = np.array([0.4, -0.3, 0.02])
    T = scene_from_object(np.eye(4), anchor=anchor, yaw_deg=30.0, obj_up="y", obj_units="cm", bounds=bounds)
    bottom_centre = np.array([120.0, 50.0, -20.0, 1.0])
    np.testing.assert_allclose((T @ bottom_centre)[:3], anchor, atol=1e-12)
    top_centre = np.array([120.0, 135.0, -20.0, 1.0])
    np.testing.assert_allclose((T @ top_centre)[:3], anchor + [0, 0, 0.85], atol=1e-12)  # upright, 85 cm tall


def test_refined_hit_averages_mesh_noise_and_keeps_curvature():
    import trimesh

    rng = np.random.default_rng(5)
    g = np.linspace(-1.0, 1.0, 101)  # 2 cm spacing
    x, y = np.meshgrid(g, g)
    verts = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], 1)
    i = (np.arange(100)[:, None] * 101 + np.arange(100)[None, :]).ravel()
    faces = np.concatenate([np.stack([i, i + 1, i + 102], 1), np.stack([i, i + 102, i + 101], 1)])
    noisy = verts + rng.normal(0, 0.002, verts.shape) * [0, 0, 1]  # 2 mm of depth noise
    mesh = trimesh.Trimesh(noisy, faces, process=False)
    errs_raw, errs_fit = [], []
    for _ in range(30):
        o = np.array([rng.uniform(-0.3, 0.3), -2.0, 0.8])
        d = np.array([rng.uniform(-0.2, 0.2), 2.0, -0.8])
        d /= np.linalg.norm(d)
        t, p, f = ray_mesh_hit(mesh.vertices, mesh.faces, o, d)
        t2 = refine_hit(mesh.vertices, mesh.vertex_normals, o, d, t, mesh.face_normals[f], 0.15)
        true_t = -o[2] / d[2]
        errs_raw.append(abs(t - true_t))
        errs_fit.append(abs(t2 - true_t))
    assert np.median(errs_fit) < 0.5 * np.median(errs_raw)
    # a sphere (no noise): the quadric stays on it where a plane would cut the curvature
    ball = trimesh.creation.icosphere(subdivisions=4, radius=0.2)
    o, d = np.array([0.03, -2.0, 0.05]), np.array([0.0, 1.0, 0.0])
    t, p, f = ray_mesh_hit(ball.vertices, ball.faces, o, d)
    t2 = refine_hit(ball.vertices, ball.vertex_normals, o, d, t, ball.face_normals[f], 0.08)
    true_t = 2.0 - np.sqrt(0.2**2 - 0.03**2 - 0.05**2)
    assert abs(t2 - true_t) < max(abs(t - true_t), 2e-4)
    # too few supporting vertices: the bare hit
    assert refine_hit(ball.vertices, ball.vertex_normals, o, d, t, ball.face_normals[f], 1e-4) == t
