"""Synthetic scenes with full ground truth: `generate_scene(out_dir, SynthConfig) -> SynthScene`.

Layout written under OUT::

    photos/photo_000.jpg ...        photo set on an arc at two heights (JPEG, EXIF FocalLength + FocalPlaneResolution)
    video.mp4, video_frames/000000.png ...   a smooth video along another path
    rgbd/                           TUM RGB-D layout of the same path: rgb.txt, depth.txt, associations.txt,
                                    rgb/*.png, depth/*.png (uint16, metres * 5000), groundtruth.txt, intrinsics.json
    truth/intrinsics.json           {"photos": {"width","height","K"}, "video": {...}}; K in COLMAP pixel convention (centre of pixel (r, c) at (c+0.5, r+0.5))
    truth/photos_world_from_cam.json  {photo name: 4x4 world_from_cam, OpenCV camera axes}
    truth/video_world_from_cam.txt  TUM format, one line per video frame
    truth/scene.ply                 the true scene mesh (world frame, metres, z up)
    truth/textured/scene.obj        the same with its textures (+ scene.mtl, one PNG per part): a textured scan
    truth/frame.json                the world frame: up, floor plane (z = 0), units, the printed floor marker if any
    truth/masks/000000.png ...      255 where a virtual pixel is visible after occlusion by the real scene
    truth/depth/000000.npy|png      per video frame true depth (metres)
    truth/mover_masks/000000.png    with --movers: 255 where a mover hides a virtual object, 128 mover elsewhere
    truth/movers.json               with --movers or --exposure-drift: the walks, per frame what they hide, gains
    virtual/object_behind.obj, object_front.obj (+ .mtl)   virtual objects in world coordinates
    truth/light.json, truth/lit/000000.png ...   with --light sun|lamp: the true light (`occlusar.light.model`)
                                    and each video frame with the virtual objects physically there, lit, casting shadows
"""

from .generate import SynthConfig, SynthScene, SynthTruth, generate_scene, read_truth, read_truth_depth

__all__ = ["SynthConfig", "SynthScene", "SynthTruth", "generate_scene", "read_truth", "read_truth_depth"]
