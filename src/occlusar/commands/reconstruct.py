"""`occlusar reconstruct PHOTOS`: photos (or a video's keyframes) -> SfM model (sparse/, sparse_scene/) -> dense
depth -> scene mesh."""

from __future__ import annotations

import shutil
from pathlib import Path

import click

from ..camera import OPENCV, intrinsics_help, parse_intrinsics
from ..cli import end_promptly
from ..console import summary
from ..dense.config import QUALITIES
from ..errors import OcclusarError
from ..executors import EXECUTORS, Executor, ExecutorConfig
from ..pipeline.beside import BesideMapping, light_worker_imports
from ..pipeline.names import DENSE_STAGES, MAX_FACES, TASK_MODULES
from ..sfm.cameras import CAMERA_MODES
from ..sfm.colmap_adapter import CAMERA_MODELS
from ..sfm.distortion_select import summary_text as distortion_text
from ..sfm.features import EXTRACTORS
from ..sfm.intrinsics_refine import MODES as PP_MODES
from ..sfm.intrinsics_refine import summary_text as principal_point_text
from ..sfm.keyframes import KeyframeConfig
from ..sfm.mapping import MappingConfig
from ..sfm.markers import DICTIONARIES as MARKER_DICTIONARIES
from ..sfm.matching import MATCHERS
from ..sfm.pipeline import SfmConfig, SfmResult, run_sfm
from ..video_io import is_video_path
from ..workspace import Workspace

UNTIL_STAGES = ("sfm",) + DENSE_STAGES


def default_workspace(photos: Path) -> Path:
    """./occlusar_ws/<photo folder name>, or <video file stem> (the input's folder may be read-only)."""
    photos = photos.resolve()
    return Path.cwd() / "occlusar_ws" / (photos.stem if photos.is_file() else photos.name)


