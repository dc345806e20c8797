"""A tracking map from a synthetic scene's photos with exact depth (the true mesh rendered), so that a
benchmark times or scores the tracker, not the reconstruction."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import trimesh

from ..synth.generate import SynthTruth, read_truth
from ..track import TrackingMap, map_from_views
from ..view.offscreen import Renderer


def truth_tracking_map(scene: Path) -> tuple[TrackingMap, SynthTruth]:
    """(the map built from scene/photos and the true depth of each, the scene's truth)."""
    truth = read_truth(scene)
    w, h = truth.photo_size
    K = truth.K_photos  # COLMAP pixel convention, as the renderer takes
    views = []
    with Renderer(w, h) as r:
        r.add_mesh("scene", trimesh.load(truth.scene_ply, force="mesh"))
        for name, wfc in sorted(truth.photos_world_from_cam.items()):
            cfw = np.linalg.inv(wfc)
            rgb = cv2.imread(str(scene / "photos" / name))[..., ::-1]
            views.append(
                {"name": name, "rgb": rgb, "depth": r.render_depth(K, cfw, w, h), "K": K, "cam_from_world": cfw}
            )
    return map_from_views(views), truth
