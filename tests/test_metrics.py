"""Metrics on cases with known answers: masks, boundary bands, meshes, camera poses, ATE."""

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from occlusar.errors import InputError
from occlusar.geometry import se3
from occlusar.metrics import (
    ate,
    ate_by_time,
    ate_rmse,
    boundary_iou,
    edge_distance_of_errors,
    edge_error_split,
    flicker_counts,
    flicker_rate,
    mask_boundary,
    mask_iou,
    mesh_metrics,
    pooled_iou,
    pose_errors,
    scene_distance,
)


def _square(h=40, w=40, y0=10, x0=10, s=10):
    m = np.zeros((h, w), bool)
    m[y0 : y0 + s, x0 : x0 + s] = True
    return m


def test_mask_iou_known_answers():
    a = _square()
    assert mask_iou(a, a) == 1.0
    assert mask_iou(a, _square(y0=25, x0=25)) == 0.0
    # shift by 5 px in x: intersection 10x5=50, union 150
    assert mask_iou(a, _square(x0=15)) == pytest.approx(50 / 150)
    # uint8 0/255 masks read as the same booleans
    assert mask_iou(a.astype(np.uint8) * 255, a) == 1.0
    assert mask_iou(np.zeros((4, 4), bool), np.zeros((4, 4), bool)) == 1.0
    with pytest.raises(InputError):
        mask_iou(np.zeros((4, 4)), np.zeros((5, 4)))


def test_pooled_iou_is_sum_of_intersections_over_sum_of_unions():
    a, b = _square(), _square(x0=15)
    empty = np.zeros_like(a)
    # frame 1: I=100, U=100; frame 2: I=50, U=150; frame 3 empty both (weighs nothing)
    assert pooled_iou([a, a, empty], [a, b, empty]) == pytest.approx(150 / 250)
    assert pooled_iou([a], [empty]) == 0.0


def test_boundary_band_and_boundary_iou():
    a = _square(s=10)
    band = mask_boundary(a, band_px=3)
    # a 10x10 square minus its 4x4 core
    assert band.sum() == 100 - 16
    assert not band[14:16, 14:16].any() and band[10, 10]
    assert boundary_iou(a, a, band_px=3) == 1.0
    assert boundary_iou(a, _square(y0=25, x0=25), band_px=3) == 0.0
    # large masks shifted by 1 px: region IoU stays high, boundary IoU drops much more
    big, shifted = _square(200, 200, 20, 20, 150), _square(200, 200, 20, 21, 150)
    assert mask_iou(big, shifted) > 0.98
    assert boundary_iou(big, shifted, 3) < 0.9
    # pooled over a stack of frames
    stack_p, stack_t = np.stack([a, a]), np.stack([a, _square(y0=25, x0=25)])
    assert boundary_iou(stack_p, stack_t, 3) == pytest.approx(84 / (84 + 84 + 84))
    # border pixels count as boundary
    full = np.ones((20, 20), bool)
    assert mask_boundary(full, 2).sum() == 400 - 16 * 16


def test_flicker_counts_only_flips_the_truth_does_not_make():
    a, b = _square(x0=10), _square(x0=11)  # the truth moves right by 1 px: 10 + 10 pixels flip in it
    # the prediction follows it exactly: no false flip; stable = union (11x10 = 110) minus the 20 true flips
    assert flicker_counts(a, b, a, b) == (0, 90)
    # the prediction stands still while the truth moves: it lags, but flips nowhere
    assert flicker_counts(a, a, a, b) == (0, 90)
    # the truth stands still and the prediction jitters by 1 px: 20 false flips over the 110 pixels of the union
    assert flicker_counts(a, b, a, a) == (20, 110)
    with pytest.raises(InputError):
        flicker_counts(a, b, a, np.zeros((5, 5), bool))


def test_flicker_rate_pools_consecutive_pairs_and_ignores_empty_frames():
    a, b = _square(x0=10), _square(x0=11)
    truth = [a, a, a, a]
    assert flicker_rate([a, a, a, a], truth) == 0.0
    # one jittering frame: pairs (a, b) and (b, a) flip 20 pixels each over a 110-pixel union; (a, a) 0 over 100
    assert flicker_rate([a, b, a, a], truth) == pytest.approx(40 / 320)
    # a stable offset prediction on a still truth does not flicker...
    assert flicker_rate([b, b, b, b], truth) == 0.0
    # ...but against a moving truth its offset edge does: pred steps 1 px behind the truth
    moving = [_square(x0=10 + k) for k in range(4)]
    lagging = [moving[0]] + moving[:3]
    assert flicker_rate(lagging, moving) > 0.0
    empty = np.zeros_like(a)
    assert flicker_rate([empty] * 3, [empty] * 3) == 0.0
    assert flicker_rate([a], [a]) == 0.0


