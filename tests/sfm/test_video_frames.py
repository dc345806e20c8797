"""The keyframes stage's measurement of a video: times from the frames' timestamps (variable frame rate)."""

from fractions import Fraction

import numpy as np

from occlusar.sfm.video_frames import measure_video
from occlusar.video_io import open_frames


def _vfr_video(path, times_s):
    """An H.264 file whose frames carry the given presentation times (ms time base): a variable frame rate."""
    import av

    rng = np.random.default_rng(0)
    base = rng.integers(0, 255, (60, 80, 3), dtype=np.uint8)
    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264", rate=30)
        s.width, s.height, s.pix_fmt = 80, 60, "yuv420p"
        s.time_base = Fraction(1, 1000)
        s.codec_context.time_base = Fraction(1, 1000)
        for i, t in enumerate(times_s):
            f = av.VideoFrame.from_ndarray(np.roll(base, i, axis=1), format="rgb24")
            f.pts, f.time_base = int(round(t * 1000)), Fraction(1, 1000)
            for p in s.encode(f):
                c.mux(p)
        for p in s.encode():
            c.mux(p)


def test_times_follow_the_timestamps(tmp_path):
    times = [0.0, 0.033, 0.066, 0.2, 0.233, 0.5, 0.533, 0.9]
    _vfr_video(tmp_path / "vfr.mp4", times)
    t, sharp, tracks, diag = measure_video(open_frames(tmp_path / "vfr.mp4"), 640)
    assert np.allclose(t, times, atol=2e-3)
    assert len(sharp) == len(tracks) == len(times) and diag == np.hypot(80, 60)


def _parallax_video(path, n=30):
    """Textured discs at 2-6 m seen by a camera sliding sideways: parallax between frames."""
    import cv2

    from occlusar.video_io import VideoWriter

    rng = np.random.default_rng(1)
    X = np.c_[rng.uniform(-3, 3, 400), rng.uniform(-2, 2, 400), rng.uniform(2, 6, 400)]
    colours = rng.integers(40, 255, (400, 3))
    with VideoWriter(path, 30, 200, 150) as vw:
        for i in range(n):
            img = np.full((150, 200, 3), 30, np.uint8)
            Xc = X - [0.04 * i, 0, 0]
            uv = 150 * Xc[:, :2] / Xc[:, 2:3] + [100, 75]
            for (u, v), z, c in sorted(zip(uv, Xc[:, 2], colours), key=lambda t: -t[1]):
                cv2.circle(img, (int(u), int(v)), max(2, int(12 / z)), tuple(int(x) for x in c), -1)
            vw.write(img)


def test_an_interrupted_keyframes_stage_leaves_nothing_and_reruns(tmp_path, monkeypatch):
    import pytest
    from PIL import Image

    from occlusar.sfm.keyframes import KeyframeConfig
    from occlusar.sfm.video_frames import run_keyframes
    from occlusar.workspace import Workspace

    video = tmp_path / "slide.mp4"
    _parallax_video(video)
    ws = Workspace(tmp_path / "ws")
    saved, real_save = [], Image.Image.save

    def failing_save(self, fp, *a, **k):
        if len(saved) == 2:
            raise OSError(28, "No space left on device")
        saved.append(fp)
        return real_save(self, fp, *a, **k)

    monkeypatch.setattr(Image.Image, "save", failing_save)
    with pytest.raises(OSError):
        run_keyframes(ws, video, KeyframeConfig(min_parallax=0.01))
    assert not ws.keyframes_dir.exists() and not ws.keyframes_path.exists()
    assert ws.stage("keyframes").status == "failed" and not list(ws.root.glob(".tmp-*"))
    monkeypatch.setattr(Image.Image, "save", real_save)
    res = run_keyframes(ws, video, KeyframeConfig(min_parallax=0.01))
    names = [k["name"] for k in res.record["keyframes"]]
    assert len(names) >= 3 and sorted(p.name for p in ws.keyframes_dir.iterdir()) == names
    assert run_keyframes(ws, video, KeyframeConfig(min_parallax=0.01)).skipped
