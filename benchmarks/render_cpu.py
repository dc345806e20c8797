"""The compositor's renders alone: thread-CPU ms a frame of `OcclusionRenderer.render_occluded` at a generator
scene's true video poses (the occluded pass without its depth read back, then the pass without the scene, as
the frame loop draws them with edge snapping), and a hash of the pixels drawn (the same hash = the same
pixels, for a change meant to be speed only).

    PYOPENGL_PLATFORM=egl .venv/bin/python benchmarks/render_cpu.py SCENE [FRAMES] [--profile]

SCENE: an `occlusar synth` folder (its true mesh as the occluder, its objects in its world frame). Run it
with PYTHONPATH=OTHER/src for another tree (a tree without the depth switch draws the depth too).
"""

from __future__ import annotations

import hashlib
import inspect
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
os.environ.setdefault("LP_NUM_THREADS", "0")  # as the composite runs it


def main() -> None:
    import trimesh

    from occlusar.geometry import invert
    from occlusar.render.composite import OcclusionRenderer
    from occlusar.render.virtual import load_virtual
    from occlusar.synth.generate import read_truth

    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    scene, n = Path(args[0]), int(args[1]) if len(args) > 1 else 60
    tr = read_truth(scene)
    objs = [load_virtual(p) for p in sorted((scene / "virtual").glob("*.obj"))]
    mesh = trimesh.load(tr.scene_ply, force="mesh", process=False)
    occ = OcclusionRenderer(tr.K_video, *tr.video_size, objs, mesh)
    no_depth = {"depth": False} if "depth" in inspect.signature(occ.render_occluded).parameters else {}
    poses = [invert(T) for T in tr.video_world_from_cam[:n]]

    def frame(cfw, h=None):
        for p in occ.render_occluded(cfw, **no_depth):
            if h is not None:
                h.update(p.rgb.tobytes())
                h.update(p.alpha.tobytes())
        for p in occ.render_occluded(cfw, occlusion=False):
            if h is not None:
                h.update(p.alpha.tobytes())

    frame(poses[0])  # programs compiled, buffers made
    h = hashlib.sha1()
    t = time.thread_time()
    for cfw in poses:
        frame(cfw, h)
    dt = time.thread_time() - t
    print(f"{dt * 1000 / len(poses):.2f} thread-CPU ms a frame over {len(poses)} frames; pixels {h.hexdigest()[:12]}")
    if "--profile" in sys.argv:
        import cProfile
        import pstats

        pr = cProfile.Profile()
        pr.enable()
        for cfw in poses:
            frame(cfw)
        pr.disable()
        pstats.Stats(pr).sort_stats("tottime").print_stats(20)
    occ.close()


if __name__ == "__main__":
    main()
