"""A refresh re-measures the tracks: points that SIFT matches again take the fresh SIFT positions."""

import numpy as np

from occlusar.track import Tracker, TrackerConfig


def _refresh_seen(synth, tmap, **cfg):
    """Track 5 frames with a refresh every 2; returns, per refresh, the guided SIFT matches (xy (M, 2),
    point rows (M,)) and the tracks right after it (xy (N, 2), point rows (N,))."""
    import cv2

    cv2.setRNGSeed(0)
    tr = Tracker(tmap, synth.camera, TrackerConfig(refresh_every=2, refresh_every_healthy=2, lift=False, **cfg))
    seen, guided, refresh = [], tr._guided_matches, tr._refresh

    def record_guided(gray, cfw):
        seen.append(guided(gray, cfw))
        return seen[-1]

    def record_refresh(gray, sol):
        out = refresh(gray, sol)
        seen[-1] = (*seen[-1], tr._tr_xy.copy(), tr._tr_pid.copy())
        return out

    tr._guided_matches, tr._refresh = record_guided, record_refresh
    poses = [tr.process(f) for f in synth.frames[:5]]
    assert all(p.cam_from_world is not None for p in poses)
    return seen


def _offsets(seen):
    """Distance (px) between each kept track and the SIFT match of the same point, over all refreshes."""
    d = []
    for sxy, spid, txy, tpid in seen:
        common, si, ti = np.intersect1d(spid, tpid, return_indices=True)
        d.append(np.linalg.norm(sxy[si] - txy[ti], axis=1))
    return np.concatenate(d)


def test_refresh_replaces_tracked_positions_by_sift(synth, synth_map):
    seen = _refresh_seen(synth, synth_map)
    assert len(seen) >= 1 and all(len(s) == 4 for s in seen)
    d = _offsets(seen)
    assert len(d) >= 50 and len(seen) == 2
    # every point SIFT matched again sits where SIFT found it (without the replacement the KLT positions
    # stay, a fraction of a pixel away)
    assert np.abs(d).max() < 1e-3
