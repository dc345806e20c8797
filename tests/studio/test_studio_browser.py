"""The studio in a real browser (headless Chromium, software WebGL): the page draws the mesh, a click stands an
object on the surface point under it, a saved placement composites like the same CLI options, and two clicks
plus a distance make the scene metric."""

import json
import os
import subprocess
import sys
import time
from contextlib import contextmanager

import cv2
import numpy as np
import pytest

from occlusar.render.placement import ray_mesh_hit

from .conftest import UNITS, VIEWPORT

OBJ = "object_front.obj"


@contextmanager
def studio_page(browser, root, virtual=()):
    """(studio, page, client): a studio on `root` on a free port, open in a fresh page, its first client."""
    from occlusar.studio.server import Studio

    st = Studio(root, list(virtual), port=0)
    url = st.start()
    page = browser.new_page(viewport=VIEWPORT)
    try:
        page.goto(url)
        page.wait_for_selector("canvas", timeout=60_000)
        client = wait_for(lambda: next(iter(st.server.get_clients().values()), None), "a client")
        yield st, page, client
    finally:
        page.close()
        st.stop()


def wait_for(fn, what: str, timeout: float = 60.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        v = fn()
        if v is not None and v is not False:
            return v
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def look(client, position, look_at, fov=0.9):
    """Point the page's camera; returns once the page reports it back (position, R world_from_cam, fov)."""
    from scipy.spatial.transform import Rotation

    position, look_at = np.asarray(position, float), np.asarray(look_at, float)
    with client.atomic():
        client.camera.fov = fov
        client.camera.position = position
        client.camera.look_at = look_at
        client.camera.up_direction = (0.0, 0.0, 1.0)
    return reported(client, position)


def reported(client, position):
    """Once the page has reported its camera at `position`: (position, R world_from_cam, fov)."""
    from scipy.spatial.transform import Rotation

    t_set = time.time()
    wait_for(lambda: client.camera._state.update_timestamp > t_set + 0.2
             and np.allclose(client.camera.position, position, atol=1e-6), "the page's camera")
    time.sleep(0.5)  # a frame drawn with it
    w, x, y, z = client.camera.wxyz
    return np.array(client.camera.position), Rotation.from_quat([x, y, z, w]).as_matrix(), client.camera.fov


def pixel_ray(position, R, fov, px, py):
    """The viewing ray of CSS pixel (px, py) of the page's camera (pinhole, vertical fov, centred)."""
    W, H = VIEWPORT["width"], VIEWPORT["height"]
    f = 0.5 * H / np.tan(0.5 * fov)
    d = R @ np.array([(px - 0.5 * W) / f, (py - 0.5 * H) / f, 1.0])
    return position, d / np.linalg.norm(d)


def true_point(mesh, origin_units, direction):
    """The generator's surface point (metres) on the ray of the units workspace."""
    hit = ray_mesh_hit(mesh.vertices, mesh.faces, np.asarray(origin_units) / UNITS, direction)
    assert hit is not None, "the test's pixel must see the scene"
    return hit[1]


def press(page, name: str) -> None:
    """Click a button of the page's panel (a DOM click: software WebGL redraws too slowly for Playwright's
    wait for a stable element under load)."""
    page.get_by_role("button", name=name).dispatch_event("click")


def canvas(page):
    shot = page.screenshot(timeout=120_000)
    return cv2.imdecode(np.frombuffer(shot, np.uint8), cv2.IMREAD_COLOR)


VIEW_FROM = np.array([0.3, -1.9, 1.3]) * UNITS
VIEW_AT = np.array([0.0, 0.0, 0.35]) * UNITS


def test_the_page_draws_the_mesh(browser, units_workspace, tmp_path):
    root, _ = units_workspace
    with studio_page(browser, root) as (st, page, client):
        look(client, VIEW_FROM, VIEW_AT)
        with_mesh = canvas(page)
        st.mesh_handle.visible = False
        time.sleep(1.0)
        without = canvas(page)
    cv2.imwrite(str(tmp_path / "page.png"), with_mesh)
    changed = np.any(np.abs(with_mesh.astype(int) - without.astype(int)) > 24, axis=2)
    assert changed.mean() > 0.15, f"the mesh covers only {changed.mean():.1%} of the page"


def test_a_click_stands_the_object_on_the_mesh_point_under_it(browser, units_workspace, synth_scene):
    root, mesh = units_workspace
    with studio_page(browser, root, [synth_scene / "virtual" / OBJ]) as (st, page, client):
        pos, R, fov = look(client, VIEW_FROM, VIEW_AT)
        for px, py in [(400, 330), (250, 420)]:
            n = len(st.placements.items)
            page.mouse.click(px, py)
            wait_for(lambda: len(st.placements.items) > n, "the placed object")
            inst = list(st.placements.items.values())[-1]
            o, d = pixel_ray(pos, R, fov, px, py)
            err = np.linalg.norm(np.asarray(inst.point) / UNITS - true_point(mesh, o, d))
            assert err < 0.01, f"pixel ({px}, {py}): the object stands {err * 100:.2f} cm from the surface point"
            base = inst.matrix() @ np.r_[_base(inst), 1.0]
            np.testing.assert_allclose(base[:3], inst.point, atol=1e-9)  # it stands there on its base


def _base(inst):
    """The OBJ's base point (centre of its bounding box's bottom), OBJ coordinates (the file's y up here)."""
    from occlusar.render.placement import base_point, conventions_matrix

    C = conventions_matrix(inst.obj_up, inst.obj_units)
    b = base_point(inst.model.bounds, C)
    return np.linalg.solve(C[:3, :3], b - C[:3, 3])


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
    for how, opts in [("file", ["--placement", str(st.placement_path)]),
                      ("options", saved["objects"] and _options(saved["objects"][0]))]:
        out = tmp_path / how
        r = subprocess.run([sys.executable, "-m", "occlusar", "composite", str(synth_scene / "video.mp4"), "-w",
                            str(root), "--virtual", str(obj), *opts, "--poses-in", str(tmp_path / "poses.txt"),
                            "--masks", str(out / "masks"), "-o", str(out / "frames"), "--no-edge-refine"],
                           capture_output=True, text=True, env={**os.environ, "PYOPENGL_PLATFORM": "egl"})
        assert r.returncode == 0, r.stderr
        masks[how] = [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in sorted((out / "masks").glob("*.png"))]
    assert len(masks["file"]) == 6 and sum(int(np.count_nonzero(m)) for m in masks["file"]) > 100
    for a, b in zip(masks["file"], masks["options"]):
        assert np.array_equal(a, b)


def _options(o):
    return ["--at", o["at"], "--yaw", repr(o["yaw_deg"]), "--scale", repr(o["scale"]), "--obj-up", o["obj_up"],
            "--obj-units", o["obj_units"], "--anchor", o["anchor"]]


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
            wait_for(lambda: len(st.measure) > n, "the measured point")
            truth.append(true_point(mesh, *pixel_ray(pos, R, fov, px, py)))
        metres = float(np.linalg.norm(truth[1] - truth[0]))
        field = page.get_by_label("Distance (m)")
        field.fill(f"{metres:.6f}")
        field.press("Enter")
        wait_for(lambda: abs(st.gui_distance.value - metres) < 1e-5, "the typed distance")
        press(page, "Set scale")
        wait_for(lambda: abs(read_scene_frame(Workspace(root)).scale - 1.0) > 0.1, "the new scene frame", 120)
    frame = read_scene_frame(Workspace(root))
    assert abs(frame.scale * UNITS - 1.0) < 0.005, f"metres per unit off by {100 * (frame.scale * UNITS - 1):.2f} %"
    assert frame.stats["units"] == "metres" and frame.stats["scale_source"] == "known distance"
