"""--light / --light-dir resolution: the workspace's light.json, a file, the headlight, one-line errors."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from occlusar.composite.light_pass import LightPass, resolve_light
from occlusar.errors import InputError
from occlusar.light.model import KeyLight, SceneLight, write_light
from occlusar.light.sh import constant_sh


def test_auto_reads_the_workspace_light_and_falls_back_to_the_headlight(tmp_path):
    assert resolve_light("auto", None, tmp_path) == (None, "headlight")
    key = KeyLight("directional", (0.0, 0.0, 1.0), (1.0, 1.0, 1.0), 0.6)
    write_light(tmp_path / "light.json", SceneLight(constant_sh([0.2] * 3), (key,)))
    light, source = resolve_light("auto", None, tmp_path)
    assert source.endswith("light.json") and light.keys[0].intensity == pytest.approx(0.6)
    assert resolve_light("headlight", None, tmp_path) == (None, "headlight")


def test_light_dir_replaces_or_adds_the_key(tmp_path):
    light, _ = resolve_light("headlight", "0,-1,1", None)
    assert len(light.keys) == 1 and np.allclose(light.keys[0].direction, np.array([0, -1, 1]) / np.sqrt(2))
    assert light.keys[0].relative_to_ambient == pytest.approx(2.0, rel=1e-3)
    key = KeyLight("point", (0.0, 0.0, 1.0), (1.0, 0.9, 0.8), 0.6, (0.0, 0.0, 3.0), 3.0)
    write_light(tmp_path / "l.json", SceneLight(constant_sh([0.2] * 3), (key,)))
    light, source = resolve_light(str(tmp_path / "l.json"), "1,0,1", None)
    assert light.keys[0].kind == "directional" and light.keys[0].colour == (1.0, 0.9, 0.8)
    assert "--light-dir" in source


@pytest.mark.parametrize(
    "spec, direction, message",
    [
        ("{missing}", None, "cannot read light file"),
        ("{bad}", None, "is not JSON"),
        ("{other}", None, "no ambient.sh"),
        ("headlight", "0,0,0", "--light-dir"),
        ("headlight", "1,2", "--light-dir"),
    ],
)
def test_bad_input_is_one_line(tmp_path, spec, direction, message):
    (tmp_path / "bad.json").write_text("{not json")
    (tmp_path / "other.json").write_text('{"frames": 3}')
    spec = spec.format(missing=tmp_path / "none.json", bad=tmp_path / "bad.json", other=tmp_path / "other.json")
    with pytest.raises(InputError, match=message) as e:
        resolve_light(spec, direction, None)
    assert "\n" not in str(e.value)


SAMPLE = Path(__file__).resolve().parents[2] / "data" / "sample_scene"


@pytest.mark.parametrize(
    "option, message",
    [
        (["--light", "{tmp}/none.json"], "cannot read light file"),
        (["--light", "{tmp}/bad.json"], "is not JSON"),
        (["--light-dir", "1,2"], "--light-dir must be three numbers"),
        (["--light-dir", "0,0,0"], "--light-dir must be three numbers"),
    ],
)
def test_composite_with_a_bad_light_is_one_line_and_writes_nothing(cli, tmp_path, option, message, capsys):
    (tmp_path / "bad.json").write_text("{not json")
    out = tmp_path / "out" / "composite.mp4"
    code = cli(
        "composite",
        SAMPLE / "video.mp4",
        "--virtual",
        SAMPLE / "virtual" / "object_front.obj",
        "--mesh",
        SAMPLE / "truth" / "scene.ply",
        "--poses-in",
        SAMPLE / "truth" / "video_world_from_cam.txt",
        "--intrinsics",
        "500,500,320,240",
        "-o",
        out,
        *[o.format(tmp=tmp_path) for o in option],
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and message in err[0], err
    assert not out.exists()


def _shadow_run(s, out: Path, light: Path, intrinsics: str) -> tuple[np.ndarray, np.ndarray]:
    """Frame 1 of the small scene composited under `light`: (pixels darkened by > 20 % outside the
    objects (H, W) bool, the objects' mask (H, W) bool)."""
    import cv2

    from occlusar.light.model import luminance, to_linear

    from .conftest import composite_args, run_cli

    args = composite_args(s, "--light", light, "--moving", "off", "-o", out / "f", "--masks", out / "m")
    args[args.index("--intrinsics") + 1] = intrinsics
    assert run_cli(*args) == 0
    name = "000001.png"
    plate = cv2.imread(str(s["frames"] / name))
    lit = cv2.imread(str(out / "f" / name))
    mask = cv2.imread(str(out / "m" / name), 0) > 0
    dark = luminance(to_linear(lit[..., ::-1])) < 0.8 * luminance(to_linear(plate[..., ::-1]))
    return dark & ~(cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0), mask


@pytest.mark.slow
def test_shadows_follow_the_lens_distortion(small_scene, tmp_path):
    """With k1 = -0.4 the shadow lands where the pinhole run's shadow lands once distorted: the distorted
    run's shadow pixels sampled through the lens (`LensWarp.map`) from the pinhole run's, IoU >= 0.8, and
    clearly better than the same pixels compared without the lens."""
    import cv2

    from occlusar.render.distortion import LensWarp

    from .conftest import H, K, W

    light = tmp_path / "sun.json"
    key = KeyLight("directional", tuple(np.array([-0.6, -0.3, 0.74]) / np.linalg.norm([-0.6, -0.3, 0.74])))
    write_light(light, SceneLight(constant_sh([0.15] * 3), (replace(key, intensity=0.6, size=0.02),)).with_relative())
    # the cameras look past the box: it and its shadow stand off the lens's centre, where it bends most
    from occlusar.geometry import cam_from_world_looking_at, invert
    from occlusar.poses_io import write_tum

    cfws = [
        cam_from_world_looking_at([2.0 * np.sin(a), -2.0 * np.cos(a), 1.2], [0.9, -0.15, 0.8]) for a in (0, 0.1, 0.2)
    ]
    scene = dict(small_scene, poses=tmp_path / "poses.txt")
    write_tum(scene["poses"], np.arange(3) / 10.0, [invert(c) for c in cfws])
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    pin, _ = _shadow_run(scene, tmp_path / "pin", light, f"{fx},{fy},{cx},{cy}")
    dist, _ = _shadow_run(scene, tmp_path / "dist", light, f"{fx},{fy},{cx},{cy},-0.4,0,0,0")
    warp = LensWarp(K, np.array([-0.4, 0, 0, 0]), W, H)
    m = (warp.map + warp.offset).astype(np.float32)  # pinhole pixel (centre 0) of each distorted frame pixel
    mx, my = np.ascontiguousarray(m[..., 0]), np.ascontiguousarray(m[..., 1])
    through = cv2.remap(pin.astype(np.float32), mx, my, cv2.INTER_LINEAR) > 0.5
    seen = (mx >= 0) & (mx <= W - 1) & (my >= 0) & (my <= H - 1)  # distorted pixels the pinhole frame holds

    def iou(a, b):
        return (a & b & seen).sum() / max(((a | b) & seen).sum(), 1)

    assert pin.sum() > 40 and dist.sum() > 40
    print(f"shadow IoU through the lens {iou(dist, through):.3f}, without it {iou(dist, pin):.3f}")
    assert iou(dist, through) >= 0.8, (iou(dist, through), iou(dist, pin))
    assert iou(dist, through) > iou(dist, pin) + 0.1


@pytest.mark.slow
def test_preview_shows_the_light_and_the_shadows_of_the_composite(small_scene, tmp_path):
    """--preview with a light file draws the objects' shadow where the composite's first frame has it, and
    none with --no-shadows and the headlight."""
    import cv2

    from occlusar.light.model import luminance, to_linear

    from .conftest import composite_args, run_cli

    light = tmp_path / "sun.json"
    key = KeyLight("directional", tuple(np.array([-0.6, -0.3, 0.74]) / np.linalg.norm([-0.6, -0.3, 0.74])))
    write_light(light, SceneLight(constant_sh([0.15] * 3), (replace(key, intensity=0.6, size=0.02),)).with_relative())
    frame0 = small_scene["frames"] / "000000.png"
    plate = luminance(to_linear(cv2.imread(str(frame0))[..., ::-1]))

    def shadow(png: Path, mask: np.ndarray) -> np.ndarray:
        dark = luminance(to_linear(cv2.imread(str(png))[..., ::-1])) < 0.8 * plate
        return dark & ~(cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0)

    args = ["--light", light, "--moving", "off"]
    assert run_cli(*composite_args(small_scene, *args, "-o", tmp_path / "f", "--masks", tmp_path / "m")) == 0
    mask = cv2.imread(str(tmp_path / "m" / "000000.png"), 0) > 0
    assert run_cli(*composite_args(small_scene, *args, "--preview", tmp_path / "p.png")) == 0
    plain = ["--light", "headlight", "--no-shadows", "--preview", tmp_path / "plain.png"]
    assert run_cli(*composite_args(small_scene, *plain)) == 0
    ours, video = shadow(tmp_path / "p.png", mask), shadow(tmp_path / "f" / "000000.png", mask)
    iou = (ours & video).sum() / max((ours | video).sum(), 1)
    print(f"preview shadow {ours.sum()} px, composite frame 0 {video.sum()} px, IoU {iou:.3f}")
    assert video.sum() > 20 and iou >= 0.95
    assert shadow(tmp_path / "plain.png", mask).sum() == 0


def test_surface_samples_are_trimeshs_and_an_array_objects_triangles_its_scenes(tmp_path, monkeypatch):
    import trimesh

    from occlusar.composite.light_pass import _array_triangles, _object_triangles, _surface_samples
    from occlusar.render import obj_arrays
    from occlusar.render.virtual import load_virtual

    for mesh in (trimesh.creation.icosphere(2), trimesh.creation.box([1.0, 2.0, 0.5])):
        want, _ = trimesh.sample.sample_surface(mesh, 5000, seed=0)
        got = _surface_samples(np.asarray(mesh.vertices)[np.asarray(mesh.faces)], 5000, seed=0)
        assert np.array_equal(got, want)
    obj = tmp_path / "o.obj"
    (tmp_path / "o.mtl").write_text("newmtl m\nKd 0.8 0.2 0.1\n")
    mesh = trimesh.creation.icosphere(1)
    mesh.vertices = mesh.vertices * [0.3, 0.2, 0.1] + [1.0 / 3, 0.1, 0.7]  # coordinates not exact in float32
    lines = ["mtllib o.mtl", "usemtl m"] + [f"v {x!r} {y!r} {z!r}" for x, y, z in mesh.vertices.tolist()]
    obj.write_text("\n".join(lines + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in mesh.faces.tolist()]) + "\n")
    o = load_virtual(obj)
    assert o.primitives is not None  # read as arrays: its triangles from its float64 vertices, not the file
    (g,) = o.scene.dump()
    want = np.asarray(g.vertices)[np.asarray(g.faces)]
    with monkeypatch.context() as m:
        m.setattr(obj_arrays, "read_plain_obj", lambda path: 1 / 0)
        (tri,) = _object_triangles(o)
    assert np.array_equal(tri, want)
    # two vertices of one float32 value: the corners do not tell them apart, the file is read again
    x = float(np.float32(0.25))
    near = [x, float(np.nextafter(x, 1.0))]  # one float32, two float64
    lines = ["mtllib o.mtl", "usemtl m", *(f"v {a!r} 0.0 0.0" for a in near), "v 0.0 1.0 0.0", "v 0.0 0.0 1.0"]
    obj.write_text("\n".join(lines + ["f 1 3 4", "f 2 4 3"]) + "\n")
    o = load_virtual(obj)
    assert _array_triangles(o) is None
    read, real = [], obj_arrays.read_plain_obj
    monkeypatch.setattr(obj_arrays, "read_plain_obj", lambda path: read.append(path) or real(path))
    (tri,) = _object_triangles(o)
    assert read and tri[0, 0, 0] == near[0] and tri[1, 0, 0] == near[1]