def test_edge_error_split_separates_a_misplaced_edge_from_a_missing_occluder():
    truth = _square(40, 40, 10, 10, 20)  # visible 20x20 square, hidden right of x = 30 by an occluder
    # the edge drawn 2 px too far right: 2 columns of 20 px shown where hidden, all beside the edge
    edge_off = truth | (_square(40, 40, 10, 30, 20) & (np.arange(40) < 32))
    assert edge_error_split(edge_off, truth, 2) == {"shown_near": 40, "shown_far": 0, "hidden_near": 0, "hidden_far": 0}
    # an occluder missing from the mesh: a 6 px strip shown, 2 columns near the edge, 4 farther
    strip = truth | (_square(40, 40, 10, 30, 20) & (np.arange(40) < 36))
    assert edge_error_split(strip, truth, 2) == {"shown_near": 40, "shown_far": 80, "hidden_near": 0, "hidden_far": 0}
    # hidden where shown: the 3 left columns, at 1, 2 and 3 px from the truly hidden left of x = 10; the
    # 4 top and bottom rows of the third column are near the top and bottom edges: 44 near, 16 far
    hidden = truth & (np.arange(40) >= 13)
    split = edge_error_split(hidden, truth, 2)
    assert (split["hidden_near"], split["hidden_far"]) == (44, 16)
    shown_d, hidden_d = edge_distance_of_errors(hidden, truth)
    assert not shown_d.any() and hidden_d[15, 10] == 1 and hidden_d[15, 12] == 3
    # right pixels are 0 distance; no truth at all: every shown pixel is far
    assert edge_error_split(truth, np.zeros_like(truth), 2)["shown_far"] == 400
    assert edge_error_split(truth, truth, 2) == dict.fromkeys(
        ("shown_near", "shown_far", "hidden_near", "hidden_far"), 0
    )


def test_mesh_metrics_self_and_offset():
    box = trimesh.creation.box((1.0, 1.0, 1.0))
    m = mesh_metrics(box, box, n_samples=20_000)
    assert m["accuracy_m"] < 1e-6 and m["completeness_m"] < 1e-6
    assert m["fscore@1cm"] == 1.0
    # a copy shifted by 3 cm along z: top/bottom faces are 3 cm off, sides 0
    moved = box.copy()
    moved.apply_translation([0, 0, 0.03])
    m = mesh_metrics(moved, box, n_samples=20_000)
    assert m["precision@2cm"] < 0.9 and m["precision@5cm"] == 1.0
    assert m["fscore@5cm"] == 1.0
    # half of the truth missing: completeness suffers, accuracy does not
    plane = trimesh.creation.box((2.0, 1.0, 0.001))
    half = trimesh.creation.box((1.0, 1.0, 0.001))
    half.apply_translation([-0.5, 0, 0])
    m = mesh_metrics(half, plane, n_samples=20_000)
    assert m["precision@1cm"] > 0.99
    assert 0.45 < m["recall@1cm"] < 0.55
    assert m["completeness_m"] > 0.0 and m["accuracy_m"] < 1e-3


def _ring(n=12, r=3.0):
    poses = {}
    for i, a in enumerate(np.linspace(0, 2 * np.pi, n, endpoint=False)):
        c = np.array([r * np.cos(a), r * np.sin(a), 1.0])
        z = -c / np.linalg.norm(c)
        x = np.cross(z, [0, 0, 1.0])
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        poses[f"img{i:02d}"] = se3(np.stack([x, y, z], 1), c)
    return poses


def test_pose_errors_invariant_to_similarity_and_detects_known_rotation():
    true = _ring()
    S = Rotation.from_euler("xyz", [10, -20, 35], degrees=True).as_matrix()
    s, t = 0.37, np.array([1.0, -2.0, 0.5])
    est = {}
    for n, T in true.items():  # the truth in another frame: X_est = s S X + t
        est[n] = se3(S @ T[:3, :3], s * S @ T[:3, 3] + t)
    e = pose_errors(est, true)
    assert e["n_matched"] == 12
    assert e["median_rotation_error_deg"] < 1e-4  # arccos resolution near 0
    assert e["median_center_error_m"] < 1e-9
    assert e["scale"] == pytest.approx(1 / s)
    assert e["scene_distance_m"] == pytest.approx(3.0)
    # one camera rotated by 2 degrees about its optical axis
    bad = dict(est)
    bad["img03"] = bad["img03"] @ se3(Rotation.from_euler("z", 2, degrees=True).as_matrix(), np.zeros(3))
    e = pose_errors(bad, true)
    assert e["per_item"]["img03"]["rotation_error_deg"] == pytest.approx(2.0, abs=1e-4)
    assert e["max_rotation_error_deg"] == pytest.approx(2.0, abs=1e-4)
    assert e["median_rotation_error_deg"] < 1e-4  # arccos resolution near 0
    # missing cameras are left out; fewer than 3 matches is an input error
    assert pose_errors({k: est[k] for k in list(est)[:5]}, true)["n_matched"] == 5
    with pytest.raises(InputError):
        pose_errors({k: est[k] for k in list(est)[:2]}, true)


