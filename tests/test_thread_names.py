"""The helper threads carry their names into the kernel (/proc), where per-thread CPU is read."""

import sys
import threading
from pathlib import Path

import pytest

from occlusar.render.threads import InOrder
from occlusar.thread_names import name_native

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc and prctl are Linux's")


def _comm() -> str:
    return Path(f"/proc/self/task/{threading.get_native_id()}/comm").read_text().strip()


def test_a_thread_takes_its_python_name_cut_to_the_kernel_s_15_bytes():
    got = []

    def run():
        name_native()
        got.append(_comm())

    t = threading.Thread(target=run, name="composite-reader-long-name")
    t.start()
    t.join()
    assert got == ["composite-reade"]


def test_the_finisher_pool_s_thread_is_named():
    pool = InOrder(lambda: _comm(), "composite-finish")
    try:
        fut = pool.pool.submit(_comm)
        assert fut.result() == "composite-finis"
    finally:
        pool.close()
