"""MicMac's orientation read whole (bench/micmac.py): it reproduces MicMac's own projections."""

from pathlib import Path

import numpy as np
import pytest

from occlusar.bench.micmac import micmac_project, read_micmac_cameras, verif_pairs
from occlusar.errors import InputError
from occlusar.sfm.gcp import read_measures, read_points

WALL = Path(__file__).resolve().parents[2] / "data" / "micmac_mur_saint_martin"


def test_orientation_reproduces_micmac_projections_and_the_measures():
    cams = read_micmac_cameras(WALL / "micmac_orientation")
    assert sorted(cams) == [f"IMGP41{i}.JPG" for i in (67, 68, 69, 70)]
    assert cams["IMGP4167.JPG"].focal == pytest.approx(2112.04, abs=0.01) and len(cams["IMGP4167.JPG"].radial) == 4
    for name, cam in cams.items():
        ground, pixels = verif_pairs(WALL / "micmac_orientation" / f"Orientation-{name}.xml")
        assert len(ground) == 10 and np.abs(micmac_project(cam, ground) - pixels).max() < 1e-6
        # the transposed rotation (the other reading of CodageMatr) is hundreds of pixels off
        flipped = type(cam)(cam.R.T, cam.centre, cam.focal, cam.pp, cam.cdist, cam.radial)
        assert np.abs(micmac_project(flipped, ground) - pixels).max() > 100
    points, measures = read_points(WALL / "Ground-Pts3D.xml"), read_measures(WALL / "GroundMeasure.xml")
    err = [
        np.linalg.norm(micmac_project(cams[ph], points[n])[0] - uv)
        for ph, m in measures.items()
        for n, uv in m.items()
        if n in points
    ]
    assert len(err) == 16 and 0.5 < np.median(err) < 1.5 and max(err) < 3.0


def test_a_folder_without_calibration_is_one_error(tmp_path):
    (tmp_path / "Orientation-a.JPG.xml").write_text("<ExportAPERO/>")
    with pytest.raises(InputError, match="AutoCal"):
        read_micmac_cameras(tmp_path)
    (tmp_path / "AutoCal_x.xml").write_text("<ExportAPERO><F>2000</F></ExportAPERO>")
    with pytest.raises(InputError, match="CodageMatr"):
        read_micmac_cameras(tmp_path)
