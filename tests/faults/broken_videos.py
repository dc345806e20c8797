"""Broken copies of the bundled sample video, made in the test: cut mid-stream, a corrupt packet, empty, an image.

`clip(src, dst, n)`: the first `n` frames of `src` re-muxed (no re-encoding) into an MP4 whose index
comes first (`movflags=faststart`), so that a copy cut short still opens and its first frames decode.
"""

from __future__ import annotations

import shutil
from pathlib import Path

SAMPLE_VIDEO = Path(__file__).resolve().parents[2] / "data" / "sample_scene" / "video.mp4"
SAMPLE_PHOTO = SAMPLE_VIDEO.parent / "photos" / "photo_000.jpg"


def clip(src: Path, dst: Path, n: int) -> Path:
    """`dst`: the first `n` video packets of `src` (from its first keyframe), index at the front."""
    import av

    with av.open(str(src)) as inp, av.open(str(dst), "w", options={"movflags": "faststart"}) as out:
        s = inp.streams.video[0]
        o = out.add_stream_from_template(s)
        k = 0
        for p in inp.demux(s):
            if p.dts is None:
                continue
            if k >= n:
                break
            p.stream = o
            out.mux(p)
            k += 1
    return dst


def packet_spans(path: Path) -> list[tuple[int, int]]:
    """(byte offset, size) of every video packet of `path`, in stream order."""
    import av

    with av.open(str(path)) as c:
        return [(p.pos, p.size) for p in c.demux(c.streams.video[0]) if p.size]


def cut_mid_stream(src: Path, dst: Path) -> Path:
    """`src` cut in the middle of its packet data (a copy interrupted mid-transfer)."""
    spans = packet_spans(src)
    pos, size = spans[len(spans) // 2]
    dst.write_bytes(src.read_bytes()[: pos + size // 2])
    return dst


def corrupt_packet(src: Path, dst: Path, which: int | None = None) -> Path:
    """`src` with the bytes of one packet (the middle one by default) overwritten by garbage."""
    spans = packet_spans(src)
    pos, size = spans[len(spans) // 2 if which is None else which]
    data = bytearray(src.read_bytes())
    data[pos : pos + size] = bytes((i * 37 + 11) % 256 for i in range(size))
    dst.write_bytes(bytes(data))
    return dst


def empty(dst: Path) -> Path:
    dst.write_bytes(b"")
    return dst


def image_as_video(dst: Path) -> Path:
    """A JPEG photo renamed .mp4."""
    shutil.copy(SAMPLE_PHOTO, dst)
    return dst
