"""How many cores each stage of one `occlusar reconstruct` keeps busy: the command's process tree's CPU read from
/proc every 0.5 s while it runs, then each stage's wall and CPU seconds from its `started` (local time, to the
second) and `wall_s` in the workspace's manifest, and the mapping stage's split into COLMAP's mapper (the log's
first line to its "Elapsed time") and the adjustments after it.

    python benchmarks/reconstruct_cores.py -- PHOTOS -w WS [reconstruct options]
    python benchmarks/reconstruct_cores.py -- OUT/room300/photos -w /tmp/ws300 --matcher retrieval \
        --quality draft --until mesh --workers 0

A stage at about 1 core of 2 leaves the other idle (the mapper: one thread, for the same model every run).
Linux only (/proc).
"""

from __future__ import annotations

import datetime
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

_TICK = os.sysconf("SC_CLK_TCK")


def _stat(pid: int) -> list[str] | None:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None


def tree_cpu(root: int) -> float:
    """CPU seconds of `root` (its own, and its children that ended and were waited for) and of its live
    descendants."""
    children: dict[int, list[int]] = {}
    for name in os.listdir("/proc"):
        if name.isdigit() and (st := _stat(int(name))) is not None:
            children.setdefault(int(st[1]), []).append(int(name))
    st = _stat(root)
    total = sum(int(v) for v in st[11:15]) / _TICK if st else 0.0
    todo = list(children.get(root, []))
    while todo:
        pid = todo.pop()
        if (st := _stat(pid)) is not None:
            total += (int(st[11]) + int(st[12])) / _TICK
        todo += children.get(pid, [])
    return total


def _clock(line: str) -> float | None:
    """The local time of a glog line (`I20261225 13:31:44.461966 ...`) as a POSIX time."""
    m = re.match(r"[IWEF](\d{8}) (\d\d:\d\d:\d\d\.\d+)", line)
    if not m:
        return None
    when = datetime.datetime.strptime(f"{m[1]} {m[2]}", "%Y%m%d %H:%M:%S.%f")
    return when.timestamp()


def main() -> None:
    if "--" not in sys.argv:
        raise SystemExit(__doc__)
    args = sys.argv[sys.argv.index("--") + 1 :]
    ws = Path(args[args.index("-w") + 1])
    samples: list[tuple[float, float]] = []
    proc = subprocess.Popen(
        [sys.executable, "-m", "occlusar", "reconstruct", *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    while proc.poll() is None:
        samples.append((time.time(), tree_cpu(proc.pid)))
        time.sleep(0.5)
    err = proc.stderr.read().decode(errors="replace")
    if proc.returncode != 0:
        raise SystemExit(f"reconstruct exited {proc.returncode}: {err.strip().splitlines()[-1:]}")

    def cpu_at(t: float) -> float:
        return max((c for s, c in samples if s <= t), default=0.0)

    print(f"{'stage':14s} {'wall s':>8s} {'CPU s':>8s} {'cores':>6s}")
    stages = json.loads((ws / "manifest.json").read_text())["stages"]
    for name, st in stages.items():
        if not st.get("started") or not st.get("wall_s"):
            continue
        t = datetime.datetime.fromisoformat(st["started"]).timestamp()
        c = cpu_at(t + st["wall_s"]) - cpu_at(t)
        print(f"{name:14s} {st['wall_s']:8.1f} {c:8.1f} {c / st['wall_s']:6.2f}")
    print(f"{'whole':14s} {samples[-1][0] - samples[0][0]:8.1f} {samples[-1][1]:8.1f}")
    log = ws / "logs" / "mapping.log"
    if log.is_file() and "mapping" in stages:
        lines = log.read_text(errors="replace").splitlines()
        start = next((t for t in map(_clock, lines) if t is not None), None)
        end = next((_clock(ln) for ln in reversed(lines) if "Elapsed time" in ln), None)
        if start and end:
            print(
                f"mapping: COLMAP's mapper {end - start:.1f} s ({cpu_at(end) - cpu_at(start):.1f} CPU s), the "
                f"adjustments after it and the writes {stages['mapping']['wall_s'] - (end - start):.1f} s"
            )


if __name__ == "__main__":
    main()
