import subprocess
import sys

import pytest


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the /proc clock is Linux's")
def test_the_process_start_is_when_the_interpreter_began():
    # psutil's create_time adds the boot time in whole seconds: it put a process started 0.05 s ago 0.8 s back
    code = (
        "import time; t0 = time.time()\n"
        "from occlusar.composite.run import _process_start\n"
        "start, clock = _process_start(); print(clock, t0 - start)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    clock, before_first_line = out.stdout.split()
    assert clock == "proc"
    assert -0.02 <= float(before_first_line) < 0.5  # the interpreter's own start, within the kernel's 10 ms ticks
