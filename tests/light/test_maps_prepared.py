"""The shadow maps rendered before the run by the renderer `view.gl.prepare` makes, in its thread."""

import threading
from dataclasses import replace

import cv2
import numpy as np
import pytest
import trimesh

from occlusar.light.model import KeyLight, SceneLight, write_light
from occlusar.light.sh import constant_sh
from occlusar.view import gl
from tests.gl_scene import write_posed_frames

W, H, N = 96, 64, 3


@pytest.fixture
def no_prepared():
    """No renderer left prepared by an earlier test, none left for a later one."""
    _drop_prepared()
    yield
    _drop_prepared()


def _drop_prepared():
    r = gl.take_prepared()
    if r is not None:
        r.close()


def test_a_job_runs_on_the_prepared_renderer_in_its_thread_before_it_is_handed_over(no_prepared):
    assert not gl.on_prepared(lambda r: pytest.fail("no renderer is being prepared"))
    seen = []
    tri = np.array([[-1.0, -1.0, 2.0], [1.0, -1.0, 2.0], [0.0, 1.0, 2.0]], np.float32)
    K = np.array([[8.0, 0.0, 8.0], [0.0, 8.0, 8.0], [0.0, 0.0, 1.0]])

    def job(r):
        r.add_depth_mask("job", trimesh.Trimesh(tri, [[0, 1, 2]], process=False))
        depth = r.render_depth(K, np.eye(4), 16, 16, only=["job"], znear=0.1, zfar=10.0, culled=False)
        r.remove_mesh("job")
        seen.append((threading.current_thread().name, depth))

    gl.prepare(32, 32)
    assert gl.on_prepared(job)
    r = gl.take_prepared()
    try:
        assert len(seen) == 1 and seen[0][0] == "gl-prepare"  # done by then, in the renderer's own thread
        assert np.allclose(seen[0][1][8, 8], 2.0, atol=1e-3)
        assert "job" not in r.names
        assert not gl.on_prepared(job)  # handed over: the caller does the work itself
    finally:
        r.close()


def _scene(d):
    """A 4 m floor, a 0.4 m box (a plain OBJ: an array object) on it, three posed frames, a sun."""
    trimesh.creation.box([4.0, 4.0, 0.1]).apply_translation([0, 0, -0.05]).export(d / "scene.ply")
    box = trimesh.creation.box([0.4, 0.4, 0.4]).apply_translation([0, 0, 0.2])
    (d / "o.mtl").write_text("newmtl m\nKd 0.8 0.2 0.1\n")
    lines = ["mtllib o.mtl", "usemtl m"] + [f"v {x!r} {y!r} {z!r}" for x, y, z in box.vertices.tolist()]
    (d / "o.obj").write_text("\n".join(lines + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in box.faces.tolist()]))
    write_posed_frames(d, N, W, H)
    key = KeyLight("directional", tuple(np.array([-0.6, -0.3, 0.74]) / np.linalg.norm([-0.6, -0.3, 0.74])))
    light = SceneLight(constant_sh([0.15] * 3), (replace(key, intensity=0.6, size=0.02),)).with_relative()
    write_light(d / "sun.json", light)


def _composite(d, out, **kw):
    from occlusar.camera import COLMAP, parse_intrinsics
    from occlusar.composite.config import CompositeConfig
    from occlusar.composite.run import run_composite

    cfg = CompositeConfig(
        video=d / "frames",
        virtual=[d / "o.obj"],
        output=out / "frames",
        masks_dir=out / "masks",
        poses_in=d / "poses.txt",
        intrinsics=parse_intrinsics("80,80,48,32", COLMAP),
        mesh=d / "scene.ply",
        light=str(d / "sun.json"),
        moving="off",
        overwrite=True,
        force=True,
        workspace=out / "ws",
        **kw,
    )
    return run_composite(cfg).stats


def test_the_maps_are_drawn_by_the_prepared_renderer_no_second_context(tmp_path, monkeypatch, no_prepared):
    """With a key light the maps' 4 depth renders are made by the run's own renderer in `prepare`'s thread
    (no GL context of the maps' own: its first draws generate their code again, ~0.1 CPU s), and the
    frames and masks are those of maps rendered at the loop's start, byte for byte."""
    from occlusar.composite.light_pass import LightPass

    _scene(tmp_path)
    made, maps_by = [], []
    init, depth = gl.ArrayRenderer.__init__, gl.ArrayRenderer.render_depth

    def counted(self, *a, **k):
        made.append(threading.current_thread().name)
        init(self, *a, **k)

    def render_depth(self, K, cfw, width, height, *a, **k):
        if (width, height) == (256, 256):  # the maps' side (`composite.shadows.MAP_PX`)
            maps_by.append(threading.current_thread().name)
        return depth(self, K, cfw, width, height, *a, **k)

    with monkeypatch.context() as m:
        m.setattr(gl.ArrayRenderer, "__init__", counted)
        m.setattr(gl.ArrayRenderer, "render_depth", render_depth)
        m.setattr(LightPass, "_renders_here", lambda self: pytest.fail("the maps were rendered at the start"))
        stats = _composite(tmp_path, tmp_path / "early")
    assert stats["passes"]["light"]["shadows"] and stats["passes"]["light"]["frames_darkened"] == N
    assert made == ["gl-prepare"]
    assert maps_by == ["gl-prepare"] * 4
    with monkeypatch.context() as m:  # no early maps: rendered at the loop's start by the run's renderer
        m.setattr(LightPass, "early", lambda self, *a: None)
        _composite(tmp_path, tmp_path / "start")
    names = sorted(p.name for p in (tmp_path / "start" / "frames").glob("*.png"))
    assert len(names) == N
    for kind in ("frames", "masks"):
        for name in names:
            a = cv2.imread(str(tmp_path / "early" / kind / name), cv2.IMREAD_UNCHANGED)
            b = cv2.imread(str(tmp_path / "start" / kind / name), cv2.IMREAD_UNCHANGED)
            assert np.array_equal(a, b), (kind, name)
