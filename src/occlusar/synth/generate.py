"""Render a synthetic scene with its full ground truth (photos, video, RGB-D, masks, depth, mesh, poses).

Intrinsics convention of the truth: `K` is in COLMAP's pixel convention, the one pyrender and
`occlusar.render.Renderer` use: the image origin is the top-left CORNER of the top-left pixel, so the
centre of pixel (row r, col c) is at (u, v) = (c + 0.5, r + 0.5); cx = W / 2, cy = H / 2 (COLMAP's default
principal point). For OpenCV's convention (pixel centres at integers) subtract 0.5 from cx and cy.

Colour comes from pyrender (4x multisampled, resolved by averaging: unbiased). True depth and the
occlusion masks are ray cast exactly through the pixel centres (Open3D), NOT read from pyrender's depth
buffer: pyrender blits its 4x multisampled depth with GL_NEAREST, i.e. takes sample 0, which on Mesa
llvmpipe lies at (+0.375, +0.875) px from the pixel's top-left corner: its depth is sampled 0.125 px left
of and 0.375 px below the pixel centre (silhouettes in it appear shifted by (+0.125, -0.375) px). `tests/synth/test_generate.py` checks both numerically.
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..atomic import atomic_path, write_json
from ..camera import colmap_from_opencv, opencv_from_colmap
from ..console import progress
from ..errors import InputError
from ..geometry import invert, world_from_cam_looking_at
from ..light.model import write_light
from ..poses_io import read_tum, write_tum
from ..video_io import VideoWriter
from ..view.offscreen import Renderer
from ..view.raycast import MeshCaster
from .camera_paths import camera_path
from .handheld import blur_plan, motion_blur
from .layout import place_objects, sweep
from .lighting import LIGHTS, LitRenderer, truth_light
from .movers import apply_gain, build_movers, exposure_gains, mover_triangles
from .noise import KinectNoise, corrupt_depth
from .scene import (
    MARKER_LIFT,
    ROOM_VIDEO_RADIUS,
    SCENE_CENTER,
    VIRTUAL,
    build_scene,
    build_virtual,
    marker_mesh,
    photo_path,
    scene_geometry,
    video_path,
    write_obj_with_mtl,
)
from .textured import TEXTURED_DIR, write_textured_obj

log = logging.getLogger(__name__)

TUM_DEPTH_SCALE = 5000.0  # 16-bit depth PNG value per metre (TUM RGB-D convention)
FULL_FRAME_DIAG_MM = float(np.hypot(36.0, 24.0))
SENSOR_WIDTH_MM = 6.4  # pretend sensor width written to EXIF (focal in mm = fx * SENSOR_WIDTH_MM / width)


@dataclass
class SynthConfig:
    """Options of `occlusar synth` (every field is a command-line option)."""

    seed: int = 0  # random seed: same seed and options give the same scene, byte for byte
    n_photos: int = 24  # photos on an arc at two heights
    photo_width: int = 640
    photo_height: int = 480
    photo_focal: float = 0.80893  # focal in units of the photo width (4:3 photos: exactly 28 mm 35mm-equivalent)
    n_frames: int = 90  # video frames
    video_width: int = 640
    video_height: int = 480
    video_focal: float = 0.78  # focal length in units of the video width
    fps: float = 30.0
    texture: str = "rich"  # rich | low | repeated
    specular: bool = False  # shiny objects with view-dependent highlights
    texture_px: int = 1024  # objects get texture_px/2 square textures, floor and wall 2.5x texture_px
    jpeg_quality: int = 92
    rgbd: bool = True  # write the RGB-D (TUM layout) copy of the video
    rgbd_noise: bool = False  # Kinect-like noise on the RGB-D depth (the truth depth stays clean)
    video_frames: bool = True  # write the video as a folder of PNG frames too
    depth_format: str = "npy"  # truth depth per frame: npy (float32 metres) | png (uint16, /5000 m)
    truth_depth: bool = True  # write truth/depth/ (it can be re-derived from truth/scene.ply and the poses)
    marker_size: float = 0.0  # side (m) of a printed ArUco marker (DICT_4X4_50, id 0) on the floor; 0: none
    room: bool = False  # closed room (side walls, ceiling), video 3.4 m from the objects: depths 1.5-6+ m
    video_path: str = "sweep"  # sweep | close-up (synth.camera_paths: in to 0.6 m of a wall part few photos see)
    #                               | handheld (synth.handheld: the sweep with a hand's shake)
    blur_frames: float = 0.0  # fraction of video frames motion-blurred (synth.handheld); truth/video_blur.json
    video_rotation: int = 0  # display rotation (deg counter-clockwise) of video.mp4; frames and truth as shown
    furniture: bool = False  # thin objects too (shelf, table, chair: 2-4 cm boards and legs, grazing sides)
    relief: bool = False  # fine relief too (a carved wall panel, a bark-like trunk: synth.relief)
    movers: int = 0  # textured person-sized things walking through the video only (synth.movers)
    exposure_drift: float = 0.0  # per-frame exposure / white-balance gain of the video, at most this far from 1
    light: str = "none"  # none | sun | lamp: lit by one key light with cast shadows (synth.lighting)
    layout: int = -1  # -1: the one layout; N >= 0: real objects moved / turned, video sweep drawn (synth.layout)


@dataclass(frozen=True)
class SynthScene:
    """What `generate_scene` wrote: the root folder, the main paths and a few counts."""

    root: Path
    photos: list[Path]
    video: Path
    n_frames: int
    intrinsics: dict
    wall_s: float
    stats: dict = field(default_factory=dict)


def _K(width: int, height: int, focal: float) -> np.ndarray:
    f = focal * width
    return np.array([[f, 0, width / 2.0], [0, f, height / 2.0], [0, 0, 1.0]])


def _exif(width: int, height: int, fx: float):
    """EXIF focal length: FocalLengthIn35mmFilm (what COLMAP 4.x reads: fx = f35 * image diagonal / 43.27 mm,
    rounded to whole mm by the format) plus the exact FocalLength (mm) and FocalPlaneX/YResolution (px per cm)
    with fx = focal_mm * px_per_mm, for readers that use them."""
    from PIL import Image

    px_per_mm = width / SENSOR_WIDTH_MM
    exif = Image.Exif()
    exif[0x010F] = "occlusar"  # Make
    exif[0x0110] = "synth"  # Model
    ifd = exif.get_ifd(0x8769)  # Exif IFD
    ifd[0x920A] = round(fx / px_per_mm, 6)  # FocalLength, mm
    ifd[0xA20E] = px_per_mm * 10.0  # FocalPlaneXResolution, per cm
    ifd[0xA20F] = px_per_mm * 10.0  # FocalPlaneYResolution
    ifd[0xA210] = 3  # FocalPlaneResolutionUnit: cm
    ifd[0xA405] = int(round(fx * FULL_FRAME_DIAG_MM / np.hypot(width, height)))  # FocalLengthIn35mmFilm
    return exif


def _add_lights(renderer) -> None:
    """Two fixed world lights (view-independent Lambertian shading, as in a real room)."""

    pr = renderer.pyrender
    for pos, intensity in (((-2.0, -3.0, 3.5), 2.2), ((2.5, -1.0, 2.5), 1.2)):
        T = world_from_cam_looking_at(np.array(pos), np.zeros(3))
        # a pyrender light shines along its -z axis (OpenGL); world_from_cam_looking_at gives OpenCV axes (+z forward)
        T = T @ np.diag([1.0, -1.0, -1.0, 1.0])
        renderer.scene.add(pr.DirectionalLight(color=np.ones(3), intensity=intensity), pose=T)


def generate_scene(out_dir: str | Path, cfg: SynthConfig = SynthConfig(), force: bool = False) -> SynthScene:  # noqa: B008 - read, never mutated
    """Build, render and write a synthetic scene with its ground truth under `out_dir` (layout: module doc
    of `occlusar.synth`). Seeded by `cfg.seed`; returns the main paths and timings.

    A folder already holding a finished scene of the same config is kept as it is (files, and so their
    fingerprints, unchanged: downstream workspaces stay valid) unless `force`.
    """
    import json

    done = Path(out_dir) / "truth" / "stats.json"
    if not force and done.exists() and (Path(out_dir) / "truth" / "config.json").exists():
        try:
            # options added since the folder was written count as their defaults (its scene has not changed)
            stored = {**asdict(SynthConfig()), **json.loads((Path(out_dir) / "truth" / "config.json").read_text())}
            same = json.loads(json.dumps(stored)) == json.loads(json.dumps(asdict(cfg)))
            if same:
                intr = json.loads((Path(out_dir) / "truth" / "intrinsics.json").read_text())
                log.info("synthetic scene in %s is up to date", out_dir)
                return SynthScene(
                    Path(out_dir),
                    sorted((Path(out_dir) / "photos").glob("photo_*.jpg")),
                    Path(out_dir) / "video.mp4",
                    cfg.n_frames,
                    intr,
                    0.0,
                    json.loads(done.read_text()),
                )
        except (OSError, ValueError):
            pass

    if cfg.texture not in ("rich", "low", "repeated"):
        raise InputError(f"unknown texture {cfg.texture!r}: choose rich, low or repeated")
    if cfg.depth_format not in ("npy", "png"):
        raise InputError(f"unknown depth format {cfg.depth_format!r}: choose npy or png")
    if cfg.light not in LIGHTS:
        raise InputError(f"unknown light {cfg.light!r}: choose {', '.join(LIGHTS)}")
    if cfg.light != "none" and (cfg.movers or cfg.exposure_drift > 0):
        raise InputError("--light does not combine with movers or exposure drift")
    if cfg.n_photos < 0 or cfg.n_frames < 0:
        raise InputError("photo and frame counts must be >= 0")
    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    truth = out / "truth"
    done.unlink(missing_ok=True)
    rng = np.random.default_rng(cfg.seed)
    meshes = build_scene(
        rng, cfg.texture, cfg.specular, cfg.texture_px, room=cfg.room, furniture=cfg.furniture, relief=cfg.relief
    )
    place_objects(meshes, cfg.layout)  # its own generator: textures and photo path unchanged
    marker_corners = None
    if cfg.marker_size > 0:  # built without the seeded generator: the rest of the scene stays the same
        marker, marker_corners = marker_mesh(cfg.marker_size)
        meshes.append(marker)
    virtual = build_virtual()
    movers = build_movers(cfg.seed, cfg.movers, max(64, cfg.texture_px // 4))  # own generator: scene unchanged
    geometry = scene_geometry(meshes)
    truth.mkdir(exist_ok=True)
    with atomic_path(truth / "scene.ply") as tmp:
        geometry.export(tmp)
    # the true mesh with its textures too (truth/textured/scene.obj): tracking with a mesh alone
    write_textured_obj([(m.name, m.mesh) for m in meshes], truth / TEXTURED_DIR)
    (out / "virtual").mkdir(exist_ok=True)
    for name, m in virtual.items():
        write_obj_with_mtl(m, out / "virtual" / f"{name}.obj", VIRTUAL[name])

    Kp = _K(cfg.photo_width, cfg.photo_height, cfg.photo_focal)
    Kv = _K(cfg.video_width, cfg.video_height, cfg.video_focal)
    intr = {
        "photos": {"width": cfg.photo_width, "height": cfg.photo_height, "K": Kp.tolist()},
        "video": {"width": cfg.video_width, "height": cfg.video_height, "K": Kv.tolist(), "fps": cfg.fps},
        "convention": "COLMAP/pyrender: pixel (row r, col c) centre at (c+0.5, r+0.5); OpenCV cx, cy = these - 0.5",
        "depth_scale_png": TUM_DEPTH_SCALE,
    }
    write_json(truth / "intrinsics.json", intr)
    write_json(truth / "config.json", asdict(cfg))
    write_json(truth / "frame.json", frame_truth(cfg, marker_corners))

    renderer = Renderer(max(cfg.photo_width, cfg.video_width), max(cfg.photo_height, cfg.video_height))
    try:
        for m in meshes:
            renderer.add_mesh(m.name, m.mesh)
        for name, m in virtual.items():
            renderer.add_mesh(name, m)
        for m in movers:
            renderer.add_mesh(m.name, m.mesh)
        _add_lights(renderer)
        real = [m.name for m in meshes]
        t_ph = time.perf_counter()
        lit = None
        if cfg.light != "none":  # the light has its own generator: the scene and its paths stay the same
            light = truth_light(cfg.light, cfg.seed, SCENE_CENTER)
            write_light(truth / "light.json", light)
            lit = LitRenderer(
                renderer, real, geometry, {k: (m, VIRTUAL[k]) for k, m in virtual.items()}, light, cfg.seed
            )
        photos = _write_photos(renderer, out, cfg, Kp, rng, real, lit)
        t_vid = time.perf_counter()
        stats = _write_video(renderer, out, cfg, Kv, geometry, virtual, movers, lit)
        t_end = time.perf_counter()
    finally:
        renderer.close()
    stats.update(
        photos=len(photos),
        scene_faces=int(len(geometry.faces)),
        build_s=round(t_ph - t0, 2),
        photos_s=round(t_vid - t_ph, 2),
        video_s=round(t_end - t_vid, 2),
    )
    wall = time.perf_counter() - t0
    write_json(truth / "stats.json", stats)
    log.info("synthetic scene in %s: %d photos, %d frames, %.1f s", out, len(photos), cfg.n_frames, wall)
    return SynthScene(out, photos, out / "video.mp4", cfg.n_frames, intr, wall, stats)


def frame_truth(cfg: SynthConfig, marker_corners: np.ndarray | None) -> dict:
    """truth/frame.json: the world frame's up, floor plane and units, and the printed marker if any."""
    out = {
        "up": [0.0, 0.0, 1.0],
        "floor_plane": {"normal": [0.0, 0.0, 1.0], "d": 0.0},
        "units": "metres",
        "metres_per_unit": 1.0,
        "marker": None,
        "convention": "floor plane: points X with normal . X = d; z up, floor at z = 0",
    }
    if marker_corners is not None:
        out["marker"] = {
            "dictionary": "DICT_4X4_50",
            "id": 0,
            "size_m": cfg.marker_size,
            "lift_m": MARKER_LIFT,
            "corners": np.asarray(marker_corners).tolist(),
            "corner_order": "OpenCV: top-left, top-right, bottom-right, bottom-left",
        }
    return out


