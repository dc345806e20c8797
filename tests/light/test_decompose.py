"""The light benchmark's decomposition of an estimate against the truth: a lamp's key compared at one place."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from occlusar.light.model import KeyLight, SceneLight, write_light
from occlusar.light.sh import constant_sh

_spec = importlib.util.spec_from_file_location(
    "light_shadows", Path(__file__).resolve().parents[2] / "benchmarks" / "light_shadows.py"
)
light_shadows = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(light_shadows)


def _lamp(pos, centre, intensity):
    pos, centre = np.asarray(pos, float), np.asarray(centre, float)
    d = pos - centre
    ref = float(np.linalg.norm(d))
    return KeyLight("point", tuple(d / ref), intensity=intensity, position=tuple(pos), reference_distance=ref)


def test_the_same_lamp_referred_to_another_centre_is_the_same_key_at_the_truths(tmp_path):
    pos, truth_centre, other_centre = (1.0, -1.0, 2.2), (0.0, 0.0, 0.3), (0.2, 0.4, 0.0)
    truth = _lamp(pos, truth_centre, 1.0)
    # the same light: its intensity at the other centre, farther from the lamp, by the squared distance
    scale = (truth.reference_distance / np.linalg.norm(np.subtract(pos, other_centre))) ** 2
    est = _lamp(pos, other_centre, scale)
    sh = constant_sh([0.3] * 3)
    write_light(tmp_path / "t.json", SceneLight(sh, (truth,)))
    write_light(tmp_path / "e.json", SceneLight(sh, (est,)))
    out = light_shadows.decompose(tmp_path / "e.json", tmp_path / "t.json")
    assert out["key_at_truth_centre_vs_truth"] == pytest.approx(1.0, abs=1e-3)
    assert out["key_ratio_vs_truth"] < 0.9  # the ratio at each lamp's own centre
