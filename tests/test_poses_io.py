"""TUM pose files: round trip with missing frames, and one-line errors naming the file and line."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from occlusar.errors import InputError
from occlusar.geometry import invert, se3
from occlusar.poses_io import read_tum, write_tum


def test_tum_roundtrip_with_missing(tmp_path):
    T = invert(se3(Rotation.random(random_state=4).as_matrix(), [1, 2, 3]))
    write_tum(tmp_path / "p.txt", np.array([0.0, 0.033]), [T, None])
    times, poses = read_tum(tmp_path / "p.txt")
    assert np.allclose(times, [0, 0.033]) and np.allclose(poses[0], T, atol=1e-8)
    assert np.all(np.isnan(poses[1]))


def test_unnormalised_quaternion_is_normalised(tmp_path):
    (tmp_path / "p.txt").write_text("# t tx ty tz qx qy qz qw\n0 1 2 3 0 0 0 2\n")
    _, poses = read_tum(tmp_path / "p.txt")
    assert np.allclose(poses[0], se3(np.eye(3), [1, 2, 3]))


@pytest.mark.parametrize(
    "content, message",
    [
        (b"0 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 0\n", r"p\.txt:2: zero quaternion"),
        (b"0 0 0 0 0 0 0 1\n1 0 0 inf 0 0 0 1\n", r"p\.txt:2: infinite pose value"),
        (b"0 0 0 0 0 0 0 1 9\n", r"p\.txt:1: expected 8 numbers"),
        (b"0 0 0 zero 0 0 0 1\n", r"p\.txt:1: expected 8 numbers .*'0 0 0 zero"),
        (b"nan 0 0 0 0 0 0 1\n", r"p\.txt:1: the timestamp must be a finite number"),
        (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", r"p\.txt is binary"),
        (b"0 0 0 0 0 0 0 1 \xff\xfe\n", r"p\.txt is not UTF-8 text"),
    ],
)
def test_bad_pose_files_are_one_line_input_errors(tmp_path, content, message):
    (tmp_path / "p.txt").write_bytes(content)
    with pytest.raises(InputError, match=message) as e:
        read_tum(tmp_path / "p.txt")
    assert "\n" not in str(e.value)


def test_missing_pose_file_names_it(tmp_path):
    with pytest.raises(InputError, match="cannot read pose file .*nope.txt"):
        read_tum(tmp_path / "nope.txt")
