"""The studio without a browser: its objects are composite's placements, it is safe by default, and bad input
is one line."""

import fcntl
import http.client
import json
import os
import socket

import numpy as np
import pytest

from occlusar.cli import main
from occlusar.errors import InputError
from occlusar.render.placement import scene_from_object
from occlusar.studio.objects import Placements, equivalent_options, load_model
from occlusar.studio.safety import check_port, is_local, workspace_file, writer_of

OBJ = "object_front.obj"


def _run(*args) -> int:
    with pytest.raises(SystemExit) as e:
        main(list(args))
        raise SystemExit(0)
    return e.value.code


def test_objects_are_the_options_composite_applies(synth_scene):
    model = load_model(synth_scene / "virtual" / OBJ)
    pl = Placements()
    a = pl.add(model, (0.5, 0.25, 0.0), "0.5,0.25,0.0", yaw_deg=20.0, scale=2.0, obj_up="z", anchor="base")
    S = np.diag([2.0, 2.0, 2.0, 1.0])
    np.testing.assert_array_equal(
        a.matrix(), scene_from_object(S, np.array(a.point), 20.0, "z", "m", bounds=model.bounds)
    )
    b = pl.duplicate(a.name, (1.0, 0.0, 0.0))
    assert b.name == "object_front_2" and b.at == "1.5,0.25,0.0" and b.yaw_deg == 20.0
    moved = pl.update(b.name, point=(2.0, 0.0, 0.0), yaw_deg=-10.0)
    assert moved.at == "2.0,0.0,0.0"
    opts = equivalent_options(pl.placed())
    assert opts.count("--virtual") == 2 and opts.count("--scale") == 2  # per-object options line up
    pl.remove(a.name)
    assert list(pl.items) == ["object_front_2"]
    with pytest.raises(InputError, match="no placed object"):
        pl.remove("nope")
    restored = Placements()
    assert restored.load(pl.placed(), {str(model.path): model}) == []
    np.testing.assert_allclose(restored.get("object_front_2").matrix(), moved.matrix(), atol=1e-12)


def test_only_loopback_is_local():
    assert is_local("127.0.0.1") and is_local("::1") and is_local("localhost")
    assert not is_local("0.0.0.0") and not is_local("192.168.1.10")


def test_a_port_in_use_is_one_line():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(InputError, match=f"port {port} on 127.0.0.1 is in use"):
            check_port("127.0.0.1", port)


@pytest.mark.parametrize("name", ["../x.json", "/etc/passwd", "a/b.json", ".hidden", "x" * 200, "..", ""])
def test_typed_file_names_stay_in_the_workspace(tmp_path, name):
    with pytest.raises(InputError):
        workspace_file(tmp_path, name)
    assert workspace_file(tmp_path, "placement_2.json") == (tmp_path / "studio" / "placement_2.json").resolve()


def test_a_workspace_being_written_is_seen(tmp_path):
    lock = tmp_path / ".lock"
    assert writer_of(lock) is None
    lock.write_text(json.dumps({"pid": 2**22 + 12345, "command": "reconstruct", "since": "then"}))
    assert writer_of(lock) is None  # left by a process that died: not held
    fd = os.open(lock, os.O_RDWR | os.O_CREAT)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps({"pid": os.getpid(), "command": "reconstruct", "since": "now"}).encode(), 0)
        assert writer_of(lock) == f"occlusar reconstruct (pid {os.getpid()}, since now)"
    finally:
        os.close(fd)
    assert writer_of(lock) is None  # released (the pid is alive, the lock is free)


def test_read_only_while_reconstruct_writes_and_no_path_traversal(units_workspace, synth_scene):
    from occlusar.studio.server import Studio
    from occlusar.workspace import Workspace

    root, _ = units_workspace
    with Workspace(root).write_lock("reconstruct"):
        st = Studio(root, [synth_scene / "virtual" / OBJ], port=0)
    url = st.start()
    try:
        assert st.read_only and "being written by occlusar reconstruct" in st.gui_banner.content
        with pytest.raises(InputError, match="read-only"):
            st.save()
        conn = http.client.HTTPConnection("127.0.0.1", st.server.get_port(), timeout=10)
        for path in ["/../manifest.json", "/%2e%2e/%2e%2e/etc/passwd", "/..%2fmanifest.json"]:
            conn.request("GET", path)
            r = conn.getresponse()
            r.read()
            assert r.status == 404, path
        conn.request("GET", "/")
        r = conn.getresponse()
        assert r.status == 200 and b"<html" in r.read().lower()
    finally:
        st.stop()
    assert url.startswith("http://127.0.0.1:")


def test_bad_input_is_one_line(units_workspace, synth_scene, tmp_path, capsys):
    root, _ = units_workspace
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "manifest.json").write_text(json.dumps({"version": 1, "stages": {}}))
    broken = tmp_path / "broken.obj"
    broken.write_text("v 0 0 0\nv 1 0 0\nf 1 2 9\n")
    cases = [
        (["-w", str(empty)], "has no scene mesh"),
        (["-w", str(tmp_path / "nowhere")], "is not an occlusar workspace"),
        (["-w", str(root), "--virtual", str(broken)], "broken.obj"),
        (["-w", str(root), "--port", "70000"], "--port must be 0-65535"),
    ]
    for args, message in cases:
        capsys.readouterr()
        assert _run("studio", *args) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and message in err, err
    assert not (tmp_path / "nowhere").exists()