@click.command("reconstruct")
@click.argument("photos", type=click.Path(path_type=Path))
@click.option(
    "-w",
    "--workspace",
    type=click.Path(path_type=Path),
    default=None,
    help="Workspace folder (default ./occlusar_ws/<PHOTOS name>).",
)
@click.option(
    "--max-image-size",
    type=click.IntRange(0),
    default=SfmConfig.max_image_size,
    show_default=True,
    help="Downscale working copies so their longer side is at most this many pixels (0: full size).",
)
@click.option(
    "--camera-model",
    type=click.Choice(list(CAMERA_MODELS), case_sensitive=False),
    default=SfmConfig.camera_model,
    show_default=True,
    help="COLMAP camera model.",
)
@click.option(
    "--camera-mode",
    type=click.Choice(CAMERA_MODES),
    default=SfmConfig.camera_mode,
    show_default=True,
    help="auto: one camera per device/size/zoom (EXIF); single: one for all; per_image.",
)
@click.option(
    "--intrinsics",
    default=None,
    help=intrinsics_help(
        OPENCV,
        "EXIF focal length. Known intrinsics of the photos (bare numbers in "
        "original photo pixels); the focal length is kept fixed.",
    ),
)
@click.option(
    "--refine-principal-point",
    "refine_pp",
    type=click.Choice(PP_MODES),
    default=MappingConfig.refine_principal_point,
    show_default=True,
    help="Refine the principal point (and distortion) in a final bundle adjustment: auto keeps it only "
    "when the photos constrain it (enough photos, spread of viewing directions, small uncertainty, "
    "lower reprojection error); on always; off keeps it at the image centre.",
)
@click.option(
    "--distortion",
    "refine_distortion",
    type=click.Choice(("auto", "on", "off")),
    default=MappingConfig.refine_distortion,
    show_default=True,
    help="The lens distortion terms: auto holds them at 0 when the distortion they describe is within the "
    "reprojection noise and an adjustment without them reprojects as well (near-pinhole cameras); on always "
    "keeps the fitted terms; off holds them at 0.",
)
@click.option(
    "--matcher",
    type=click.Choice(MATCHERS),
    default=SfmConfig.matcher,
    show_default=True,
    help="auto: exhaustive up to 120 photos, retrieval beyond (a vocabulary trained on the photos' own "
    "features, plus a window along the capture order when EXIF times or file names give one).",
)
@click.option(
    "--max-features",
    type=click.IntRange(100),
    default=SfmConfig.max_num_features,
    show_default=True,
    help="Most SIFT features per photo.",
)
@click.option(
    "--sift",
    type=click.Choice(EXTRACTORS),
    default=SfmConfig.extractor,
    show_default=True,
    help="SIFT extractor: opencv (a quarter of COLMAP's CPU time), colmap (pycolmap's own) or auto (opencv "
    "for photos of 1 megapixel or more as imported, colmap for smaller ones).",
)
@click.option(
    "--quality",
    type=click.Choice(QUALITIES),
    default="normal",
    show_default=True,
    help="Dense depth preset: draft (640 px, 2 partners), normal (800 px, 4), high (full size, 5).",
)
@click.option(
    "--max-faces",
    type=click.IntRange(0),
    default=MAX_FACES,
    show_default=True,
    help="Decimate the scene mesh to at most this many triangles (0: keep all).",
)
@click.option(
    "--until",
    type=click.Choice(UNTIL_STAGES),
    default=UNTIL_STAGES[-1],
    show_default=True,
    help="Stop after this stage (sfm: sparse model only).",
)
@click.option(
    "--texture/--no-texture",
    default=True,
    show_default=True,
    help="Texture the scene mesh from the photos (mesh/scene_textured.obj + .mtl + JPEG pages).",
)
@click.option(
    "--align-to",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    default=None,
    help="Known camera centres (JSON {photo: 4x4 world_from_cam} or 'name x y z' lines): the model is "
    "moved into that frame (metric scale, your axes) before the dense stages.",
)
@click.option(
    "--frame",
    type=click.Choice(["auto", "none"]),
    default=SfmConfig.frame,
    show_default=True,
    help="Scene frame: auto = upright (z up, floor at z = 0, x/y along the main wall, origin on the floor "
    "under the middle of the scene); none = SfM's own frame. --align-to and --gcp take precedence.",
)
@click.option(
    "--marker-size",
    type=click.FloatRange(0.0, min_open=True),
    default=None,
    help="Side in metres of the ArUco markers (black square) in the scene, seen in >= 2 photos: the scene "
    "frame is then in metres (else in reconstruction units).",
)
@click.option(
    "--marker-dict",
    type=click.Choice(MARKER_DICTIONARIES),
    default=SfmConfig.marker_dict,
    show_default=True,
    help="OpenCV ArUco dictionary of the markers.",
)
@click.option(
    "--gcp",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    default=None,
    help="Ground control points: 'name x y z' lines or MicMac DicoAppuisFlottant XML; with --gcp-pixels "
    "they fix the whole scene frame.",
)
@click.option(
    "--gcp-pixels",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    default=None,
    help="Their pixel measures: 'photo point u v' lines or MicMac SetOfMesureAppuisFlottants XML; pixels "
    "of the photo as stored (EXIF rotation not applied), top-left pixel centre at (0, 0).",
)
@click.option(
    "--executor",
    type=click.Choice(EXECUTORS),
    default=ExecutorConfig.kind,
    show_default=True,
    help="Where the per-view dense work runs: local (a process pool) or dask (--scheduler); the workspace "
    "must be on a filesystem the Dask workers share, at the same path.",
)
@click.option(
    "--workers",
    type=click.IntRange(0),
    default=ExecutorConfig.workers,
    show_default=True,
    help="Local executor: processes (0: one per core).",
)
@click.option("--scheduler", default=None, metavar="tcp://HOST:PORT", help="Dask scheduler address (--executor dask).")
@click.option(
    "--max-frames",
    type=click.IntRange(0),
    default=KeyframeConfig.max_frames,
    help="Video input: most keyframes [default: 5 per second of video, 30 to 300].",
)
@click.option(
    "--every",
    type=click.IntRange(0),
    default=KeyframeConfig.every,
    help="Video input: one keyframe per N frames (the sharpest of each N) instead of choosing them by "
    "parallax [default: by parallax].",
)
@click.option(
    "--known-distance",
    nargs=3,
    type=(str, str, float),
    default=None,
    metavar="A B METRES",
    help="Two points METRES apart make the scene frame metric: A, B as PHOTO:u,v (a pixel of a reconstructed "
    "photo, found on the scene mesh as composite --at does; a first run builds the mesh, then the "
    "scale is applied) or x,y,z (scene coordinates). Kept in WS/known_distance.json for later runs.",
)
@click.option("--force", is_flag=True, help="Rerun every stage (and accept a workspace of other photos).")
def command(
    photos: Path,
    workspace: Path | None,
    max_image_size: int,
    camera_model: str,
    camera_mode: str,
    intrinsics: str | None,
    refine_pp: str,
    refine_distortion: str,
    matcher: str,
    max_features: int,
    sift: str,
    quality: str,
    max_faces: int,
    until: str,
    align_to: Path | None,
    frame: str,
    marker_size: float | None,
    marker_dict: str,
    gcp: Path | None,
    gcp_pixels: Path | None,
    texture: bool,
    executor: str,
    workers: int,
    scheduler: str | None,
    max_frames: int,
    every: int,
    known_distance: tuple | None,
    force: bool,
) -> None:
    """Reconstruct the scene seen in PHOTOS: a folder of photos, or a video file (its keyframes are chosen:
    sharp, with parallax between neighbours) (SfM on the CPU)."""
    from ..sfm.video_frames import open_video

    video = photos.is_file() or (not photos.exists() and is_video_path(photos))
    keyframes = KeyframeConfig(max_frames=max_frames, every=every) if video else None
    if video:
        open_video(photos)  # a missing, unreadable or empty video fails before a workspace is made
    ex = Executor(ExecutorConfig(executor, workers, scheduler), preload=TASK_MODULES)
    root = Path(workspace or default_workspace(photos))
    with _removed_if_failed(root, fresh=video and not root.exists()):
        _reconstruct(
            ex,
            Workspace(root),
            photos,
            keyframes,
            max_image_size,
            camera_model,
            camera_mode,
            intrinsics,
            refine_pp,
            matcher,
            max_features,
            quality,
            max_faces,
            until,
            align_to,
            frame,
            marker_size,
            marker_dict,
            gcp,
            gcp_pixels,
            texture,
            force,
            known_distance=known_distance,
            sift=sift,
            refine_distortion=refine_distortion,
        )
    # Every output is written (atomically) and the manifest too, the pool and the threads beside the mapper
    # are joined: the process may end without tearing the interpreter down (about 0.5 CPU-s of freeing
    # pycolmap, Open3D, numba and SciPy after the last stage).
    end_promptly()


