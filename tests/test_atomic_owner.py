"""atomic.owner_alive: a killed writer that its parent has not reaped (a zombie) no longer owns its temporaries."""

import os
import subprocess
import sys
import time

from occlusar.atomic import owner_alive


def test_a_zombie_writer_is_not_alive():
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    deadline = time.time() + 30
    while time.time() < deadline:  # exited, not reaped yet: a zombie
        with open(f"/proc/{p.pid}/stat", "rb") as f:
            if f.read().rsplit(b")", 1)[1].split()[0] == b"Z":
                break
        time.sleep(0.05)
    try:
        assert not owner_alive(f".tmp-{p.pid}-0123abcd-a.npz")
    finally:
        p.wait()
    assert owner_alive(f".tmp-{os.getpid()}-0123abcd-a.npz")
