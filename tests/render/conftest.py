"""Scene pieces shared by the render CLI tests."""

import numpy as np
import pytest
import trimesh

from occlusar.geometry import se3


@pytest.fixture(scope="session")
def box():
    """box(lo, hi, rgba) -> trimesh.Trimesh: the axis-aligned box from corner lo (3,) to hi (3,), one face colour."""

    def make(lo, hi, color):
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        m = trimesh.creation.box(hi - lo, transform=se3(np.eye(3), (lo + hi) / 2))
        m.visual.face_colors = color
        return m

    return make


@pytest.fixture(scope="session")
def floor_and_pillar(box):
    """The real scene of the CLI tests: a 6 x 6 m floor at z = 0 and a 1 m pillar at y = -0.75 (z up, metres)."""
    return trimesh.util.concatenate(
        [
            box([-3, -3, -0.1], [3, 3, 0], [90, 120, 90, 255]),
            box([-0.15, -0.9, 0], [0.15, -0.6, 1.0], [200, 80, 60, 255]),
        ]
    )