def _write_photos(renderer, out: Path, cfg: SynthConfig, K, rng, real, lit=None) -> list[Path]:
    from PIL import Image

    folder = out / "photos"
    folder.mkdir(exist_ok=True)
    poses = photo_path(rng, cfg.n_photos)
    exif = _exif(cfg.photo_width, cfg.photo_height, K[0, 0])
    truth, paths = {}, []
    for i, world_from_cam in enumerate(progress(poses, len(poses), "photos", "img")):
        if lit is not None:
            rgb = lit.render(K, invert(world_from_cam), cfg.photo_width, cfg.photo_height, with_virtual=False)[0]
        else:
            rgb, _ = renderer.render(K, invert(world_from_cam), cfg.photo_width, cfg.photo_height, only=real, light=0.0)
        p = folder / f"photo_{i:03d}.jpg"
        with atomic_path(p) as tmp:
            Image.fromarray(rgb).save(tmp, format="JPEG", quality=cfg.jpeg_quality, exif=exif)
        truth[p.name] = world_from_cam.tolist()
        paths.append(p)
    write_json(out / "truth" / "photos_world_from_cam.json", truth)
    return paths


def _write_depth_png(path: Path, depth: np.ndarray) -> None:
    import cv2

    d = np.clip(np.round(depth * TUM_DEPTH_SCALE), 0, 65535).astype(np.uint16)
    with atomic_path(path) as tmp:
        cv2.imwrite(str(tmp), d)


