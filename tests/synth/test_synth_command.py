"""`occlusar synth --layout`: the number reaches the generator; a bad one is a one-line error."""

import occlusar.synth as synth


def test_layout_reaches_the_generator(cli, tmp_path, monkeypatch):
    seen = []

    def fake(out, cfg):  # the command's config, not a scene (seconds of rendering)
        seen.append(cfg)
        raise SystemExit(0)

    monkeypatch.setattr(synth, "generate_scene", fake)
    assert cli("synth", tmp_path / "a", "--seed", "3", "--layout", "7") == 0
    assert cli("synth", tmp_path / "b") == 0
    assert [(c.seed, c.layout) for c in seen] == [(3, 7), (0, -1)]


def test_a_bad_layout_is_one_line(cli, tmp_path):
    r = cli.process("synth", tmp_path / "s", "--layout", "-2")
    assert r.returncode != 0
    lines = [ln for ln in (r.stdout + r.stderr).splitlines() if ln.strip()]
    assert len(lines) == 1 and "--layout" in lines[0] and "Traceback" not in lines[0], lines
    assert not (tmp_path / "s").exists()
