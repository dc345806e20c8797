"""Ground control points: formats, EXIF-orientation pixels, the similarity fit (sfm/gcp.py)."""

import logging

import numpy as np
import pytest
from PIL import Image, ImageOps

from occlusar.errors import InputError, StageFailed
from occlusar.geometry import cam_from_world_looking_at, project
from occlusar.sfm.gcp import fit_ground_control, oriented_pixels, read_measures, read_points, working_pixels
from occlusar.sfm.model import CameraModel, ImageModel, SparseModel

POINTS_XML = """<?xml version="1.0" ?>
<DicoAppuisFlottant>
  <OneAppuisDAF><Pt>0.1 0.2 0.3</Pt><NamePt>A</NamePt><Incertitude>1 1 1</Incertitude></OneAppuisDAF>
  <OneAppuisDAF><Pt>1 2 3</Pt><NamePt>B</NamePt></OneAppuisDAF>
</DicoAppuisFlottant>"""
MEASURES_XML = """<?xml version="1.0" ?>
<SetOfMesureAppuisFlottants>
  <MesureAppuiFlottant1Im><NameIm>IMG_1.JPG</NameIm>
    <OneMesureAF1I><NamePt>A</NamePt><PtIm>10.5 20.25</PtIm></OneMesureAF1I>
    <OneMesureAF1I><NamePt>B</NamePt><PtIm>30 40</PtIm></OneMesureAF1I>
  </MesureAppuiFlottant1Im>
</SetOfMesureAppuisFlottants>"""


def test_formats_are_detected_by_content(tmp_path):
    (tmp_path / "p.txt").write_text("# name x y z\nA 0.1 0.2 0.3\nB, 1, 2, 3\n")
    (tmp_path / "p.xml").write_text(POINTS_XML)
    (tmp_path / "m.txt").write_text("IMG_1.JPG A 10.5 20.25\nIMG_1.JPG B 30 40  # comment\n")
    (tmp_path / "m.xml").write_text(MEASURES_XML)
    for p in ("p.txt", "p.xml"):
        pts = read_points(tmp_path / p)
        assert set(pts) == {"A", "B"} and np.allclose(pts["B"], [1, 2, 3]), p
    for m in ("m.txt", "m.xml"):
        meas = read_measures(tmp_path / m)
        assert np.allclose(meas["IMG_1.JPG"]["A"], [10.5, 20.25]), m
    with pytest.raises(InputError, match="DicoAppuisFlottant"):
        read_points(tmp_path / "m.xml")
    (tmp_path / "bad.txt").write_text("A 1 2\n")
    with pytest.raises(InputError, match="bad.txt:1"):
        read_points(tmp_path / "bad.txt")


@pytest.mark.parametrize("orientation", range(1, 9))
def test_oriented_pixels_follow_pil_exif_transpose(tmp_path, orientation):
    W, H = 7, 4
    a = np.zeros((H, W), np.uint8)
    a[1, 5] = 255
    im = Image.fromarray(a)
    exif = im.getexif()
    exif[0x0112] = orientation
    im.save(tmp_path / "o.png", exif=exif)
    shown = np.array(ImageOps.exif_transpose(Image.open(tmp_path / "o.png")).convert("L"))
    r, c = np.unravel_index(np.argmax(shown), shown.shape)
    assert np.allclose(oriented_pixels([[5.5, 1.5]], (W, H), orientation)[0], [c + 0.5, r + 0.5])


def test_working_pixels_portrait_downscaled():
    # stored landscape 1728x1152, EXIF 8 (shown portrait 1152x1728), working copy 1067x1600
    uv = working_pixels(np.array([[0.0, 0.0], [1727.0, 1151.0]]), (1728, 1152), 8, (1067, 1600))
    s = np.array([1067 / 1152, 1600 / 1728])
    assert np.allclose(uv[0], np.array([0.5, 1727.5]) * s)  # stored top-left pixel -> shown bottom-left
    assert np.allclose(uv[1], np.array([1151.5, 0.5]) * s)


def _model_and_points(rng, n_points=6):
    cam = CameraModel(1, "PINHOLE", 640, 480, np.array([500.0, 500.0, 320.0, 240.0]))
    images = {}
    for i, c in enumerate([[3, -3, 1.5], [0, -4, 1.2], [-3, -3, 1.8]], start=1):
        images[i] = ImageModel(i, f"p{i}.jpg", 1, cam_from_world_looking_at(np.array(c, float), np.zeros(3)))
    model = SparseModel(
        {1: cam}, images, np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3), np.uint8), np.zeros(0)
    )
    sfm_pts = {f"G{k}": rng.uniform(-1, 1, 3) for k in range(n_points)}
    return model, sfm_pts


def test_fit_recovers_the_ground_similarity_and_reports_missing_names(caplog):
    rng = np.random.default_rng(0)
    model, sfm_pts = _model_and_points(rng)
    from scipy.spatial.transform import Rotation

    R, s, t = Rotation.random(random_state=1).as_matrix(), 2.5, np.array([10.0, -4.0, 7.0])
    ground = {n: s * R @ p + t for n, p in sfm_pts.items()}
    ground["NoPixels"] = np.zeros(3)
    measures = {}
    for im in model.images.values():
        for n, p in sfm_pts.items():
            uv, _ = project(model.cameras[1].K, im.cam_from_world, p[None])
            measures.setdefault(im.name, {})[n] = uv[0] + rng.normal(0, 0.05, 2)
    measures["p1.jpg"]["Unknown"] = np.array([1.0, 1.0])
    with caplog.at_level(logging.WARNING):
        fit = fit_ground_control(ground, measures, model)
    assert "NoPixels" in caplog.text and "Unknown" in caplog.text
    assert len(fit.used) == 6 and fit.scale == pytest.approx(s, rel=1e-3)
    assert np.allclose(fit.scene_from_sfm[:3, :3] / fit.scale, R, atol=1e-3)
    assert fit.rms < 0.01 * s
    few = {n: ground[n] for n in ("G0", "G1", "NoPixels")}
    with pytest.raises(StageFailed, match="at least 3 points"):
        fit_ground_control(few, measures, model)


def test_micmac_files_read(shared_datasets):
    d = shared_datasets / "micmac_mur_saint_martin"
    pts, meas = read_points(d / "Ground-Pts3D.xml"), read_measures(d / "GroundMeasure.xml")
    assert len(pts) == 9 and set(meas) == {"IMGP4167.JPG", "IMGP4168.JPG", "IMGP4169.JPG", "IMGP4170.JPG"}
    measured = {p for m in meas.values() for p in m}
    assert measured - set(pts) == {"u-of-You"}
    assert set(pts) - measured == {"Stone-1", "Stone-2", "Stone-3"}
