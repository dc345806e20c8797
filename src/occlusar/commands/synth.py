"""`occlusar synth OUT`: render a synthetic scene with its full ground truth (photos, video, RGB-D, masks)."""

from __future__ import annotations

from pathlib import Path

import click

from ..console import summary


@click.command("synth")
@click.argument("out", type=click.Path(path_type=Path))
@click.option("--seed", type=int, default=0, show_default=True, help="Random seed (same seed, same scene).")
@click.option(
    "--video-only",
    is_flag=True,
    help="A phone video and its truth only: no photos, RGB-D or frame "
    "folder; a handheld path (the sweep with a hand's shake), 10 % of the frames motion-blurred "
    "(truth/video_blur.json), portrait, stored landscape with a 270 deg rotation tag.",
)
@click.option("--photos", "n_photos", type=int, default=24, show_default=True, help="Photos on an arc at two heights.")
@click.option("--photo-size", default="640x480", show_default=True, help="Photo resolution WxH.")
@click.option("--frames", "n_frames", type=int, default=90, show_default=True, help="Video frames.")
@click.option("--video-size", default="640x480", show_default=True, help="Video resolution WxH.")
@click.option("--fps", type=float, default=30.0, show_default=True)
@click.option(
    "--texture",
    type=click.Choice(["rich", "low", "repeated"]),
    default="rich",
    show_default=True,
    help="rich: unique multi-scale texture; low: nearly uniform; repeated: one tile repeated.",
)
@click.option("--specular", is_flag=True, help="Shiny objects (view-dependent highlights).")
@click.option("--rgbd-noise", is_flag=True, help="Kinect-like noise on the RGB-D depth (truth depth stays clean).")
@click.option("--no-rgbd", is_flag=True, help="Do not write the rgbd/ TUM folder.")
@click.option("--no-video-frames", is_flag=True, help="Do not write video_frames/ (video.mp4 only).")
@click.option(
    "--depth-format",
    type=click.Choice(["npy", "png"]),
    default="npy",
    show_default=True,
    help="Per-frame truth depth: float32 .npy metres, or 16-bit .png (metres * 5000).",
)
@click.option("--no-truth-depth", is_flag=True, help="Do not write truth/depth/ (derivable from scene.ply + poses).")
@click.option("--texture-px", type=int, default=1024, show_default=True, help="Texture resolution scale.")
@click.option(
    "--room",
    is_flag=True,
    help="Closed room (side walls, ceiling) with the video 3.4 m from the objects: "
    "depths 1.5-7 m, about half beyond fuse's default --max-depth.",
)
@click.option(
    "--furniture",
    is_flag=True,
    help="Thin objects too: a shelf, a table and a chair (2-4 cm boards and "
    "legs, sides the photos see only at grazing angles).",
)
@click.option(
    "--relief",
    is_flag=True,
    help="Fine relief too: a carved panel on the back wall and a bark-like trunk (0.5-3 cm ridges, bumps, hollows).",
)
@click.option(
    "--marker-size",
    type=click.FloatRange(0.0),
    default=0.0,
    show_default=True,
    help="Side in metres of a printed ArUco marker (DICT_4X4_50, id 0) lying on the floor; 0: none.",
)
@click.option(
    "--movers",
    type=click.IntRange(0),
    default=0,
    show_default=True,
    help="Textured person-sized things walking through the video only (never the photos): even ones "
    "between the camera and the virtual objects, odd ones behind the front object; the third of every "
    "four a door swinging open in front of the objects; in the truth masks.",
)
@click.option(
    "--layout",
    type=click.IntRange(-1),
    default=-1,
    show_default=True,
    help="Another layout of the real objects and video path, drawn from this number: each real object moved "
    "on the floor by up to 12 cm and turned by up to 30 deg, the video sweep's radius, height, arc and "
    "direction drawn (textures as the seed's); -1: the one layout, the same for every seed.",
)
@click.option(
    "--exposure-drift",
    type=click.FloatRange(0.0, 0.9),
    default=0.0,
    show_default=True,
    help="Smooth per-frame exposure and white-balance gain of the video, at most this far from 1 (0.3: +-30 %).",
)
@click.option(
    "--light",
    type=click.Choice(["none", "sun", "lamp"]),
    default="none",
    show_default=True,
    help="Light photos and video with a sky-like ambient and one key light casting shadows (a sun or "
    "a lamp); writes truth/light.json and truth/lit/ (frames with the virtual objects physically there).",
)
def command(
    out,
    seed,
    video_only,
    n_photos,
    photo_size,
    n_frames,
    video_size,
    fps,
    texture,
    specular,
    rgbd_noise,
    no_rgbd,
    no_video_frames,
    depth_format,
    no_truth_depth,
    texture_px,
    room,
    furniture,
    relief,
    marker_size,
    movers,
    layout,
    exposure_drift,
    light,
):
    """Write a seeded synthetic scene with ground truth to OUT (layout: `occlusar.synth` module doc)."""
    from ..synth import SynthConfig, generate_scene

    pw, ph = _size(photo_size, "--photo-size")
    vw, vh = _size(video_size, "--video-size")
    cfg = SynthConfig(
        seed=seed,
        n_photos=n_photos,
        photo_width=pw,
        photo_height=ph,
        n_frames=n_frames,
        video_width=vw,
        video_height=vh,
        fps=fps,
        texture=texture,
        specular=specular,
        texture_px=texture_px,
        rgbd=not no_rgbd,
        rgbd_noise=rgbd_noise,
        video_frames=not no_video_frames,
        depth_format=depth_format,
        truth_depth=not no_truth_depth,
        marker_size=marker_size,
        room=room,
        furniture=furniture,
        relief=relief,
        movers=movers,
        layout=layout,
        exposure_drift=exposure_drift,
        light=light,
    )
    if video_only:
        from ..synth.handheld import video_only_config

        cfg = video_only_config(cfg)
    s = generate_scene(out, cfg)
    summary(
        "synthetic scene",
        [
            ("folder", str(s.root)),
            ("photos", len(s.photos)),
            ("video frames", s.n_frames),
            (
                "occluded fraction of virtual objects",
                f"{s.stats['occluded_fraction_min']:.2f}-{s.stats['occluded_fraction_max']:.2f}",
            ),
            *(
                [("frames with a mover in front of a virtual object", s.stats.get("frames_mover_in_front", 0))]
                if movers
                else []
            ),
            ("time", f"{s.wall_s:.1f} s"),
        ],
    )


def _size(text: str, opt: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise click.BadParameter(f"expected WxH like 640x480, got {text!r}", param_hint=opt) from None
    if w < 16 or h < 16:
        raise click.BadParameter(f"{text} is too small", param_hint=opt)
    return w, h