def _write_video(renderer, out: Path, cfg: SynthConfig, K, geometry, virtual: dict, movers: list, lit=None) -> dict:
    """Video (mp4 + frames), per-frame truth depth and occlusion masks, RGB-D TUM folder; with movers,
    truth/mover_masks/ and truth/movers.json too (`_mover_truth`)."""
    import cv2
    import trimesh

    real_caster = MeshCaster(geometry.vertices, geometry.faces)
    v = trimesh.util.concatenate(list(virtual.values()))
    virtual_caster = MeshCaster(v.vertices, v.faces)
    mover_names = {m.name for m in movers}
    static = [n for n in renderer.names if n not in virtual and n not in mover_names]
    gains = exposure_gains(cfg.seed, cfg.n_frames, cfg.exposure_drift)

    w, h, n = cfg.video_width, cfg.video_height, cfg.n_frames
    if n == 0:
        return {"frames": 0, "virtual_visible_px_mean": 0.0, "occluded_fraction_min": 0.0, "occluded_fraction_max": 0.0}

    poses = (
        video_path(n, radius=ROOM_VIDEO_RADIUS, height=1.3)
        if cfg.room
        else camera_path(cfg.video_path, n, sweep(cfg.layout, video_path), cfg.seed, cfg.fps)
    )
    blur = blur_plan(n, cfg.blur_frames, cfg.seed, w)
    times = np.arange(n) / cfg.fps
    dirs = {
        k: out / k
        for k in ("video_frames", "truth/masks", "truth/depth", "rgbd/rgb", "rgbd/depth", "truth/mover_masks")
    }
    for k, d in dirs.items():
        if (
            k == "video_frames"
            and not cfg.video_frames
            or k.startswith("rgbd")
            and not cfg.rgbd
            or k == "truth/depth"
            and not cfg.truth_depth
            or k == "truth/mover_masks"
            and not movers
        ):
            continue
        d.mkdir(parents=True, exist_ok=True)
    visible_px, occluded_px, rgb_lines, depth_lines, assoc, mover_rows = [], [], [], [], [], []
    noise_rng = np.random.default_rng(cfg.seed + 1)
    with VideoWriter(out / "video.mp4", cfg.fps, w, h, rotation=cfg.video_rotation) as vw:
        for i, world_from_cam in enumerate(progress(poses, n, "video", "frame")):
            cam_from_world = invert(world_from_cam)
            s = i / max(n - 1, 1)
            present = _place_movers(renderer, movers, s)
            if lit is not None:  # and the truth frame with the virtual objects physically there (truth/lit/)
                rgb, lit_truth, _ = lit.render(K, cam_from_world, w, h)
                _write_lit_truth(out / "truth" / "lit" / f"{i:06d}.png", lit_truth)
            else:
                rgb, _ = renderer.render(K, cam_from_world, w, h, only=static + present, light=0.0)
            rgb = apply_gain(rgb, gains[i]) if cfg.exposure_drift > 0 else rgb
            rays = real_caster.pixel_rays(K, cam_from_world, w, h)  # exact depth at pixel centres (module doc)
            depth, vdepth = real_caster.depth_of_rays(rays, w, h), virtual_caster.depth_of_rays(rays, w, h)
            if movers:
                depth, mover_px = _with_movers(depth, vdepth, movers, s, rays, w, h)
                with atomic_path(dirs["truth/mover_masks"] / f"{i:06d}.png") as tmp:
                    cv2.imwrite(str(tmp), mover_px)
                mover_rows.append(
                    {
                        "frame": i,
                        "present": present,
                        "hidden_virtual_px": int((mover_px == 255).sum()),
                        "mover_px": int((mover_px > 0).sum()),
                    }
                )
            if i in blur:
                rgb = motion_blur(rgb, *blur[i])
            mask = (vdepth > 0) & ((depth == 0) | (vdepth < depth))
            visible_px.append(int(mask.sum()))
            occluded_px.append(int(((vdepth > 0) & ~mask).sum()))
            name = f"{i:06d}.png"
            vw.write(rgb)
            bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
            if cfg.video_frames:
                with atomic_path(dirs["video_frames"] / name) as tmp:
                    cv2.imwrite(str(tmp), bgr)
            with atomic_path(dirs["truth/masks"] / name) as tmp:
                cv2.imwrite(str(tmp), mask.astype(np.uint8) * 255)
            if not cfg.truth_depth:
                pass
            elif cfg.depth_format == "npy":
                with atomic_path(dirs["truth/depth"] / f"{i:06d}.npy") as tmp:
                    with open(tmp, "wb") as f:
                        np.save(f, depth.astype(np.float32))
            else:
                _write_depth_png(dirs["truth/depth"] / name, depth)
            if cfg.rgbd:
                with atomic_path(dirs["rgbd/rgb"] / name) as tmp:
                    cv2.imwrite(str(tmp), bgr)
                d = corrupt_depth(depth, noise_rng, KinectNoise()) if cfg.rgbd_noise else depth
                _write_depth_png(dirs["rgbd/depth"] / name, d)
                t = f"{times[i]:.6f}"
                rgb_lines.append(f"{t} rgb/{name}")
                depth_lines.append(f"{t} depth/{name}")
                assoc.append(f"{t} rgb/{name} {t} depth/{name}")
    write_tum(out / "truth" / "video_world_from_cam.txt", times, poses)
    if blur:
        write_json(
            out / "truth" / "video_blur.json",
            {
                "blurred_frames": sorted(blur),
                "length_px_direction_deg": {str(k): v for k, v in blur.items()},
                "rotation": cfg.video_rotation,
                "convention": "frame indices 0-based as decoded; sizes as shown",
            },
        )
    if movers:
        write_json(out / "truth" / "movers.json", _mover_truth(movers, mover_rows, gains))
    elif cfg.exposure_drift > 0:
        write_json(out / "truth" / "movers.json", _mover_truth([], [], gains))
    if cfg.rgbd:
        hdr = "# occlusar synthetic RGB-D sequence (TUM layout); depth PNG uint16 = metres * 5000\n"
        for fname, lines in (("rgb.txt", rgb_lines), ("depth.txt", depth_lines), ("associations.txt", assoc)):
            with atomic_path(out / "rgbd" / fname) as tmp:
                tmp.write_text(hdr + "\n".join(lines) + "\n")
        write_tum(out / "rgbd" / "groundtruth.txt", times, poses)
        K_cv = opencv_from_colmap(K)  # Open3D / OpenCV pixel convention (pixel centres at integers), as TUM's own K
        write_json(
            out / "rgbd" / "intrinsics.json",
            {
                "width": w,
                "height": h,
                "K": K_cv.tolist(),
                "convention": "OpenCV (pixel centres at integers)",
                "depth_scale": TUM_DEPTH_SCALE,
                "noise": cfg.rgbd_noise,
            },
        )
    vis = np.array(visible_px)
    occ = np.array(occluded_px)
    frac = occ / np.maximum(vis + occ, 1)
    return {
        "frames": n,
        "virtual_visible_px_mean": float(vis.mean()) if n else 0.0,
        "occluded_fraction_min": float(frac.min()) if n else 0.0,
        "occluded_fraction_max": float(frac.max()) if n else 0.0,
        "frames_mover_in_front": sum(r["hidden_virtual_px"] > 0 for r in mover_rows),
    }


