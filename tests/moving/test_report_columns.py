"""The bench report's columns for moving occluders: frames with a mover in front, virtual pixels hidden."""

from occlusar.bench.jobs import _stage_stats
from occlusar.bench.report import markdown_table, summary_rows


def test_the_report_shows_the_moving_figures_and_a_dash_without(tmp_path):
    header, rows = summary_rows([{"name": "a", "moving": {"frames_in_front": 15, "hidden_virtual_px": 35767}}])
    assert "frames mover in front" in header and "virtual px hidden by movers" in header
    assert rows[0][header.index("frames mover in front")] == "15"
    assert rows[0][header.index("virtual px hidden by movers")] == "35767"
    assert "35767" in markdown_table([{"name": "a", "moving": {"frames_in_front": 15, "hidden_virtual_px": 35767}}])
    header, rows = summary_rows([{"name": "a", "moving": {"frames_in_front": 0}}, {"name": "b"}])
    assert [r[header.index("frames mover in front")] for r in rows] == ["0", "-"]
    assert "frames mover in front" not in summary_rows([{"name": "b"}])[0]  # no job ran the pass
    (tmp_path / "manifest.json").write_text('{"stages": {"composite": {"stats": {"passes": {"moving": {}}}}}}')
    assert _stage_stats(tmp_path, "composite") == {"passes": {"moving": {}}}
    assert _stage_stats(tmp_path, "track") == {} and _stage_stats(tmp_path / "none", "composite") == {}
