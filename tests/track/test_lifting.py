"""Lifting onto the scene mesh: ray-cast depth and points against the renderer, outlier control, and the
tracker holding on with a thin map."""

import numpy as np
import pytest

from occlusar.geometry import camera_center, rotation_error_deg
from occlusar.track import Tracker, TrackingMap
from occlusar.track.lifting import lift_points
from occlusar.track.pnp import project
from occlusar.view.raycast import MeshCaster


def _mesh(scene):
    return scene.to_geometry() if hasattr(scene, "to_geometry") else scene.dump(concatenate=True)


@pytest.fixture(scope="module")
def caster(synth):
    return MeshCaster.from_trimesh(synth.scene)


@pytest.fixture(scope="module")
def full_map(synth_map):
    return synth_map


def _thinned(tmap: TrackingMap, keep: np.ndarray) -> TrackingMap:
    """The map with only the points `keep` (P,) bool and their observations."""
    sel = np.flatnonzero(keep)
    rows = -np.ones(tmap.n_points, np.int64)
    rows[sel] = np.arange(len(sel))
    obs = keep[tmap.obs_point]
    d = {k: getattr(tmap, k) for k in tmap.__dataclass_fields__}
    d.update(
        points_xyz=tmap.points_xyz[sel],
        obs_point=rows[tmap.obs_point[obs]].astype(np.int32),
        obs_image=tmap.obs_image[obs],
        obs_xy=tmap.obs_xy[obs],
        obs_desc=tmap.obs_desc[obs],
    )
    return TrackingMap(**d)


def _errors(poses, truth):
    rot = [
        rotation_error_deg(p.cam_from_world[:3, :3], T[:3, :3])
        for p, T in zip(poses, truth)
        if p.cam_from_world is not None
    ]
    pos = [
        np.linalg.norm(camera_center(p.cam_from_world) - camera_center(T))
        for p, T in zip(poses, truth)
        if p.cam_from_world is not None
    ]
    return np.array(rot), np.array(pos)


def test_depth_map_matches_the_renderer(synth, caster):
    d = caster.depth_map(synth.camera, synth.photo_cfw[0])
    rendered = synth.photos[0][1]
    both = (d > 0) & (rendered > 0)
    assert d.shape == (synth.h, synth.w) and both.mean() > 0.5
    # pyrender samples its depth 0.125 px left and 0.375 px below the centre (synth.generate): mm on the floor
    assert np.median(np.abs(d[both] - rendered[both])) < 0.01


def test_lifted_points_lie_on_the_surface_and_reproject(synth, caster):
    rng = np.random.default_rng(1)
    xy = rng.uniform([5, 5], [synth.w - 5, synth.h - 5], (400, 2))
    T = synth.photo_cfw[3]
    X, valid = lift_points(caster, synth.camera, T, xy)
    assert valid.mean() > 0.4
    uv, z = project(synth.camera, T, X[valid])
    assert np.abs(uv - xy[valid]).max() < 1e-4 and (z > 0).all()
    assert np.isnan(X[~valid]).all()
    d, _ = caster.depth_at(synth.camera, T, xy[valid])
    assert np.allclose(d, z, rtol=1e-5)


def test_depth_edges_and_misses_are_rejected(synth, caster):
    T = synth.photo_cfw[0]
    d = caster.depth_map(synth.camera, T).astype(float)
    # pixels with a depth jump of more than 10 % within 2 px (box silhouettes), and pixels that hit nothing
    pad = np.pad(d, 2, mode="edge")
    win = np.stack(
        [pad[2 + dy : 2 + dy + synth.h, 2 + dx : 2 + dx + synth.w] for dy in (-2, 0, 2) for dx in (-2, 0, 2)]
    )
    edge = (d > 0) & (win.max(0) > 1.1 * win.min(0)) & (win.min(0) > 0)
    r, c = np.nonzero(edge)
    assert len(r) > 100
    _, valid = lift_points(caster, synth.camera, T, np.c_[c, r].astype(float))
    assert valid.mean() < 0.05
    r0, c0 = np.nonzero(d == 0)
    if len(r0):
        _, valid0 = lift_points(caster, synth.camera, T, np.c_[c0, r0][:200].astype(float))
        assert not valid0.any()


def test_lifting_keeps_tracking_where_the_map_is_thin(synth, full_map, caster):
    thin = _thinned(full_map, full_map.points_xyz[:, 0] < -0.3)  # only the scene's left part has map points
    runs = {}
    for name, mesh in (("no-lift", None), ("lift", caster)):
        tr = Tracker(thin, synth.camera, mesh=mesh)
        runs[name] = ([tr.process(f) for f in synth.frames], tr)
    poses, tr = runs["lift"]
    rot, pos = _errors(poses, synth.video_cfw)
    states = [p.state for p in poses]
    assert tr.n_promoted > 50 and max(p.n_lifted for p in poses) > 30
    assert states.count("TRACKED") >= 0.9 * len(poses)
    assert states.count("TRACKED") > [p.state for p in runs["no-lift"][0]].count("TRACKED")
    assert len(rot) == len(poses) and np.median(rot) < 0.3 and rot.max() < 1.0  # one side's points: 0.6 at worst
    assert np.median(pos) < 0.01 * synth.distance


def test_a_mesh_off_by_2cm_does_not_drag_the_pose(synth, full_map):
    keep = np.random.default_rng(0).random(full_map.n_points) < 0.05  # few map points: lifted ones abound
    bad = _mesh(synth.scene).copy()
    bad.apply_translation([0.02, 0.0, 0.0])
    tr = Tracker(_thinned(full_map, keep), synth.camera, mesh=bad)
    poses = [tr.process(f) for f in synth.frames[:30]]
    rot, pos = _errors(poses, synth.video_cfw)
    # lifted points abound, and PnP leans on them
    assert tr.n_lifted > 60 and max(p.n_lifted for p in poses) > 30, (tr.n_lifted, max(p.n_lifted for p in poses))
    assert len(rot) == len(poses) and np.median(rot) < 0.3 and np.median(pos) < 0.01 * synth.distance
