"""Model tracking: a camera pose for every video frame by PnP against the reconstruction.

API (for the compositor and the `track` command)::

    from occlusar.track import build_tracking_map, load_tracking_map, Tracker, TrackerConfig, FramePose
    tmap = load_tracking_map(ws)              # TrackingMap; built from ws.scene_model_dir + ws.database_path on first use
    camera = frame_camera(tmap, w, h)         # occlusar.camera.Camera: the reconstruction camera scaled to the frame
    tracker = Tracker(tmap, camera, TrackerConfig())
    fp = tracker.process(rgb)                 # rgb (h, w, 3) uint8, frames in order
    fp.cam_from_world                         # (4, 4) float64 reconstruction frame, OpenCV axes; None when lost
    fp.status, fp.confidence, fp.n_inliers, fp.reproj_err   # "tracked" | "relocalised" | "lost", 0..1, int, px

    res = run_tracking(ws, open_frames(path), TrackConfig())   # whole video -> TrackingResult

Lifting: Tracker(tmap, camera, cfg, mesh=trimesh_or_MeshCaster) lifts new corners onto the scene mesh
where the map's points are few (track.lifting; `run.make_tracker` takes the workspace's mesh); each FramePose
has a state TRACKED / LIMITED / LOST (track.states, `write_states` for the --states CSV).

Options: TrackerConfig(smooth=True) smooths the reported poses without lag (track.smoothing);
TrackConfig(estimate_focal=True) fits the video's focal length on its first frames (track.focal), for a
video from another camera or zoom than the photos. A lost frame has cam_from_world None: draw nothing on it.
PnP itself (RANSAC + refinement, projection) is track.pnp.
"""

from .map import TrackingMap, build_tracking_map, load_tracking_map, map_from_model, map_from_views
from .run import TrackConfig, TrackingResult, frame_camera, run_tracking
from .tracker import FramePose, Tracker, TrackerConfig

__all__ = [
    "TrackingMap",
    "build_tracking_map",
    "load_tracking_map",
    "map_from_model",
    "map_from_views",
    "TrackConfig",
    "TrackingResult",
    "frame_camera",
    "run_tracking",
    "FramePose",
    "Tracker",
    "TrackerConfig",
]