class _removed_if_failed:
    """Remove the workspace folder `root` when it was made by this command (`fresh`) and the command fails
    with a one-line error before any stage is done (a bad video leaves nothing behind)."""

    def __init__(self, root: Path, fresh: bool):
        self.root, self.fresh = root, fresh

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if self.fresh and exc_type is not None and issubclass(exc_type, OcclusarError) and self.root.is_dir():
            ws = Workspace(self.root)
            rec = ws.stage("keyframes")
            if rec is None or rec.status != "done":
                shutil.rmtree(self.root, ignore_errors=True)
        return False


def _reconstruct(
    ex,
    ws,
    photos,
    keyframes,
    max_image_size,
    camera_model,
    camera_mode,
    intrinsics,
    refine_pp,
    matcher,
    max_features,
    quality,
    max_faces,
    until,
    align_to,
    frame,
    marker_size,
    marker_dict,
    gcp,
    gcp_pixels,
    texture,
    force,
    known_distance=None,
    sift=SfmConfig.extractor,
    refine_distortion=MappingConfig.refine_distortion,
) -> None:
    known_k = parse_intrinsics(intrinsics, OPENCV) if intrinsics else None
    while True:  # twice when the known distance's points are on the mesh this run builds
        kd, kd_later = _known_distance(ws, known_distance, until)
        cfg = SfmConfig(
            str(photos.resolve()),
            max_image_size=max_image_size,
            camera_model=camera_model.upper(),
            camera_mode=camera_mode,
            intrinsics=known_k,
            matcher=matcher,
            max_num_features=max_features,
            extractor=sift,
            align_to=str(align_to) if align_to else None,
            frame=frame,
            marker_size=marker_size or 0.0,
            marker_dict=marker_dict,
            gcp=str(gcp) if gcp else None,
            gcp_pixels=str(gcp_pixels) if gcp_pixels else None,
            mapping=MappingConfig(refine_principal_point=refine_pp, refine_distortion=refine_distortion),
            keyframes=keyframes,
            known_distance=kd,
        )
        with ws.write_lock("reconstruct"), ex:
            beside = []  # the dense stages' imports and the texture's kernels, beside the mapper
            if until != "sfm":
                ex.start()  # the dense workers' imports run beside SfM, not in the depth stage's time
            on_mapping = None
            if until in ("mesh", "texture", "light"):
                textured = texture and until != "mesh"

                def on_mapping(textured: bool = textured, beside: list = beside) -> None:
                    beside.append(BesideMapping(textured))
                    if textured and until == "light":  # the light's estimate will run beside the texture
                        for _ in range(ex.num_workers):  # one each, on the idle pool (never waited for)
                            ex.beside(light_worker_imports)

            sfm = run_sfm(ws, cfg, force=force, executor=ex, on_mapping=on_mapping)
            for work in beside:
                work.wait_imports()
            print_sfm_summary(sfm)
            if until != "sfm":
                # imported here: beside the mapper (BesideMapping) when it ran, never on the start-up's path
                from ..pipeline.dense import DenseRunConfig, print_dense_summary, run_dense

                dense = run_dense(ws, DenseRunConfig(quality, max_faces, until, texture), force=force, executor=ex)
                print_dense_summary(ws, dense)
            for work in beside:
                work.join()
        if not kd_later:
            break
        # the points are on the mesh this run built: the scale goes on now (alignment and dense again)
        click.echo("known distance: finding A and B on the new mesh, then applying the scale")

    click.echo(f"workspace: {ws.root}")


