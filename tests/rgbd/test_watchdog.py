"""A call that hangs becomes a one-line StageFailed naming it: CallBudget alone and through `occlusar fuse`.

The hangs are simulated by waits far longer than the (tiny) budgets; each test releases its hang at the
end, so no stuck thread outlives it (a stuck one would make the process exit early, by design).
"""

import json
import threading

import cv2
import numpy as np
import pytest

from occlusar.cli import main
from occlusar.errors import StageFailed
from occlusar.geometry import invert
from occlusar.rgbd import watchdog
from occlusar.rgbd.watchdog import CallBudget


@pytest.fixture
def hang():
    """A function that blocks for up to 60 s, released (and its thread gone) when the test ends."""
    release = threading.Event()
    yield lambda *a, **k: release.wait(60)
    release.set()
    for t in watchdog.stuck_threads():
        t.join(10)
    assert not watchdog.stuck_threads()


def test_a_call_past_its_budget_is_a_stage_failure_naming_it(hang):
    budget = CallBudget(0.05, "fuse")
    assert budget.run("frame 1/9 (a.png)", lambda x: x + 1, 1) == 2  # a quick call passes its result
    with pytest.raises(ValueError, match="bad frame"):  # and its exceptions
        budget.run("frame 2/9 (b.png)", _raise, ValueError("bad frame"))
    with pytest.raises(StageFailed) as e:
        budget.run("frame 3/9 (c.png)", hang)
    msg = str(e.value)
    assert msg.startswith("fuse: frame 3/9 (c.png) did not finish within 0.05 s") and "\n" not in msg
    assert len(watchdog.stuck_threads()) == 1
    with pytest.raises(StageFailed, match="still stuck"):  # nothing else is queued behind a stuck call
        budget.run("frame 4/9 (d.png)", lambda: 0)
    assert CallBudget(0, "fuse").run("no limit", lambda: 7) == 7


def _raise(e):
    raise e


def _write_tum(root, K, world_from_cams, planes_depth, size=(160, 120)):
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    lines_rgb, lines_depth = [], []
    for i, w in enumerate(world_from_cams):
        d = planes_depth(K, invert(w), *size)
        name = f"{i:06d}.png"
        cv2.imwrite(str(root / "depth" / name), np.round(d * 5000).astype(np.uint16))
        cv2.imwrite(str(root / "rgb" / name), np.full((size[1], size[0], 3), 120, np.uint8))
        lines_rgb.append(f"{i / 30:.6f} rgb/{name}")
        lines_depth.append(f"{i / 30:.6f} depth/{name}")
    (root / "rgb.txt").write_text("\n".join(lines_rgb) + "\n")
    (root / "depth.txt").write_text("\n".join(lines_depth) + "\n")
    (root / "intrinsics.json").write_text(json.dumps({"K": K.tolist()}))


def small_sequence(scene, root):
    """Six 160x120 frames of the planes scene in TUM layout under `root`; their world_from_cam poses (6, 4, 4)."""
    K, planes_depth, look_at = scene
    K = K.copy()
    K[:2] *= 0.5
    K[:2, 2] = (np.array([159.5, 119.5]) + 0.5) * 0.5 - 0.5  # the 320x240 camera at 160x120
    cams = [look_at((0.1 + 0.01 * i, -0.5, 1.0), (0.7, 2.0, 0.3)) for i in range(6)]
    _write_tum(root, K, cams, planes_depth)
    return cams


def test_fuse_stops_with_one_line_naming_the_frame_that_hangs(scene, tmp_path, capsys, monkeypatch, hang):
    small_sequence(scene, tmp_path / "rgbd")

    from occlusar.rgbd.tsdf import TSDFVolume

    calls = []
    real = TSDFVolume.integrate

    def integrate(self, *a):
        calls.append(1)
        return hang() if len(calls) == 3 else real(self, *a)  # the third frame's fusion never returns

    monkeypatch.setattr(TSDFVolume, "integrate", integrate)
    ws = tmp_path / "ws"
    try:
        main(["fuse", str(tmp_path / "rgbd"), "-w", str(ws), "--frame-timeout", "0.5"])
        code = 0
    except SystemExit as e:
        code = e.code
    err = capsys.readouterr().err.strip()
    assert code == StageFailed.exit_code
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert "frame 3/6 (000002.png) did not finish within 0.5 s" in err
    record = json.loads((ws / "manifest.json").read_text())["stages"]["fuse"]
    assert record["status"] == "failed" and "frame 3/6 (000002.png)" in record["error"]


def test_a_process_left_with_a_stuck_call_ends_at_exit_with_the_stage_failure_code():
    import subprocess
    import sys

    code = (
        "import time\n"
        "from occlusar.errors import StageFailed\n"
        "from occlusar.rgbd.watchdog import CallBudget\n"
        "try:\n"
        "    CallBudget(0.05, 'fuse').run('frame 1/1 (x.png)', time.sleep, 120)\n"
        "except StageFailed as e:\n"
        "    print(e, flush=True)\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    # exit code 0 would mean a normal interpreter exit; the stuck thread makes it end through os._exit
    assert p.returncode == StageFailed.exit_code, p.stderr
    assert p.stdout.strip() == (
        "fuse: frame 1/1 (x.png) did not finish within 0.05 s (stuck in a library call?); stopped"
    )


def test_a_process_that_fused_through_the_budget_exits_cleanly():
    import subprocess
    import sys

    # a volume the idle worker thread kept alive would outlive Open3D's teardown: leak report, exit code 1
    code = (
        "import numpy as np\n"
        "from occlusar.rgbd.tsdf import TSDFVolume\n"
        "from occlusar.rgbd.watchdog import CallBudget\n"
        "K = np.array([[300.0, 0, 159.5], [0, 300, 119.5], [0, 0, 1]])\n"
        "vol = TSDFVolume(0.01, 4.0, 4.0, 4000)\n"
        "budget = CallBudget(60, 'fuse')\n"
        "budget.run('frame 1/1', vol.integrate, np.full((240, 320), 2.0, np.float32),\n"
        "           np.zeros((240, 320, 3), np.uint8), K, np.eye(4))\n"
        "budget.run('mesh', vol.extract_mesh, 0.5)\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and "Open3D WARNING" not in p.stderr, p.stderr[-2000:]