def test_the_render_button_composites_over_a_photo(units_workspace, synth_scene):
    import cv2

    from occlusar.studio.server import Studio

    root, _ = units_workspace
    st = Studio(root, [synth_scene / "virtual" / OBJ], port=0)
    st.start()
    try:
        with pytest.raises(InputError, match="nothing placed"):
            st.render_photo("photo_001.jpg")
        st.gui_up.value = "z"
        st.place("object_front", np.array([0.0, 0.0, 0.0]), "0.0,0.0,0.0")
        frame = st.render_photo("photo_001.jpg")
    finally:
        st.stop()
    photo = cv2.imread(str(root / "images" / "photo_001.jpg"))[..., ::-1]
    drawn = np.any(np.abs(frame.astype(int) - photo.astype(int)) > 30, axis=2)
    assert frame.shape == photo.shape and 0.002 < drawn.mean() < 0.5  # the object, over part of the photo


def test_the_tracked_path_is_the_last_composite_poses(units_workspace, tmp_path):
    from occlusar.poses_io import write_tum
    from occlusar.studio.scene import tracked_path
    from occlusar.workspace import Workspace

    ws = Workspace(tmp_path / "ws")
    T = [np.eye(4) for _ in range(3)]
    for i, M in enumerate(T):
        M[:3, 3] = [i, 0.0, 1.0]
    write_tum(tmp_path / "poses.txt", np.arange(3) / 10.0, T)
    with ws.run_stage("composite", {"video": str(tmp_path / "v.mp4")}, {}) as st:
        st.outputs = {"poses_out": tmp_path / "poses.txt"}
    np.testing.assert_allclose(tracked_path(ws, tmp_path / "v.mp4"), [[0, 0, 1], [1, 0, 1], [2, 0, 1]])
    assert tracked_path(ws, tmp_path / "other.mp4") is None and tracked_path(ws, None) is None


def test_the_frame_slider_composites_a_posed_video_frame(workspace_copy, synth_scene):
    from occlusar.poses_io import read_tum, write_tum
    from occlusar.studio.server import Studio
    from occlusar.workspace import Workspace

    from .conftest import UNITS

    root, _ = workspace_copy
    video = synth_scene / "video.mp4"
    times, world_from_cam = read_tum(synth_scene / "truth" / "video_world_from_cam.txt")
    for T in world_from_cam:
        T[:3, 3] *= UNITS
    write_tum(root / "poses.txt", times, world_from_cam)
    with Workspace(root).run_stage("composite", {"video": str(video)}, {}) as rec:  # as composite --poses records
        rec.outputs = {"poses_out": root / "poses.txt"}
    st = Studio(root, [synth_scene / "virtual" / OBJ], video=video, port=0)
    st.start()
    try:
        assert st.frames.count == 6 and st.gui_frame.max == 5
        st.gui_up.value = "z"
        st.place("object_front", np.array([0.0, 0.0, 0.0]), "0.0,0.0,0.0")
        frame = st.render_frame(3)
        raw = st.frames.frame(3)
        with pytest.raises(InputError, match="outside"):
            st.render_frame(6)
    finally:
        st.stop()
    drawn = np.any(np.abs(frame.astype(int) - raw.astype(int)) > 30, axis=2)
    assert 0.002 < drawn.mean() < 0.5


def test_listening_beyond_loopback_warns():
    from occlusar.studio.server import host_warning

    assert host_warning("127.0.0.1") is None
    assert "anyone who can reach this machine" in host_warning("0.0.0.0")


@pytest.mark.slow
def test_the_composite_button_runs_composite_with_its_progress(workspace_copy, synth_scene, monkeypatch):
    import occlusar.studio.server as server
    from occlusar.poses_io import read_tum, write_tum
    from occlusar.studio.server import Studio
    from occlusar.workspace import Workspace

    from .conftest import UNITS

    root, _ = workspace_copy
    video = synth_scene / "video.mp4"
    times, world_from_cam = read_tum(synth_scene / "truth" / "video_world_from_cam.txt")
    for T in world_from_cam:
        T[:3, 3] *= UNITS
    write_tum(root / "poses.txt", times, world_from_cam)
    with Workspace(root).run_stage("composite", {"video": str(video)}, {}) as rec:
        rec.outputs = {"poses_out": root / "poses.txt"}
    st = Studio(root, [synth_scene / "virtual" / OBJ], video=video, port=0)
    st.start()
    try:
        st.gui_up.value = "z"
        st.place("object_front", np.array([0.0, 0.0, 0.0]), "0.0,0.0,0.0")
        seen, real = [], server.run_occlusar  # the name the server module calls
        monkeypatch.setattr(
            server, "run_occlusar", lambda argv, cb: real(argv, lambda d, t: (seen.append((d, t)), cb(d, t)))
        )
        out = st.composite_video()
        assert seen and seen[-1][1] == 6  # the frame bar reached the page
    finally:
        st.stop()
    assert out == root / "studio" / "composite.mp4" and out.stat().st_size > 1000
    assert st.gui_progress.value == 100.0 and st.gui_result.content.startswith("<video")
    assert (root / "studio" / "placement.json").is_file()  # saved first: what the command reads