def _known_distance(ws, given, until) -> tuple[tuple | None, bool]:
    """(AlignConfig.known_distance or None, whether the mesh must be built first): --known-distance resolved on
    the workspace's mesh, or the one recorded earlier (by this option or the studio)."""
    from ..errors import InputError
    from ..pipeline.known_distance import (
        check_metres,
        known_distance_path,
        read_known_distance,
        resolve_known_distance,
        save_known_distance,
    )
    from ..render.placement import parse_at

    if not given:
        kd = read_known_distance(ws)
        if kd is not None:
            click.echo(f"known distance: {kd.a} to {kd.b} is {kd.metres:g} m ({known_distance_path(ws)})")
        return (kd.as_config() if kd else None), False
    parse_at(given[0]), parse_at(given[1]), check_metres(given[2])  # bad text fails now, not after a whole run
    if not ws.scene_ply.is_file():
        if until in ("sfm", "undistort", "depth", "depth_filter"):
            raise InputError(
                "--known-distance finds its points on the scene mesh of a first run: run up to the "
                f"mesh (no --until {until})"
            )
        return None, True
    kd = resolve_known_distance(ws, *given)
    save_known_distance(ws, kd)
    return kd.as_config(), False


def frame_rows(frame) -> list[tuple[str, str]]:
    """Summary lines of the scene frame: how up, floor and scale were found, and the units."""
    st = frame.stats
    if frame.source in ("auto", "marker"):
        rows = [
            (
                "scene frame",
                f"{frame.source}: up from {st.get('up_source')} (photos' roll spread "
                f"{st.get('up_spread_deg', 0):.2f} deg), floor from {st.get('floor_source')} "
                f"({st.get('floor_inliers', 0)} points), x/y from {st.get('wall_source')}",
            )
        ]
        if frame.source == "marker" and st.get("scale_source") != "known distance":
            rows.append(
                (
                    "scale",
                    f"{frame.scale:.5g} m per SfM unit from marker(s) "
                    f"{', '.join(map(str, st.get('marker_ids', [])))} (corner reprojection "
                    f"{st.get('marker_reprojection_px', 0):.2f} px)",
                )
            )
    elif frame.source == "gcp":
        rows = [
            (
                "scene frame",
                f"ground control: {len(st.get('gcp_used', []))} points, RMS residual {st.get('gcp_rms', 0):.4g}"
                + (
                    f" in the bundle adjustment (similarity alone {st.get('gcp_similarity_rms', 0):.4g}"
                    + (f", each point left out {st['gcp_loo_rms']:.4g}" if "gcp_loo_rms" in st else "")
                    + ")"
                    if st.get("gcp_bundle")
                    else ""
                ),
            )
        ]
    else:
        rows = []
    if st.get("scale_source") == "known distance":
        rows.append(
            ("scale", f"{frame.scale:.5g} m per SfM unit from the known distance ({st.get('known_distance_m', 0):g} m)")
        )
    rows.append(("units", st.get("units", "metres" if frame.source == "align-to" else "reconstruction units")))
    return rows


