"""ArUco markers: sub-pixel corners, triangulation and scale (sfm/markers.py), and the CLI on a generator scene."""

import json

import cv2
import numpy as np
import pytest

from occlusar.geometry import cam_from_world_looking_at, project
from occlusar.sfm.markers import detect_markers, scale_from_markers, squareness, triangulate_markers
from occlusar.sfm.model import CameraModel, ImageModel, SparseModel
from tests.cli_runner import run_cli_process

SIZE = 0.15
K = np.array([[520.0, 0, 320.0], [0, 520.0, 240.0], [0, 0, 1]])  # COLMAP convention
CORNERS = np.array([[-1, 1, 0], [1, 1, 0], [1, -1, 0], [-1, -1, 0]], float) * SIZE / 2  # TL, TR, BR, BL


def _render(cam_from_world, marker_id=3, ss=4):
    """640x480 photo of a printed marker lying at z = 0 (white paper, half-side margin), supersampled x ss."""
    tex = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), marker_id, 512)
    tex = cv2.copyMakeBorder(tex, 256, 256, 256, 256, cv2.BORDER_CONSTANT, value=255)
    paper = CORNERS * 2  # the paper's corners, where the texture's corners go
    uv, _ = project(K, cam_from_world, paper)
    src = np.array([[0, 0], [1024, 0], [1024, 1024], [0, 1024]], np.float32)  # corner convention
    H = cv2.getPerspectiveTransform(src, (uv * ss).astype(np.float32))
    # warpPerspective samples at integer (pixel-centre) positions: shift by half a pixel on both sides
    sh = np.array([[1, 0, -0.5], [0, 1, -0.5], [0, 0, 1]]) @ H @ np.array([[1, 0, 0.5], [0, 1, 0.5], [0, 0, 1]])
    big = cv2.warpPerspective(
        tex.astype(np.float32) * 0.7 + 40, sh, (640 * ss, 480 * ss), flags=cv2.INTER_LINEAR, borderValue=120
    )
    img = cv2.resize(big, (640, 480), interpolation=cv2.INTER_AREA)
    return np.clip(cv2.GaussianBlur(img, (0, 0), 0.6), 0, 255).astype(np.uint8)


def _views():
    return [
        cam_from_world_looking_at(np.array(c, float), np.zeros(3))
        for c in ([0.3, -1.6, 1.1], [-1.0, -1.3, 1.4], [1.2, -1.1, 0.8], [0.0, -1.8, 0.6])
    ]


def test_corners_are_sub_pixel_and_unbiased_on_a_small_oblique_marker():
    errs, ratios = [], []
    for T in _views():
        found = detect_markers(_render(T))
        assert set(found) == {3}
        truth, _ = project(K, T, CORNERS)
        errs.append(np.linalg.norm(found[3] - truth, axis=1))
        side = lambda q: np.linalg.norm(q - np.roll(q, -1, axis=0), axis=1)  # noqa: E731
        ratios.append(side(found[3]) / side(truth))
    assert np.sqrt(np.mean(np.square(errs))) < 0.25  # the last view sees the marker 13 px deep
    assert abs(np.mean(ratios) - 1) < 0.004  # a threshold contour would shrink the marker by a few %


def test_triangulated_marker_gives_the_scale_and_its_residuals():
    cam = CameraModel(1, "PINHOLE", 640, 480, np.array([520.0, 520.0, 320.0, 240.0]))
    s = 0.25  # model units per metre: the SfM model is the world scaled by s
    images, detections = {}, {}
    for i, T in enumerate(_views(), start=1):
        Ts = T.copy()
        Ts[:3, 3] *= s
        images[i] = ImageModel(i, f"p{i}.jpg", 1, Ts)
        detections[f"p{i}.jpg"] = detect_markers(_render(T))
    detections["elsewhere.jpg"] = {7: np.zeros((4, 2))}  # not registered: ignored
    model = SparseModel(
        {1: cam}, images, np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3), np.uint8), np.zeros(0)
    )
    markers = triangulate_markers(detections, model)
    assert [m.marker_id for m in markers] == [3] and len(markers[0].photos) == 4
    ms = scale_from_markers(markers, SIZE)
    assert ms.scale == pytest.approx(1 / s, rel=0.004)
    assert markers[0].reprojection_px < 0.3 and markers[0].squareness < 0.005
    assert markers[0].normal @ [0, 0, 1] > 0.999  # the printed face looks up
    assert scale_from_markers([], SIZE) is None
    assert squareness(np.array([[0, 0, 0], [2, 0, 0], [2, 1, 0], [0, 1, 0]], float)) > 0.2


@pytest.fixture(scope="module")
def marker_scene(tmp_path_factory):
    """A 12-photo generator scene with a 15 cm floor marker, reconstructed with --marker-size (SfM only)."""
    root = tmp_path_factory.mktemp("marker_scene")
    scene, ws = root / "scene", root / "ws"
    for args in (
        [
            "synth",
            scene,
            "--photos",
            "12",
            "--frames",
            "0",
            "--no-rgbd",
            "--no-video-frames",
            "--no-truth-depth",
            "--marker-size",
            "0.15",
        ],
        ["reconstruct", scene / "photos", "-w", ws, "--until", "sfm", "--marker-size", "0.15"],
    ):
        p = run_cli_process(*args, timeout=600)
        assert p.returncode == 0, p.stderr
    return scene, ws


