"""Per-frame passes (composite.passes): every hook is called once per frame, in order, and what a pass
changes reaches the outputs; with no pass the output is the plain composite."""

import cv2
import numpy as np

import occlusar.composite.run as run
from occlusar.composite.passes import FramePass
from occlusar.workspace import Workspace

from .conftest import N, composite_args, run_cli


class Recorder(FramePass):
    """Darkens the plate of frame 1 before compositing, paints the corner of every output after."""

    name = "recorder"

    def __init__(self):
        self.calls = []

    def start(self, run_info):
        self.calls.append(("start", run_info.width, run_info.height, len(run_info.objects)))

    def before(self, frame):
        self.calls.append(("before", frame.i, frame.cam_from_world is not None))
        if frame.i == 1:
            frame.rgb = (frame.rgb // 2).astype(np.uint8)

    def after(self, frame):
        self.calls.append(("after", frame.i, frame.mask is not None and bool(frame.mask.any())))
        frame.out = frame.out.copy()
        frame.out[:4, :4] = (0, 255, 0)

    def finish(self):
        return {"frames": sum(c[0] == "after" for c in self.calls)}


def test_a_pass_sees_every_frame_and_its_changes_reach_the_outputs(small_scene, tmp_path, monkeypatch):
    s = small_scene
    # the plain composite: no pass (no light.json in the workspace, and no shadows)
    assert run_cli(*composite_args(s, "-o", tmp_path / "plain", "--masks", tmp_path / "plain_m", "--no-shadows")) == 0
    rec = Recorder()
    monkeypatch.setattr(run, "frame_passes", lambda inputs: [rec])
    assert run_cli(*composite_args(s, "-o", tmp_path / "out", "--masks", tmp_path / "m")) == 0
    assert rec.calls[0] == ("start", 96, 64, 1)
    assert [c[:2] for c in rec.calls[1:]] == [(h, i) for i in range(N) for h in ("before", "after")]
    assert all(c[2] for c in rec.calls[1:])  # every frame has a pose and shows the box
    out = [cv2.imread(str(tmp_path / "out" / f"{i:06d}.png"))[..., ::-1] for i in range(N)]
    plain = [cv2.imread(str(tmp_path / "plain" / f"{i:06d}.png"))[..., ::-1] for i in range(N)]
    assert all((o[:4, :4] == (0, 255, 0)).all() for o in out)
    outside = [(p.astype(int), o.astype(int)) for p, o in zip(plain, out)]
    corner = np.zeros(plain[0].shape[:2], bool)
    corner[:4, :4] = True
    frame1 = cv2.imread(str(s["frames"] / "000001.png"))[..., ::-1].astype(int)
    keep = ~corner & (outside[1][0] == frame1).all(axis=2)  # no object drawn there: the plate, halved by the pass
    assert keep.sum() > 0.5 * keep.size and np.array_equal(outside[1][1][keep], frame1[keep] // 2)
    assert np.array_equal(outside[0][1][~corner], outside[0][0][~corner])  # frame 0: only the corner
    for i in range(N):  # the masks are the plain composite's
        a = cv2.imread(str(tmp_path / "m" / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(a, cv2.imread(str(tmp_path / "plain_m" / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED))
    rec_stats = Workspace(s["ws"]).stage("composite").stats
    assert rec_stats["passes"] == {"recorder": {"frames": N}}


def test_the_objects_depth_is_read_only_for_the_moving_pass(small_scene, tmp_path, monkeypatch):
    """`--moving auto` on a scene mesh without appearance turns the moving pass off: the frames' renders then
    read no objects' depth back (no pass reads it); `--moving on` would need an appearance, so a pass named
    "moving" stands for it and the depth is read."""
    from occlusar.composite.frames import FrameCompositor

    seen = []
    render = FrameCompositor.render

    def spy(self, cfw, tally):
        seen.append(self.objects_depth)
        return render(self, cfw, tally)

    monkeypatch.setattr(FrameCompositor, "render", spy)
    assert run_cli(*composite_args(small_scene, "--moving", "auto", "-o", tmp_path / "a")) == 0
    assert seen and not any(seen)  # the mesh has no colours: the pass is off, nothing reads the depth

    class Moving(FramePass):
        name = "moving"

        def finish(self) -> dict:  # what the summary prints of the moving pass
            return {"frames_in_front": 0, "hidden_virtual_px": 0, "frames_with_movers": 0, "seconds": 0.0}

    monkeypatch.setattr(run, "frame_passes", lambda inputs: [Moving()])
    seen.clear()
    assert run_cli(*composite_args(small_scene, "--moving", "auto", "-o", tmp_path / "b", "--force")) == 0
    assert seen and all(seen)
