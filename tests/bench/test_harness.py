import subprocess
import sys
from pathlib import Path

import pytest

from occlusar.bench.harness import MemoryWatch, decode_encode, median_interleaved, ping_pong

SAMPLE_VIDEO = Path(__file__).resolve().parents[2] / "data" / "sample_scene" / "video.mp4"


def test_median_interleaved_keeps_each_variants_median_run_and_interleaves():
    order = []
    seq = {"a": iter([3.0, 1.0, 2.0]), "b": iter([10.0, 30.0, 20.0])}

    def variant(name):
        def run():
            order.append(name)
            return {"wall_s": next(seq[name]), "name": name}

        return run

    runs = median_interleaved({"a": variant("a"), "b": variant("b")}, repeat=3)
    assert order == ["a", "b"] * 3
    assert runs["a"]["wall_s"] == 2.0 and runs["a"]["repeats"] == [3.0, 1.0, 2.0]
    assert runs["b"]["wall_s"] == 20.0


def _allocating_child(mb: int, in_worker: bool) -> subprocess.Popen:
    body = f"b = bytearray({mb} * 2**20); b[::4096] = b'x' * len(b[::4096]); import time; time.sleep(0.6)"
    code = (
        body
        if not in_worker
        else f"import subprocess, sys; subprocess.run([sys.executable, '-c', {body!r}], check=True)"
    )
    return subprocess.Popen([sys.executable, "-c", code])


@pytest.mark.parametrize("in_worker", [False, True], ids=["own", "worker"])
def test_memory_watch_sees_the_command_and_its_workers(in_worker):
    p = _allocating_child(300, in_worker)
    with MemoryWatch(p.pid) as mem:
        p.wait()
    assert p.returncode == 0
    assert mem.peak_mb > 250, mem.peak_mb  # the 300 MiB touched, by the process itself or its child
    assert mem.samples


@pytest.mark.skipif(not SAMPLE_VIDEO.exists(), reason="no bundled sample video")
def test_decode_encode_writes_every_frame(tmp_path):
    from occlusar.video_io import open_frames

    out = decode_encode(SAMPLE_VIDEO, tmp_path / "copy.mp4")
    src = open_frames(SAMPLE_VIDEO)
    assert out["frames"] == src.count > 0
    assert open_frames(tmp_path / "copy.mp4").count == src.count
    assert out["fps"] > 0 and out["decode_s"] + out["encode_s"] <= out["wall_s"] + 1e-6


def test_ping_pong_walks_back_and_forth_without_jumps():
    idx = ping_pong(4, 11)
    assert idx == [0, 1, 2, 3, 2, 1, 0, 1, 2, 3, 2]
    assert ping_pong(1, 3) == [0, 0, 0]