def test_the_maps_depth_render_draws_the_colour_passs_faces():
    """The shadow maps' depth renders (`LightPass._depth`, the depth-only program) draw the faces the
    compositor's colour pass draws: a depth mask seen from behind is drawn (its both sides), where a culled
    depth render draws nothing; the depth is the colour render's up to rounding, the same pixels."""
    from occlusar.view.gl import ArrayRenderer, Primitive, depth_mask_primitive

    tri = np.array([[0.0, 1.0, 3.0], [1.0, -1.0, 3.0], [-1.0, -1.0, 3.0]], np.float32)  # facing the camera
    K = np.array([[40.0, 0.0, 32.0], [0.0, 40.0, 24.0], [0.0, 0.0, 1.0]])
    with ArrayRenderer(64, 48) as r:
        normals = np.tile(np.array([0.0, 0.0, -1.0], np.float32), (3, 1))
        r.add_primitives("object", [Primitive(tri, normals=normals)])
        back = depth_mask_primitive(tri[::-1] * [1.5, 1.5, 1.2], np.array([[0, 1, 2]]))  # its back to the camera
        r.add_primitives("mask", [back])
        p = LightPass(None, "headlight")
        p.occ = type("Occ", (), {"renderer": r, "lambert": (0.45, 0.55)})()
        for names in (["object"], ["mask"], ["object", "mask"]):
            colour = r.render_rgba(K, np.eye(4), 64, 48, only=names, znear=0.1, zfar=10.0)[1]
            depth = p._depth(K, np.eye(4), 64, 48, names, 0.1, 10.0)
            assert np.count_nonzero(depth) > 100
            assert np.array_equal(depth > 0, colour > 0)
            np.testing.assert_allclose(depth, colour, rtol=1e-4)  # a depth step or two
        assert np.count_nonzero(r.render_depth(K, np.eye(4), 64, 48, only=["mask"], znear=0.1, zfar=10.0)) == 0


