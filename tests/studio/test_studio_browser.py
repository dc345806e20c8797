"""The studio in a real browser (headless Chromium, software WebGL): a saved placement composites like the same
CLI options, and two clicks plus a distance make the scene metric."""

import json
import os
import subprocess
import sys

import cv2
import numpy as np
import pytest

from .browsing import OBJ, VIEW_AT, VIEW_FROM, look, pixel_ray, press, reported, studio_page, true_point, wait_for
from .conftest import UNITS


@pytest.mark.slow
def test_a_saved_placement_composites_like_the_same_cli_options(browser, workspace_copy, synth_scene, tmp_path):
    from occlusar.poses_io import read_tum, write_tum

    root, _ = workspace_copy
    obj = synth_scene / "virtual" / OBJ
    with studio_page(browser, root, [obj]) as (st, page, client):
        photo = st.photos[2]
        st.gui_up.value, st.gui_anchor.value = "z", "base"
        look(client, VIEW_FROM, VIEW_AT)  # the page has drawn and answers camera changes
        st._look_through(client, photo.name)
        reported(client, photo.world_from_cam[:3, 3])
        page.mouse.click(410, 330)
        inst = wait_for(lambda: next(iter(st.placements.items.values()), None), "the placed object")
        assert inst.at.startswith(photo.name + ":"), inst.at  # placed through the photo's pixel, as --at does
        press(page, "Save placement")
        wait_for(lambda: st.placement_path.is_file(), "the placement file")
    saved = json.loads(st.placement_path.read_text())
    assert saved["format"] == "occlusar-placement" and saved["version"] == 1
    times, world_from_cam = read_tum(synth_scene / "truth" / "video_world_from_cam.txt")
    for T in world_from_cam:
        T[:3, 3] *= UNITS
    write_tum(tmp_path / "poses.txt", times, world_from_cam)
    masks = {}
    for how, opts in [
        ("file", ["--placement", str(st.placement_path)]),
        ("options", saved["objects"] and _options(saved["objects"][0])),
    ]:
        out = tmp_path / how
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "occlusar",
                "composite",
                str(synth_scene / "video.mp4"),
                "-w",
                str(root),
                "--virtual",
                str(obj),
                *opts,
                "--poses-in",
                str(tmp_path / "poses.txt"),
                "--masks",
                str(out / "masks"),
                "-o",
                str(out / "frames"),
                "--no-edge-refine",
            ],
            capture_output=True,
            text=True,
            env={**os.environ, "PYOPENGL_PLATFORM": "egl"},
        )
        assert r.returncode == 0, r.stderr
        masks[how] = [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in sorted((out / "masks").glob("*.png"))]
    assert len(masks["file"]) == 6 and sum(int(np.count_nonzero(m)) for m in masks["file"]) > 100
    for a, b in zip(masks["file"], masks["options"]):
        assert np.array_equal(a, b)


def _options(o):
    return [
        "--at",
        o["at"],
        "--yaw",
        repr(o["yaw_deg"]),
        "--scale",
        repr(o["scale"]),
        "--obj-up",
        o["obj_up"],
        "--obj-units",
        o["obj_units"],
        "--anchor",
        o["anchor"],
    ]


def test_two_clicks_and_a_distance_make_the_scene_metric(browser, workspace_copy):
    from occlusar.sfm.align import read_scene_frame
    from occlusar.workspace import Workspace

    root, mesh = workspace_copy
    with studio_page(browser, root) as (st, page, client):
        pos, R, fov = look(client, VIEW_FROM, VIEW_AT)
        st.gui_mode.value = "measure a distance"
        truth = []
        for px, py in [(120, 450), (690, 250)]:
            n = len(st.measure)
            page.mouse.click(px, py)
            wait_for(lambda n=n: len(st.measure) > n, "the measured point")
            truth.append(true_point(mesh, *pixel_ray(pos, R, fov, px, py)))
        np.testing.assert_allclose(client.camera.position, pos, atol=1e-6)  # the view the truth rays are from
        print("measured (m):", [np.round(np.asarray(m) / UNITS, 3) for m in st.measure], "true:", np.round(truth, 3))
        metres = float(np.linalg.norm(truth[1] - truth[0]))
        field = page.get_by_label("Distance (m)")
        field.fill(f"{metres:.6f}")
        field.press("Enter")
        wait_for(lambda: abs(st.gui_distance.value - metres) < 1e-5, "the typed distance")
        press(page, "Set scale")
        wait_for(lambda: abs(read_scene_frame(Workspace(root)).scale - 1.0) > 0.1, "the new scene frame", 120)
    frame = read_scene_frame(Workspace(root))
    print(f"metres per unit {frame.scale:.6g}, true {1 / UNITS:.6g}: {100 * (frame.scale * UNITS - 1):+.3f} %")
    assert abs(frame.scale * UNITS - 1.0) < 0.005, f"metres per unit off by {100 * (frame.scale * UNITS - 1):.2f} %"
    assert frame.stats["units"] == "metres" and frame.stats["scale_source"] == "known distance"
