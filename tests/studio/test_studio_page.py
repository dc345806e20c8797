"""The studio's page in a real browser (headless Chromium, software WebGL): it draws the mesh, and a click stands
an object on the surface point under the pixel, as the generator's true mesh has it."""

import time

import cv2
import numpy as np
import pytest

from .browsing import OBJ, VIEW_AT, VIEW_FROM, canvas, live_client, look, pixel_ray, studio_page, true_point, wait_for
from .conftest import UNITS


@pytest.fixture(scope="module")
def units_page(browser, units_workspace, synth_scene):
    """One studio page on the units workspace for the tests that only read it (one page load for both)."""
    root, _ = units_workspace
    with studio_page(browser, root, [synth_scene / "virtual" / OBJ]) as opened:
        yield opened


def test_the_page_draws_the_mesh(units_page, tmp_path):
    st, page, _ = units_page
    client = live_client(st, page)
    look(client, VIEW_FROM, VIEW_AT)
    st.mesh_handle.visible = False
    time.sleep(1.0)
    without = canvas(page)
    st.mesh_handle.visible = True
    t0, changed = time.monotonic(), 0.0
    while changed <= 0.15 and time.monotonic() - t0 < 120:  # the mesh arrives, is parsed and drawn
        with_mesh = canvas(page)
        changed = np.any(np.abs(with_mesh.astype(int) - without.astype(int)) > 24, axis=2).mean()
    cv2.imwrite(str(tmp_path / "page.png"), with_mesh)
    assert changed > 0.15, f"the mesh covers only {changed:.1%} of the page"


def test_a_page_that_connects_again_answers_through_its_new_client(units_page):
    st, page, _ = units_page
    before = live_client(st, page)
    page.reload()  # the page's old connection closes and a new one opens, as after a dropped websocket
    wait_for(lambda: before.client_id not in st.server.get_clients(), "the old connection to close")
    client = live_client(st, page)
    assert client.client_id != before.client_id
    pos, _, _ = look(client, VIEW_FROM + [0.0, 1e-3, 0.0], VIEW_AT)
    np.testing.assert_allclose(pos, VIEW_FROM + [0.0, 1e-3, 0.0], atol=1e-6)


def test_a_click_stands_the_object_on_the_mesh_point_under_it(units_page, units_workspace):
    _, mesh = units_workspace
    st, page, _ = units_page
    client = live_client(st, page)  # the module's page may have connected again since the last test
    # a new view (the previous test's is the same point): the page reports it back
    pos, R, fov = look(client, VIEW_FROM + [0.0, 0.0, 1e-3], VIEW_AT)
    for px, py in [(400, 330), (250, 420)]:
        n = len(st.placements.items)
        page.mouse.click(px, py)
        wait_for(lambda n=n: len(st.placements.items) > n, "the placed object")
        inst = list(st.placements.items.values())[-1]
        o, d = pixel_ray(pos, R, fov, px, py)
        err = np.linalg.norm(np.asarray(inst.point) / UNITS - true_point(mesh, o, d))
        print(f"pixel ({px}, {py}): {err * 1000:.2f} mm from the true surface point")
        assert err < 0.01, f"pixel ({px}, {py}): the object stands {err * 100:.2f} cm from the surface point"
        base = inst.matrix() @ np.r_[_base(inst), 1.0]
        np.testing.assert_allclose(base[:3], inst.point, atol=1e-9)  # it stands there on its base


def _base(inst):
    """The OBJ's base point (centre of its bounding box's bottom), OBJ coordinates (the file's y up here)."""
    from occlusar.render.placement import base_point, conventions_matrix

    C = conventions_matrix(inst.obj_up, inst.obj_units)
    b = base_point(inst.model.bounds, C)
    return np.linalg.solve(C[:3, :3], b - C[:3, 3])
