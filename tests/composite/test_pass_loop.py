"""The frame loop's two parts (`composite.run._PassLoop`): a pipelined pass's `after` runs on the finisher thread
in frame order, a pass that is not pipelined keeps the blending and the `after` hooks before it on the calling
thread, frames are held while a pass is not ready; and `Rendered.drawn` holds every pixel the mask can get
after edge snapping. No GL: a stand-in compositing step."""

import threading

import numpy as np

from occlusar.composite.frames import Rendered
from occlusar.composite.passes import FramePass, FrameState
from occlusar.composite.run import _PassLoop
from occlusar.render.composite import Occluded
from occlusar.render.edge_refine import EdgeRefine, refine_patch
from occlusar.render.threads import InOrder


class Step:
    """`FrameCompositor`'s two parts, recording the thread of each."""

    def __init__(self, log):
        self.log = log

    def render(self, cfw, tally):
        self.log.append(("render", threading.get_ident()))
        return "drawn"

    def finish(self, rgb, rendered, tally):
        self.log.append(("finish", threading.get_ident()))
        return rgb + 1, None, rgb


class Pass(FramePass):
    def __init__(self, name, log, pipelined, ready_after=0):
        self.name, self.log, self.pipelined, self.ready_after = name, log, pipelined, ready_after
        self.renders = 0

    def ready(self):
        return self.renders >= self.ready_after or len(self.log) > 200

    def before(self, frame):
        self.log.append((f"{self.name}.before", frame.i))

    def render(self, frame):
        assert frame.rendered == "drawn" and frame.out is None  # the renders, not yet blended
        self.renders += 1
        self.log.append((f"{self.name}.render", frame.i))

    def after(self, frame):
        assert frame.out is not None
        self.log.append((f"{self.name}.after", frame.i, threading.get_ident()))


def _run(passes, log, frames=5):
    step = Step(log)
    loop = _PassLoop(passes, step, tally=None)
    written = []
    fin = InOrder(lambda item: written.append(loop.finish(item)[0]), "test-finish")
    for i in range(frames):
        for item in loop.render(FrameState(i, i / 30, np.full((2, 2, 3), i, np.uint8), np.eye(4))):
            fin.submit(item)
    for item in loop.flush():
        fin.submit(item)
    fin.drain()
    fin.close()
    return written


def test_pipelined_after_hooks_run_on_the_finisher_in_order_and_others_on_the_calling_thread():
    me = threading.get_ident()
    log = []
    written = _run([Pass("a", log, pipelined=True), Pass("b", log, pipelined=True)], log)
    assert [int(w[0, 0, 0]) for w in written] == [1, 2, 3, 4, 5]  # every frame blended once, in order
    after = [e for e in log if e[0].endswith(".after")]
    assert [(e[0], e[1]) for e in after] == [(p, i) for i in range(5) for p in ("a.after", "b.after")]
    assert all(e[2] != me for e in after)
    assert all(e[1] != me for e in log if e[0] == "finish")

    log = []
    _run([Pass("m", log, pipelined=False), Pass("l", log, pipelined=True)], log)
    by = {e[0]: e[2] for e in log if e[0].endswith(".after")}
    assert by["m.after"] == me and by["l.after"] != me  # the GL thread's pass, then the finisher's
    assert all(e[1] == me for e in log if e[0] == "finish")
    for i in range(5):  # on the GL thread: before, render, its pass's render, blending, its after
        mine = [e[0] for e in log if e[0] not in ("render", "finish") and e[1] == i and e[0] != "l.after"]
        assert mine == ["m.before", "l.before", "m.render", "l.render", "m.after"], mine


def test_frames_are_held_while_a_pass_is_not_ready_and_none_is_lost():
    log = []
    written = _run([Pass("l", log, pipelined=True, ready_after=10**9)], log, frames=_PassLoop.HOLD + 3)
    assert len(written) == _PassLoop.HOLD + 3
    # the first HOLD frames rendered before the pass's first `render`, then the pass caught up
    first = next(k for k, e in enumerate(log) if e[0] == "l.render")
    assert sum(e[0] == "render" for e in log[:first]) == _PassLoop.HOLD
    assert [e[1] for e in log if e[0] == "l.render"] == list(range(_PassLoop.HOLD + 3))


def test_the_drawn_region_holds_the_mask_after_edge_snapping():
    rng = np.random.default_rng(3)
    h, w = 400, 64  # snapping's band: 2 px at this height
    frame = np.zeros((h, w, 3), np.uint8)
    frame[:, 38:] = 200  # a colour edge the snapping pulls the occlusion edge to, beyond the visible part
    frame = np.clip(frame + rng.integers(0, 20, frame.shape), 0, 255).astype(np.uint8)
    cover = np.zeros((h, w), np.uint8)
    cover[8:390, 10:54] = 255  # the object without the scene
    alpha = cover.copy()
    alpha[:, 36:] = 0  # the scene hides it from x = 36 on (the frame's edge is at 38)
    rgb = np.dstack([cover] * 3) // 2
    occ = Occluded((5, 4, 5 + w, 4 + h), (rgb * (alpha[..., None] > 0)).astype(np.uint8), alpha, [])
    plain = Occluded(occ.roi, rgb.astype(np.uint8), cover, [])
    big = np.zeros((h + 10, w + 10, 3), np.uint8)
    big[4 : 4 + h, 5 : 5 + w] = frame
    params = EdgeRefine()
    snapped = refine_patch(big, occ, plain, params)
    assert np.any((snapped.alpha >= 128) & (alpha < 128))  # the snapping moved the edge beyond the visible part
    band = params.sizes(h + 10)[1]
    ((roi, where),) = Rendered([occ], [plain], None, None, band_px=band).drawn()
    assert roi == occ.roi
    assert np.all(where[snapped.alpha >= 128])  # the mask lies inside the drawn region
    assert not np.all(where[cover >= 128])  # and that region is tighter than the whole object
