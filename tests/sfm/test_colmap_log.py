import sys
import threading
import time

from occlusar.console import progress_shown
from occlusar.sfm.colmap_adapter import colmap_log


def test_contexts_in_two_threads_do_not_interleave(tmp_path):
    """One thread's context ending while another's is open restored, and closed, what the other had set up:
    sys.stderr was left on a closed file and the next progress bar raised."""
    before = sys.stderr
    inside, seen = threading.Event(), []

    def first():
        with colmap_log(tmp_path / "a.log"):
            inside.set()
            time.sleep(0.3)
            seen.append(("first", time.monotonic()))

    t = threading.Thread(target=first)
    t.start()
    inside.wait()
    with colmap_log(tmp_path / "b.log"):
        seen.append(("second", time.monotonic()))
    t.join()
    assert [name for name, _ in seen] == ["first", "second"]  # the second waited for the first to end
    assert sys.stderr is before and not sys.stderr.closed
    assert progress_shown() in (True, False)


def test_nested_in_one_thread(tmp_path):
    before = sys.stderr
    with colmap_log(tmp_path / "a.log"):
        with colmap_log(tmp_path / "b.log"):
            print("inner", file=sys.stderr)
        print("outer", file=sys.stderr)
    assert sys.stderr is before and not sys.stderr.closed


def test_a_closed_stderr_shows_no_bar(monkeypatch):
    class Closed:
        closed = True

        def isatty(self):
            raise ValueError("I/O operation on closed file.")

    monkeypatch.delenv("OCCLUSAR_PROGRESS", raising=False)
    monkeypatch.setattr(sys, "stderr", Closed())
    assert progress_shown() is False