def _truth_from_scene(scene, ws):
    """(s, R, t): truth = s R scene + t over the camera centres of the scene-frame model."""
    from occlusar.geometry import umeyama
    from occlusar.sfm import colmap_adapter as colmap

    model = colmap.read_model(ws / "sparse_scene")
    poses = json.loads((scene / "truth" / "photos_world_from_cam.json").read_text())
    names = sorted(im.name for im in model.images.values())
    return umeyama(
        np.array([model.image_by_name(n).center for n in names]), np.array([np.array(poses[n])[:3, 3] for n in names])
    )


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_reconstruct_with_the_generator_marker_is_metric_and_upright(marker_scene):
    scene, ws = marker_scene
    truth = json.loads((scene / "truth" / "frame.json").read_text())
    assert truth["marker"]["size_m"] == 0.15 and truth["up"] == [0.0, 0.0, 1.0]
    rec = json.loads((ws / "manifest.json").read_text())["stages"]["alignment"]
    assert rec["stats"]["source"] == "marker" and rec["stats"]["units"] == "metres"
    assert rec["stats"]["marker_ids"] == [0]
    s, R, t = _truth_from_scene(scene, ws)
    assert abs(s - 1) < 0.01  # metres
    assert np.degrees(np.arccos(np.clip((R @ [0, 0, 1.0])[2], -1, 1))) < 0.5  # z up
    assert abs(t[2]) < 0.02  # our floor z = 0 is the true floor


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_reconstruct_with_ground_control_takes_its_frame(marker_scene, tmp_path):
    from occlusar.geometry import invert

    scene, ws = marker_scene
    K = np.array(json.loads((scene / "truth" / "intrinsics.json").read_text())["photos"]["K"])
    poses = json.loads((scene / "truth" / "photos_world_from_cam.json").read_text())
    points = {
        "f1": (-1.0, -1.0, 0.0),
        "f2": (1.0, -0.5, 0.0),
        "w1": (0.5, 1.5, 1.0),
        "w2": (-0.8, 1.5, 0.5),
        "f3": (0.0, -1.5, 0.0),
    }
    lines = []
    for photo, T in sorted(poses.items()):
        uv, z = project(K, invert(np.array(T)), np.array(list(points.values())))
        for name, p, d in zip(points, uv - 0.5, z):  # pixel indices: the top-left pixel's centre at (0, 0)
            if d > 0 and 0 <= p[0] < 640 and 0 <= p[1] < 480:
                lines.append(f"{photo} {name} {p[0]:.3f} {p[1]:.3f}")
    (tmp_path / "gcp.txt").write_text(
        "".join(f"{n} {x} {y} {z}\n" for n, (x, y, z) in points.items()) + "unseen 0 0 0\n"
    )
    (tmp_path / "pixels.txt").write_text("\n".join(lines) + "\n")
    run = run_cli_process(
        "reconstruct",
        scene / "photos",
        "-w",
        ws,
        "--until",
        "sfm",
        "--gcp",
        tmp_path / "gcp.txt",
        "--gcp-pixels",
        tmp_path / "pixels.txt",
        timeout=600,
    )
    assert run.returncode == 0, run.stderr
    assert "unseen" in run.stderr  # named on one warning line
    rec = json.loads((ws / "manifest.json").read_text())["stages"]["alignment"]
    assert rec["stats"]["source"] == "gcp" and len(rec["stats"]["gcp_used"]) == 5
    assert rec["stats"]["gcp_rms"] < 0.01
    # each point also left out of its own adjustment: its held-out residual is reported beside the fitted one
    assert set(rec["stats"]["gcp_loo_residuals"]) == set(rec["stats"]["gcp_used"])
    assert rec["stats"]["gcp_rms"] <= rec["stats"]["gcp_loo_rms"] < 0.02
    assert f"each point left out {rec['stats']['gcp_loo_rms']:.4g}" in run.stdout
    # scene_from_sfm is the similarity closest to the adjusted model, not the control points' own
    from occlusar.sfm import colmap_adapter as colmap

    frame = json.loads((ws / "scene_frame.json").read_text())
    mapped, adjusted = colmap.read_model(ws / "sparse"), colmap.read_model(ws / "sparse_scene")
    rows = adjusted.point_index()
    keep = [i for i, pid in enumerate(mapped.point_ids) if int(pid) in rows]
    target = adjusted.points_xyz[[rows[int(mapped.point_ids[i])] for i in keep]]

    def off(T):
        T = np.asarray(T)
        return np.median(np.linalg.norm(mapped.points_xyz[keep] @ T[:3, :3].T + T[:3, 3] - target, axis=1))

    def rms(T):
        T = np.asarray(T)
        d = mapped.points_xyz[keep] @ T[:3, :3].T + T[:3, 3] - target
        return np.sqrt(np.mean(np.sum(d**2, axis=1)))

    st = frame["stats"]
    assert off(frame["scene_from_sfm"]) == pytest.approx(st["gcp_bundle_similarity_residual_median"], abs=1e-6)
    # the least-squares similarity: the closest in RMS over the tie points (its median need not be the lower)
    assert rms(frame["scene_from_sfm"]) <= rms(st["gcp_similarity_scene_from_sfm"])
    s, R, t = _truth_from_scene(scene, ws)  # the frame is the control points' own
    assert abs(s - 1) < 0.005 and np.degrees(np.arccos((np.trace(R) - 1) / 2)) < 0.2 and np.linalg.norm(t) < 0.02
    (tmp_path / "two.txt").write_text("f1 -1 -1 0\nf2 1 -0.5 0\n")
    bad = run_cli_process(
        "-q",
        "reconstruct",
        scene / "photos",
        "-w",
        ws,
        "--until",
        "sfm",
        "--gcp",
        tmp_path / "two.txt",
        "--gcp-pixels",
        tmp_path / "pixels.txt",
        timeout=600,
    )
    assert bad.returncode != 0
    err = bad.stderr.strip().splitlines()
    assert "Traceback" not in bad.stderr and err[-1].startswith("error: ground control needs at least 3 points")