def _write_lit_truth(path: Path, rgb: np.ndarray) -> None:
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        cv2.imwrite(str(tmp), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))


def _place_movers(renderer, movers: list, s: float) -> list[str]:
    """Pose the movers at time fraction `s`; the names of those present."""
    present = []
    for m in movers:
        T = m.world_from_mover(s)
        if T is not None:
            renderer.set_pose(m.name, T)
            present.append(m.name)
    return present


def _with_movers(depth: np.ndarray, vdepth: np.ndarray, movers: list, s: float, rays, w: int, h: int):
    """The true depth (H, W) with the movers present at `s`, and the mover image (H, W) uint8: 255 where a
    mover is the nearest real surface and nearer than a virtual object there (it hides it), 128 where it is
    the nearest real surface elsewhere, 0 elsewhere."""

    tri = mover_triangles(movers, s)
    out = np.zeros((h, w), np.uint8)
    if tri is None:
        return depth, out
    mdepth = MeshCaster(*tri).depth_of_rays(rays, w, h)
    nearest = (mdepth > 0) & ((depth == 0) | (mdepth < depth))
    out[nearest] = 128
    out[nearest & (vdepth > 0) & (mdepth < vdepth)] = 255
    return np.where(nearest, mdepth, depth).astype(np.float32), out