def test_the_colour_renders_depth_alone_is_its_depth():
    """`render_rgba(colour=False)` reads back depth alone from the colour pass: the same depth as that
    render's (colour None), the colour pass's own state (a depth mask drawn double-sided)."""
    from occlusar.light.shading import ShaderLight
    from occlusar.view.gl import ArrayRenderer, Primitive, depth_mask_primitive

    tri = np.array([[0.0, 1.0, 3.0], [1.0, -1.0, 3.0], [-1.0, -1.0, 3.0]], np.float32)  # facing the camera
    lit = ShaderLight(SceneLight(constant_sh([0.3] * 3), (KeyLight("directional", (0.0, 0.0, -1.0), intensity=0.5),)))
    K = np.array([[40.0, 0.0, 32.0], [0.0, 40.0, 24.0], [0.0, 0.0, 1.0]])
    with ArrayRenderer(64, 48) as r:
        normals = np.tile(np.array([0.0, 0.0, -1.0], np.float32), (3, 1))
        r.add_primitives("object", [Primitive(tri, normals=normals)])
        r.add_primitives("mask", [depth_mask_primitive(tri[::-1] * [1.5, 1.5, 1.2], np.array([[0, 1, 2]]))])
        for names in (["object"], ["mask"], ["object", "mask"]):
            rgba, depth = r.render_rgba(K, np.eye(4), 64, 48, only=names, lambert=lit, znear=0.1, zfar=10.0)
            none, alone = r.render_rgba(
                K, np.eye(4), 64, 48, only=names, lambert=lit, znear=0.1, zfar=10.0, colour=False
            )
            assert none is None and np.count_nonzero(alone) > 100
            assert np.array_equal(alone, depth)


