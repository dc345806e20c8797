"""Time from `occlusar studio` starting to a drawn page: the URL printed, then the mesh on the canvas.

    python benchmarks/studio_page.py WS [--runs 3] [--virtual OBJ]

Starts `occlusar studio -w WS --port 0` as a subprocess, opens the URL it prints in Debian's chromium (headless,
software WebGL, driven by Playwright) and takes screenshots until more than 20 % of the scene area (below the
viewer's notice, left of its panel) is coloured: the textured mesh (background and grid are grey). Prints each
run and the medians.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import time

import cv2
import numpy as np

CHROMIUM_ARGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox"]


def coloured_fraction(png: bytes) -> float:
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    area = img[120:, 320:750].astype(int)
    return float(np.mean(area.max(2) - area.min(2) > 40))


def one_run(browser, ws: str, virtual: list[str]) -> tuple[float, float]:
    t0 = time.perf_counter()
    cmd = [sys.executable, "-m", "occlusar", "studio", "-w", ws, "--port", "0"]
    for v in virtual:
        cmd += ["--virtual", v]
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env={**os.environ, "PYOPENGL_PLATFORM": "egl"},
    )
    try:
        url = next(m.group(1) for line in proc.stdout if (m := re.search(r"studio: (http://\S+)", line)))
        t_url = time.perf_counter() - t0
        page = browser.new_page(viewport={"width": 1100, "height": 650})
        page.goto(url)
        while coloured_fraction(page.screenshot(timeout=180_000)) <= 0.2:
            pass
        t_drawn = time.perf_counter() - t0
        page.close()
    finally:
        proc.terminate()
        proc.wait(30)
    return t_url, t_drawn


def main() -> None:
    from playwright.sync_api import sync_playwright

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("workspace")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--virtual", action="append", default=[])
    ap.add_argument("--chromium", default="/usr/bin/chromium")
    a = ap.parse_args()
    times = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=a.chromium, args=CHROMIUM_ARGS)
        for i in range(a.runs):
            t_url, t_drawn = one_run(browser, a.workspace, a.virtual)
            times.append((t_url, t_drawn))
            print(f"run {i}: URL after {t_url:.1f} s, mesh drawn after {t_drawn:.1f} s", flush=True)
        browser.close()
    u, d = np.median(times, axis=0)
    print(f"median of {a.runs}: URL {u:.1f} s, drawn {d:.1f} s (load {os.getloadavg()[0]:.1f})")


if __name__ == "__main__":
    main()