def _mover_truth(movers: list, rows: list[dict], gains: np.ndarray) -> dict:
    """truth/movers.json: each mover's walk and size, per frame who is present and what it hides, the gains."""
    return {
        "movers": [
            {
                "name": m.name,
                "start_xy": list(m.start),
                "end_xy": list(m.end),
                "t0": m.t0,
                "t1": m.t1,
                "bounds": np.asarray(m.mesh.bounds).tolist(),
            }
            for m in movers
        ],
        "frames": rows,
        "exposure_gains": np.round(gains, 5).tolist(),
        "convention": "mover_masks/*.png: 255 mover nearer than a virtual object (must hide it), 128 mover "
        "elsewhere, 0 no mover; t in video time fractions i / (frames - 1)",
    }


@dataclass(frozen=True)
class SynthTruth:
    """The ground truth of a synthetic scene folder, read back."""

    K_photos: np.ndarray
    photo_size: tuple[int, int]
    photos_world_from_cam: dict
    K_video: np.ndarray
    video_size: tuple[int, int]
    video_times: np.ndarray
    video_world_from_cam: np.ndarray
    scene_ply: Path
    masks_dir: Path
    depth_dir: Path


def read_truth(root: str | Path) -> SynthTruth:
    """Read `root/truth/*` (see the layout in `occlusar.synth`); K in COLMAP's pixel convention."""
    import json

    root = Path(root)
    t = root / "truth"
    try:
        intr = json.loads((t / "intrinsics.json").read_text())
        photos = json.loads((t / "photos_world_from_cam.json").read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise InputError(f"{root} is not a synthetic scene folder (truth/ unreadable: {e})") from e
    times, poses = read_tum(t / "video_world_from_cam.txt")
    K = {which: np.array(intr[which]["K"], float) for which in ("photos", "video")}
    if str(intr.get("convention", "")).startswith("OpenCV"):  # scenes of early versions: pixel centre at 0
        K = {which: colmap_from_opencv(k) for which, k in K.items()}
    return SynthTruth(
        K["photos"],
        (intr["photos"]["width"], intr["photos"]["height"]),
        {k: np.array(v) for k, v in photos.items()},
        K["video"],
        (intr["video"]["width"], intr["video"]["height"]),
        times,
        poses,
        t / "scene.ply",
        t / "masks",
        t / "depth",
    )


def read_truth_depth(truth: SynthTruth, index: int) -> np.ndarray:
    """True depth (H, W) float32 metres of video frame `index` (npy or 16-bit png)."""
    import cv2

    npy = truth.depth_dir / f"{index:06d}.npy"
    if npy.exists():
        return np.load(npy)
    png = truth.depth_dir / f"{index:06d}.png"
    d = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
    if d is None:
        raise InputError(f"no truth depth for frame {index} in {truth.depth_dir}")
    return d.astype(np.float32) / TUM_DEPTH_SCALE