def test_the_prepared_renderer_holds_the_light_pass_programs(tmp_path):
    """`prepared_shadings` names the shadings the pass gives the renderer (the light's, and with a key's
    shadows its ambient alone) and, with shadows, the maps of the shadows' factor program; a renderer warmed
    up with them draws an object and a depth mask in each shading, and the factor on a depth mask, without
    making a program, where one warmed up with the headlight alone makes two for each shading and one for
    the factor."""
    from occlusar.composite.light_pass import prepared_shadings
    from occlusar.light.shading import ShaderLight
    from occlusar.view.gl import ArrayRenderer, FactorMaps, Primitive, depth_mask_primitive, warm_up_factor_maps

    key = KeyLight("directional", (0.0, 0.0, 1.0), (1.0, 1.0, 1.0), 0.6)
    light = SceneLight(constant_sh([0.2] * 3), (key,))
    write_light(tmp_path / "light.json", light)
    assert prepared_shadings("headlight", None, tmp_path, False) == ()
    (contact,) = prepared_shadings("headlight", None, tmp_path, True)  # the contact shadow's factor alone
    assert isinstance(contact, FactorMaps) and contact.key is None
    assert prepared_shadings(str(tmp_path / "missing.json"), None, tmp_path, True) == ()  # the pass says it
    lit, ambient, factor = prepared_shadings("auto", None, tmp_path, True)
    resolved = resolve_light("auto", None, tmp_path)[0]
    assert lit == ShaderLight(resolved) and ambient == ShaderLight(replace(resolved, keys=()))
    assert isinstance(factor, FactorMaps) and factor.key is not None
    assert prepared_shadings("auto", None, tmp_path, False) == (lit,)
    tri = np.array([[0.0, 1.0, 3.0], [1.0, -1.0, 3.0], [-1.0, -1.0, 3.0]], np.float32)
    K = np.array([[40.0, 0.0, 32.0], [0.0, 40.0, 24.0], [0.0, 0.0, 1.0]])
    made = []
    for more in ((lit, ambient, factor), ()):
        with ArrayRenderer(64, 48) as r:
            r._warm_up((0.45, 0.55), more)
            normals = np.tile(np.array([0.0, 0.0, -1.0], np.float32), (3, 1))
            r.add_primitives("object", [Primitive(tri, normals=normals)])
            r.add_primitives("mask", [depth_mask_primitive(tri[::-1] * [1.5, 1.5, 1.2], np.array([[0, 1, 2]]))])
            before = len(r._programs)
            for shading in (lit, ambient):
                r.render_rgba(K, np.eye(4), 64, 48, only=["object", "mask"], lambert=shading, znear=0.1, zfar=10.0)
            r.render_factor(K, np.eye(4), 64, 48, ["mask"], warm_up_factor_maps(), 0.1, 10.0)
            made.append(len(r._programs) - before)
    assert made == [0, 5]
    made = []
    for more in ((contact,), (factor,)):  # the contact shadow's program is its own
        with ArrayRenderer(64, 48) as r:
            r._warm_up((0.45, 0.55), more)
            r.add_primitives("mask", [depth_mask_primitive(tri[::-1] * [1.5, 1.5, 1.2], np.array([[0, 1, 2]]))])
            before = len(r._programs)
            r.render_factor(K, np.eye(4), 64, 48, ["mask"], warm_up_factor_maps(key=False), 0.1, 10.0, grey=True)
            made.append(len(r._programs) - before)
    assert made == [0, 1]


