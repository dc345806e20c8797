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
