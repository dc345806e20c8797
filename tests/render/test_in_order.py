"""`render.threads.InOrder`: calls run in submission order on one thread; an error reaches the caller."""

import threading
import time

import pytest

from occlusar.render.threads import InOrder


def test_calls_run_in_order_on_one_thread_and_errors_reach_the_caller():
    seen, threads = [], set()

    def work(i):
        time.sleep(0.002 * (i % 3))  # uneven durations: the order must not come from them
        seen.append(i)
        threads.add(threading.current_thread().name)

    stage = InOrder(work, "test-in-order", depth=2)
    for i in range(20):
        stage.submit(i)
    stage.drain()
    assert seen == list(range(20)) and len(threads) == 1 and threading.current_thread().name not in threads

    def fail(i):
        if i == 3:
            raise ValueError("frame 3")

    bad = InOrder(fail, "test-in-order-fail", depth=2)
    with pytest.raises(ValueError, match="frame 3"):
        for i in range(10):
            bad.submit(i)
        bad.drain()
    bad.close()
    stage.close()
