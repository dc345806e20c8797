"""video_io.read_ahead: a source's items in order from a thread of their own, errors in order, stopped when left."""

import threading

import pytest

from occlusar.video_io import read_ahead


class Source:
    def __init__(self, n=40, fail_at=None):
        self.n, self.fail_at, self.threads, self.closed_in = n, fail_at, set(), None
        self.made = 0

    def frames(self):
        try:
            for i in range(self.n):
                self.threads.add(threading.current_thread().name)
                if i == self.fail_at:
                    raise RuntimeError(f"corrupt frame {i}")
                self.made += 1
                yield i, i / 30.0, bytes([i % 256])
        finally:
            self.closed_in = threading.current_thread().name


def test_items_come_in_order_from_the_decoder_thread():
    src = Source()
    assert [i for i, _, _ in read_ahead(src.frames())] == list(range(40))
    assert src.threads == {"frame-decoder"}
    assert src.closed_in == "frame-decoder"


def test_an_error_comes_after_the_items_before_it():
    got = []
    with pytest.raises(RuntimeError, match="frame 7"):
        for i, _, _ in read_ahead(Source(fail_at=7).frames()):
            got.append(i)
    assert got == list(range(7))


def test_leaving_early_stops_the_thread_and_closes_the_source():
    src = Source(n=10_000)
    it = read_ahead(src.frames(), depth=3)
    for i, _, _ in it:
        if i == 2:
            break
    it.close()
    assert src.closed_in == "frame-decoder"
    assert src.made < 10  # a few frames ahead, not the whole source
    assert not any(t.name == "frame-decoder" for t in threading.enumerate())
