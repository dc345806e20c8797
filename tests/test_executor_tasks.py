"""Feature extraction in chunks and the texture stage's per-view tasks give the serial result: the same feature
database, table by table and byte for byte, and the same texture pages and OBJ, on a Dask LocalCluster (2 worker
processes) and on the local process pool; both resume with only the missing items."""

import shutil
import sqlite3
from pathlib import Path

import cv2
import numpy as np
import pytest

from occlusar.executors import Executor, ExecutorConfig
from occlusar.mesh import texture as texture_stage
from occlusar.mesh import texture_views
from occlusar.mesh.texture import TextureConfig, run_texture
from occlusar.pipeline.dense import DenseRunConfig, run_dense
from occlusar.sfm import features as features_stage
from occlusar.sfm.cameras import CameraInitConfig, run_camera_init
from occlusar.sfm.features import FeatureConfig, chunks, chunks_dir, run_features
from occlusar.sfm.images import ImportConfig, run_image_import
from occlusar.synth.generate import SynthConfig, generate_scene
from occlusar.synth.truth_workspace import truth_workspace
from occlusar.workspace import Workspace

distributed = pytest.importorskip("distributed")

SAMPLE = Path(__file__).resolve().parents[1] / "data" / "sample_scene" / "photos"
TABLES = ("cameras", "images", "rigs", "rig_sensors", "frames", "frame_data", "pose_priors", "keypoints", "descriptors")


# ---- features --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def photos(tmp_path_factory):
    """7 photos in two camera groups: 4 of the sample scene as they are, 3 cropped to another aspect."""
    d = tmp_path_factory.mktemp("photos")
    names = sorted(p.name for p in SAMPLE.glob("*.jpg"))[:7]
    assert len(names) == 7
    for i, n in enumerate(names):
        img = cv2.imread(str(SAMPLE / n))
        cv2.imwrite(str(d / n), img if i % 2 == 0 else img[40:-40])
    return d


def imported(photos: Path, root: Path) -> tuple[Workspace, object]:
    ws = Workspace(root)
    imp = run_image_import(ws, ImportConfig(str(photos), max_image_size=320))
    return ws, run_camera_init(ws, CameraInitConfig(), imp)


def tables(db: Path) -> dict[str, list]:
    con = sqlite3.connect(str(db))
    try:
        return {t: sorted(con.execute(f"SELECT * FROM {t}").fetchall()) for t in TABLES}
    finally:
        con.close()


CFG = FeatureConfig(max_num_features=1024)


@pytest.fixture(scope="module")
def single_db(photos, tmp_path_factory):
    ws, cams = imported(photos, tmp_path_factory.mktemp("single") / "ws")
    assert len(cams.groups) == 2
    res = run_features(ws, CFG, cams)
    assert "chunks_extracted" not in ws.stage("features").stats
    assert min(res.keypoints.values()) > 100
    return tables(ws.database_path)


def test_features_in_chunks_on_dask_equal_the_single_call(photos, single_db, cluster, tmp_path):
    ws, cams = imported(photos, tmp_path / "ws")
    with Executor(ExecutorConfig("dask", scheduler=cluster.scheduler_address)) as ex:
        run_features(ws, CFG, cams, executor=ex, chunk_images=2)
    assert ws.stage("features").stats["chunks_extracted"] == 4  # groups of 4 and 3 photos, 2 a chunk
    assert not chunks_dir(ws).exists()
    got = tables(ws.database_path)
    for t in TABLES:
        assert got[t] == single_db[t], t  # same ids, cameras, frames; keypoints and descriptors byte for byte
    assert len(got["images"]) == 7 and len(got["cameras"]) == 2 and len(got["descriptors"]) == 7


def test_a_killed_chunked_extraction_keeps_its_finished_chunks(photos, single_db, monkeypatch, tmp_path):
    ws, cams = imported(photos, tmp_path / "ws")
    parts = chunks(cams, CFG, ws.stage("camera_init").fingerprint, 3)
    assert len(parts) == 3
    features_stage._chunk_task(parts[1].name, str(ws.root), parts[1], CFG)  # what a killed run left
    monkeypatch.setattr(features_stage, "LOCAL_CHUNKED_FROM", 0)  # local runs chunk by chunk, here
    run_features(ws, CFG, cams, chunk_images=3)
    assert ws.stage("features").stats["chunks_extracted"] == 2
    got = tables(ws.database_path)
    assert all(got[t] == single_db[t] for t in TABLES)