@pytest.mark.slow
def test_the_maps_made_before_the_runs_renderer_give_the_same_frames(small_scene, tmp_path, monkeypatch):
    """With a key light the shadow maps are rendered and built from the inputs while the run's renderer is
    made (`LightPass.early`: by that renderer, in its thread): the frames are those of maps rendered at the
    loop's start by the run's renderer, byte for byte, and the early path does not render them again."""
    import cv2

    from .conftest import composite_args, run_cli

    light = tmp_path / "sun.json"
    key = KeyLight("directional", tuple(np.array([-0.6, -0.3, 0.74]) / np.linalg.norm([-0.6, -0.3, 0.74])))
    write_light(light, SceneLight(constant_sh([0.15] * 3), (replace(key, intensity=0.6, size=0.02),)).with_relative())
    import trimesh

    box = trimesh.creation.box([0.4, 0.4, 0.4]).apply_translation([0, 0, 0.2])
    (tmp_path / "o.mtl").write_text("newmtl m\nKd 0.8 0.2 0.1\n")  # a plain OBJ: an array object
    lines = ["mtllib o.mtl", "usemtl m"] + [f"v {x!r} {y!r} {z!r}" for x, y, z in box.vertices.tolist()]
    (tmp_path / "o.obj").write_text("\n".join(lines + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in box.faces.tolist()]))
    scene = dict(small_scene, virt=tmp_path / "o.obj")
    args = ["--light", light, "--moving", "off"]
    with monkeypatch.context() as m:  # the early maps: the run's renderer never renders them
        m.setattr(LightPass, "_renders_here", lambda self: pytest.fail("the maps were rendered at the start"))
        assert run_cli(*composite_args(scene, *args, "-o", tmp_path / "early")) == 0
    with monkeypatch.context() as m:  # no early maps: rendered at the loop's start
        m.setattr(LightPass, "early", lambda self, *a: None)
        assert run_cli(*composite_args(scene, *args, "-o", tmp_path / "start")) == 0
    names = sorted(p.name for p in (tmp_path / "start").glob("*.png"))
    assert len(names) == 3
    plate = cv2.imread(str(small_scene["frames"] / names[0]))
    darker = (cv2.imread(str(tmp_path / "start" / names[0])).astype(int) < plate.astype(int) - 20).all(-1)
    assert darker.sum() > 20  # a shadow is drawn (the comparison below is not of plain frames)
    for name in names:
        assert np.array_equal(cv2.imread(str(tmp_path / "early" / name)), cv2.imread(str(tmp_path / "start" / name)))


