"""Every composite output is claimed the same way before any work (composite.outputs.claim_outputs): the
tracking states file like the video, masks and poses."""

from pathlib import Path

import pytest

from occlusar.composite.config import CompositeConfig
from occlusar.composite.outputs import claim_outputs, outputs_of
from occlusar.errors import InputError
from occlusar.workspace import Workspace


def _cfg(tmp_path: Path, **kw) -> CompositeConfig:
    return CompositeConfig(
        video=tmp_path / "video.mp4", virtual=[tmp_path / "obj.obj"], output=tmp_path / "o.mp4", **kw
    )


def test_a_states_file_is_claimed_like_the_other_outputs(tmp_path):
    ws = Workspace(tmp_path / "ws")
    states = tmp_path / "states.csv"
    claim_outputs(ws, _cfg(tmp_path, states=states))  # a new name: fine
    states.write_text("my notes\n")
    with pytest.raises(InputError, match=r"states file .*states.csv exists; pass --overwrite"):
        claim_outputs(ws, _cfg(tmp_path, states=states))
    with pytest.raises(InputError, match="is not a tracking states file"):  # even --overwrite keeps it
        claim_outputs(ws, _cfg(tmp_path, states=states, overwrite=True))
    states.write_text("frame,state,inliers,rms_px\n0,TRACKED,40,0.5\n")
    claim_outputs(ws, _cfg(tmp_path, states=states, overwrite=True))
    with pytest.raises(InputError, match="states file and poses file are the same path"):
        claim_outputs(ws, _cfg(tmp_path, states=states, poses_out=states, overwrite=True))
    with pytest.raises(InputError, match="is the workspace"):
        claim_outputs(ws, _cfg(tmp_path, states=ws.root))


def test_a_states_file_an_earlier_run_wrote_is_replaced_without_overwrite(tmp_path):
    ws = Workspace(tmp_path / "ws")
    states = tmp_path / "states.csv"
    states.write_text("frame,state,inliers,rms_px\n")
    cfg = _cfg(tmp_path, states=states)
    with ws.run_stage("composite", {"x": 1}, {}) as st:  # a finished run that recorded it
        st.outputs = {k: p.resolve() for k, p in outputs_of(cfg).items()}
    claim_outputs(ws, cfg)
    assert set(outputs_of(cfg)) == {"output", "states"}