def print_sfm_summary(sfm: SfmResult) -> None:
    """Photos found/registered/failed (and why), points, reprojection error, per-stage time."""
    m = sfm.mapping
    rows = []
    if sfm.keyframes is not None:
        k = sfm.keyframes
        rows.append(
            (
                "video",
                f"{k['frames']} frames, {k['duration_s']:.2f} s, {k['width']}x{k['height']}"
                + (f" (rotated {k['rotation']} deg)" if k["rotation"] else ""),
            )
        )
        rows.append(
            (
                "keyframes",
                f"{len(k['keyframes'])} (of at most {k['max_frames']}; {len(k['blurred'])} "
                "frames blurred, never keyframes)",
            )
        )
    rows += [
        (
            "photos",
            f"{sfm.num_photos} imported" + (f", {len(sfm.skipped_files)} files skipped" if sfm.skipped_files else ""),
        ),
        ("registered", f"{m['num_registered']} / {sfm.num_photos}"),
        ("points", m["num_points"]),
        ("mean reprojection error", f"{m['mean_reprojection_error_px']:.3f} px"),
        ("principal point", principal_point_text(m.get("principal_point"))),
        ("distortion", distortion_text(m.get("distortion"))),
        ("cameras / matcher", f"{sfm.num_cameras} / {sfm.matcher}"),
    ]
    for name, reason in sfm.skipped_files:
        rows.append((f"skipped {name}", reason))
    for name, reason in m["unregistered"].items():
        rows.append((f"failed {name}", reason))
    for o in m["others"]:
        rows.append((f"other model {o['index']}", f"{o['num_registered']} photos: {', '.join(o['registered'])}"))
    for stage, t in sfm.stage_times.items():
        rows.append((f"time {stage}", "skipped (done)" if stage in sfm.skipped_stages else f"{t:.1f} s"))
    if sfm.alignment.frame.source == "align-to":
        a = sfm.alignment
        rows.append(("aligned to reference", f"{a.num_used} photos, scale {a.scale:.4g}, centre RMSE {a.rmse:.3g}"))
    rows.extend(frame_rows(sfm.alignment.frame))
    rows.append(("model", str(sfm.sparse_dir)))
    summary("SfM", rows)