def test_the_half_covered_pixels_the_matte_left_out_keep_the_objects_colours():
    """`_covered`, what the darkening keeps and the real shadow recolours: the mask plus `Rendered.half_lost`
    (the tie rule's pixels outside the matte), the frame's mask itself unchanged; the mask alone without
    them or without renders."""
    from occlusar.composite.frames import Rendered
    from occlusar.composite.light_pass import _covered
    from occlusar.composite.passes import FrameState

    mask = np.zeros((4, 5), np.uint8)
    mask[1, 1:3] = 255
    frame = FrameState(0, 0.0, np.zeros((4, 5, 3), np.uint8), np.eye(4), mask=mask)
    assert _covered(frame) is mask
    frame.rendered = Rendered([], None, None, None, half_lost=(np.array([1, 2]), np.array([3, 0])))
    covered = _covered(frame)
    assert np.array_equal(np.argwhere(covered > 0).tolist(), [[1, 1], [1, 2], [1, 3], [2, 0]])
    assert np.count_nonzero(frame.mask) == 2


def test_the_shadows_rectangles_one_per_group_apart_and_merged_when_near():
    """`_roi`: a rectangle for each group of the maps' points that darken, in the frame; two groups whose
    rectangles lie near one another (or whose joint rectangle adds little) are drawn as one, and so is
    everything with lens distortion; a group behind the camera is left out."""
    from occlusar.composite import light_pass as lp_mod
    from occlusar.geometry import cam_from_world_looking_at

    lp = LightPass(None, "test")
    lp.size, lp.warp = (640, 480), None
    lp.K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    ring = 0.25 * np.array([[np.cos(a), np.sin(a), 0.0] for a in np.linspace(0, 2 * np.pi, 24)])

    def reach(*centres):
        lp._set_reach([ring + c for c in centres])

    cfw = cam_from_world_looking_at([0.0, -3.0, 2.0], [0.0, 0.0, 0.0])
    reach([-1.2, 0.0, 0.0], [1.2, 0.0, 0.0])
    rects = lp._roi(cfw)
    assert len(rects) == 2 and all(x1 - x0 < 150 and y1 - y0 < 100 for x0, y0, x1, y1 in rects), rects
    (a, b) = sorted(rects)
    assert a[2] < 320 < b[0]  # left and right of the centre
    reach([-0.3, 0.0, 0.0], [0.3, 0.0, 0.0])  # overlapping: one
    assert len(lp._roi(cfw)) == 1
    reach([-1.2, 0.0, 0.0], [1.2, 0.0, 0.0], [0.0, -4.5, 3.0])  # the third behind the camera
    assert len(lp._roi(cfw)) == 2
    lp.warp = object()
    assert lp._roi(cfw) == [(min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3]))]
    # near (closer than SHADOW_GAP) or adding at most MERGE_PX: merged; else apart
    assert lp_mod._merged([(0, 0, 50, 50), (55, 0, 100, 50)]) == [(0, 0, 100, 50)]
    assert len(lp_mod._merged([(0, 0, 50, 50), (300, 300, 350, 350)])) == 2
    assert len(lp_mod._merged([(0, 0, 50, 50), (300, 300, 350, 350)], single=True)) == 1
