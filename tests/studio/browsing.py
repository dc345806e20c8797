"""Helpers of the studio's browser tests: a studio open in a page, the page's camera, its pixels' rays."""

import time
from contextlib import contextmanager

import cv2
import numpy as np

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
        client = wait_for(lambda: next(iter(st.server.get_clients().values()), None), "the page", 120)
        yield st, page, client
    finally:
        page.close()
        st.stop()


def live_client(st, page, timeout: float = 120.0):
    """The page's client connected now. A page whose websocket drops (a missed keep-alive on a loaded machine)
    connects again as a new client, and the old handle's messages are never delivered; a page left with no
    client is reloaded."""

    def newest():
        clients = st.server.get_clients()
        return clients[max(clients)] if clients else None

    try:
        return wait_for(newest, "the page's connection", 30.0)
    except AssertionError:
        page.reload()
        return wait_for(newest, "the reloaded page's connection", timeout)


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
    position, look_at = np.asarray(position, float), np.asarray(look_at, float)
    page_reports(client)  # listening before the page can answer
    with client.atomic():
        client.camera.fov = fov
        client.camera.position = position
        client.camera.look_at = look_at
        client.camera.up_direction = (0.0, 0.0, 1.0)
    return reported(client, position, look_at)


def page_reports(client) -> list:
    """The cameras the page has reported since this was first called on `client`, in arrival order, each
    (position (3,), look_at (3,)). The handle's own fields change as soon as the test sets them, before the
    page has moved; only these reports are the page's."""
    log = getattr(client, "_page_camera_reports", None)
    if log is None:
        log = client._page_camera_reports = []
        client.camera.on_update(lambda cam: log.append((np.array(cam.position), np.array(cam.look_at))))
    return log


def reported(client, position, look_at=None):
    """Once the page reports its camera at `position` (looking at `look_at`), settled (two reports a second
    apart the same): (position, R world_from_cam (3, 3), fov)."""
    from scipy.spatial.transform import Rotation

    def state():
        c = client.camera
        return np.r_[c.position, c.wxyz, c.fov]

    log = page_reports(client)
    wait_for(
        lambda: (
            bool(log)
            and np.allclose(log[-1][0], position, atol=1e-6)
            and (look_at is None or np.allclose(log[-1][1], look_at, atol=1e-5))
        ),
        "the page's camera",
    )
    before = state()
    for _ in range(60):  # the page's camera controls may still be easing towards it
        time.sleep(1.0)
        now = state()
        if np.allclose(now, before, atol=1e-9):
            break
        before = now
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