# ---- texture ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def meshed(tmp_path_factory):
    """A meshed workspace from the true cameras of a tiny synthetic scene (8 photos, 256 x 192) and its serial
    texture (pages as arrays, OBJ text)."""
    root = tmp_path_factory.mktemp("tex")
    generate_scene(
        root / "scene",
        SynthConfig(
            n_photos=8, n_frames=1, rgbd=False, video_frames=False, photo_width=256, photo_height=192, texture_px=256
        ),
    )
    ws = Workspace(root / "ws")
    truth_workspace(root / "scene", ws)
    with Executor(ExecutorConfig("local", workers=1)) as ex:
        run_dense(ws, DenseRunConfig("draft", max_faces=10_000, until="mesh"), executor=ex)
    serial = copy_ws(ws, root / "serial")
    with Executor(ExecutorConfig("local", workers=1)) as ex:  # one thread
        res = run_texture(serial, TextureConfig(image_format="png"), executor=ex)
    assert res.stats["views_tested_by_executor"] == 0 and res.stats["views_used"] >= 4
    return ws, textured_files(serial)


def copy_ws(ws: Workspace, dst: Path) -> Workspace:
    shutil.copytree(ws.root, dst)
    return Workspace(dst)


def textured_files(ws: Workspace) -> dict[str, bytes]:
    out = {p.name: p.read_bytes() for p in ws.mesh_dir.glob("scene_textured*")}
    assert any(n.endswith("_0.png") for n in out) and "scene_textured.obj" in out
    return out


@pytest.fixture
def distribute_always(monkeypatch):
    monkeypatch.setattr(texture_stage, "DISTRIBUTE_FROM", 0)
    monkeypatch.setattr(texture_stage, "LOCAL_DISTRIBUTE_FROM", 0)


@pytest.mark.parametrize("kind", ["threads", "local", "dask"])
def test_texture_views_on_an_executor_give_the_serial_texture(meshed, kind, request, tmp_path):
    ws0, serial = meshed
    ws = copy_ws(ws0, tmp_path / "ws")
    if kind != "threads":  # threads: 2 in this process, as a local executor gets by default
        request.getfixturevalue("distribute_always")
    cfg = (
        ExecutorConfig("dask", scheduler=request.getfixturevalue("cluster").scheduler_address)
        if kind == "dask"
        else ExecutorConfig("local", workers=2)
    )
    with Executor(cfg) as ex:
        res = run_texture(ws, TextureConfig(image_format="png"), executor=ex)
    assert res.stats["views_tested_by_executor"] == (0 if kind == "threads" else 8)
    assert textured_files(ws) == serial  # pages (lossless PNG), MTL and OBJ byte for byte
    assert not texture_views.views_dir(ws).exists()


def test_texture_resumes_with_the_views_not_written(meshed, distribute_always, monkeypatch, tmp_path):
    ws0, serial = meshed
    ws = copy_ws(ws0, tmp_path / "ws")
    calls = []
    real = texture_views._view_task

    def dies_after_three(name, *args):
        if len(calls) == 3:
            raise KeyboardInterrupt  # a kill: not retried, the stage stops
        calls.append(name)
        return real(name, *args)

    monkeypatch.setattr(texture_views, "_view_task", dies_after_three)
    with Executor(ExecutorConfig("local", workers=1)) as ex:  # in this process, where the patch applies
        with pytest.raises(KeyboardInterrupt):
            run_texture(ws, TextureConfig(image_format="png"), executor=_Inline(ex))
        assert len(list(texture_views.views_dir(ws).glob("*.npz"))) == 3
        monkeypatch.setattr(texture_views, "_view_task", real)
        res = run_texture(ws, TextureConfig(image_format="png"), executor=_Inline(ex))
    assert res.stats["views_tested_by_executor"] == 5
    assert textured_files(ws) == serial


class _Inline:
    """An executor that counts as distributing but runs its items here (so a test can patch the task)."""

    def __init__(self, ex):
        self._ex, self.cfg, self.num_workers, self.description = ex, ex.cfg, 2, "inline"

    def map(self, *args, **kwargs):
        return self._ex.map(*args, **kwargs)


def test_pages_levelled_on_threads_equal_one_thread(meshed):
    """Several pages (a small page size), each levelled on its own thread: the same pages as one thread."""
    ws, _ = meshed
    import trimesh

    src = trimesh.load(ws.scene_ply, process=False)
    cfg = TextureConfig(page_size=256)
    views, images = texture_stage.load_views(ws, cfg.max_image_size, cfg.page_size)
    one = texture_stage.texture_mesh(src.vertices, src.faces, views, images, cfg, threads=1)
    two = texture_stage.texture_mesh(src.vertices, src.faces, views, images, cfg, threads=2)
    assert len(one.pages) >= 3
    assert all(np.array_equal(a, b) for a, b in zip(one.pages, two.pages))
    assert np.array_equal(one.labels, two.labels)