def test_ate_rmse_rigid_alignment_and_known_error():
    rng = np.random.default_rng(0)
    n = 50
    true = np.stack(
        [se3(Rotation.from_rotvec(rng.normal(0, 0.3, 3)).as_matrix(), rng.normal(0, 1, 3)) for _ in range(n)]
    )
    G = se3(Rotation.from_euler("xyz", [5, 30, -12], degrees=True).as_matrix(), [0.3, 2, -1])
    est = np.stack([G @ T for T in true])
    assert ate_rmse(est, true) < 1e-9
    # alternate +-1 cm offsets along x of the estimate: no rigid motion removes them -> RMSE ~1 cm
    noisy = est.copy()
    offs = np.where(np.arange(n) % 2 == 0, 0.01, -0.01)
    noisy[:, :3, 3] += G[:3, :3] @ np.array([1.0, 0, 0]) * offs[:, None]
    assert ate_rmse(noisy, true) == pytest.approx(0.01, rel=0.05)
    # scale is only removed when asked
    scaled = est.copy()
    scaled[:, :3, 3] *= 2.0
    assert ate_rmse(scaled, true) > 0.1
    assert ate_rmse(scaled, true, with_scale=True) < 1e-9
    # frames without a pose are skipped
    lost = est.copy()
    lost[[3, 7]] = np.nan
    d = ate(lost, true)
    assert d["n_used"] == n - 2 and np.isnan(d["per_frame_m"][3]) and d["rmse_m"] < 1e-9


def test_relative_centre_error_is_relative_to_the_median_distance_from_the_centroid():
    """The README's definition, used by pose_errors and by sfm.evaluate alike (not the RMS spread)."""
    from occlusar.geometry import invert
    from occlusar.sfm.evaluate import evaluate_against_truth
    from occlusar.sfm.model import CameraModel, ImageModel, SparseModel

    centres = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0], [0, 0, 5.0]])
    # centroid (0, 0, 1): distances sqrt(2) x 4 and 4 -> median sqrt(2); the RMS spread would be 2.19
    assert scene_distance(centres) == pytest.approx(np.sqrt(2))
    true = {f"c{i}": se3(np.eye(3), c) for i, c in enumerate(centres)}
    est = {k: T.copy() for k, T in true.items()}
    est["c4"][:3, 3] += [0.01, 0, 0]
    e = pose_errors(est, true, with_scale=False)
    cen = np.array([v["center_error_m"] for v in e["per_item"].values()])
    assert e["median_center_error_rel"] == pytest.approx(np.median(cen) / np.sqrt(2))
    cam = CameraModel(1, "PINHOLE", 100, 100, np.array([100.0, 100, 50, 50]))
    images = {
        i + 1: ImageModel(i + 1, n, 1, invert(T), np.zeros((0, 2)), np.zeros(0, np.int64))
        for i, (n, T) in enumerate(est.items())
    }
    model = SparseModel(
        {1: cam}, images, np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3), np.uint8), np.zeros(0)
    )
    ev = evaluate_against_truth(model, true)
    assert ev["num_registered"] == 5
    assert ev["centre_err_rel_median"] == pytest.approx(pose_errors(est, true)["median_center_error_rel"])


def test_ate_by_time_matches_frames_by_timestamp():
    rng = np.random.default_rng(1)
    t_true = np.arange(0, 3, 0.01)  # 100 Hz ground truth
    path = np.stack([np.sin(t_true), np.cos(2 * t_true), 0.3 * t_true], 1)
    true = np.stack([se3(np.eye(3), p) for p in path])
    idx = np.arange(0, len(t_true), 3)  # 33 Hz estimate at nearly the same instants, in another frame
    t_est = t_true[idx] + rng.uniform(-0.004, 0.004, len(idx))
    G = se3(Rotation.from_euler("z", 40, degrees=True).as_matrix(), [1.0, 2, 3])
    est = np.stack([G @ true[i] for i in idx])
    est[5] = np.nan  # a lost frame
    a = ate_by_time(t_est, est, t_true, true)
    assert a["matched"] == len(idx) and a["n_used"] == len(idx) - 1
    assert a["rmse_m"] < 1e-9 and list(a["index_true"]) == list(idx)
    assert a["path_length_m"] == pytest.approx(np.linalg.norm(np.diff(path[idx], axis=0), axis=1).sum())
    with pytest.raises(InputError, match="match the ground truth"):
        ate_by_time(t_est + 10, est, t_true, true)


def test_mesh_metrics_with_observed_true_points():
    box = trimesh.creation.box((1, 1, 1))
    observed = np.asarray(trimesh.sample.sample_surface(box, 2000, seed=np.random.default_rng(0))[0])
    observed = observed[observed[:, 2] > 0.49]  # only the top face was seen
    top = trimesh.Trimesh(
        [[-0.5, -0.5, 0.5], [0.5, -0.5, 0.5], [0.5, 0.5, 0.5], [-0.5, 0.5, 0.5]], [[0, 1, 2], [0, 2, 3]]
    )  # the reconstruction holds only the top face
    m = mesh_metrics(top, box, n_samples=5000, true_points=observed)
    assert m["n_true_samples"] == len(observed)
    assert m["recall@1cm"] == pytest.approx(1.0)  # the seen truth is all there
    assert m["completeness_m"] < 1e-6 and m["precision@1cm"] == pytest.approx(1.0)
    whole = mesh_metrics(top, box, n_samples=5000)
    assert whole["recall@1cm"] < 0.3  # the five unseen faces count against it
