"""The plate's mesh: appearance checks (one line each) and the chunks that partition it."""

import numpy as np
import pytest
import trimesh
from PIL import Image

from occlusar.errors import InputError
from occlusar.moving.plate import has_appearance, load_appearance_mesh, split_textured


def _textured_obj(folder, with_texture=True):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "scene.mtl").write_text("newmtl page0\nKd 1 1 1\nmap_Kd scene_0.jpg\n")
    (folder / "scene.obj").write_text(
        "mtllib scene.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nusemtl page0\nf 1/1 2/2 3/3\n"
    )
    if with_texture:
        Image.fromarray(np.random.default_rng(0).integers(0, 255, (8, 8, 3), np.uint8)).save(folder / "scene_0.jpg")
    return folder / "scene.obj"


def test_a_textured_obj_loads_with_its_appearance(tmp_path):
    mesh = load_appearance_mesh(_textured_obj(tmp_path / "ok"))
    assert has_appearance(mesh)


def test_a_missing_texture_is_one_line_naming_it(tmp_path):
    with pytest.raises(InputError, match=r"texture .*scene_0.jpg named by .*scene.mtl is missing"):
        load_appearance_mesh(_textured_obj(tmp_path / "bad", with_texture=False))


def test_a_mesh_without_appearance_is_one_line(tmp_path):
    m = trimesh.creation.box()
    m.export(tmp_path / "plain.ply")
    with pytest.raises(InputError, match="has no appearance"):
        load_appearance_mesh(tmp_path / "plain.ply")
    m.visual.vertex_colors = np.random.default_rng(0).integers(0, 255, (len(m.vertices), 4), np.uint8)
    m.export(tmp_path / "coloured.ply")
    assert has_appearance(load_appearance_mesh(tmp_path / "coloured.ply"))


def test_chunks_partition_the_faces_and_keep_the_visuals():
    m = trimesh.creation.icosphere(subdivisions=4)
    m.visual.vertex_colors = np.random.default_rng(1).integers(0, 255, (len(m.vertices), 4), np.uint8)
    chunks = split_textured(m, max_faces=500)
    assert len(chunks) > 5 and all(len(c.faces) <= 500 for c, _ in chunks)
    assert sum(len(c.faces) for c, _ in chunks) == len(m.faces)
    assert all(has_appearance(c) for c, _ in chunks)
    for c, box in chunks:
        assert np.all(c.vertices >= box.min(0) - 1e-9) and np.all(c.vertices <= box.max(0) + 1e-9)


def test_the_plate_cache_keeps_the_patches_and_a_cached_plate_counts_no_faces(tmp_path, monkeypatch):
    import occlusar.moving.plate as plate

    obj = _textured_obj(tmp_path / "m")
    obj.write_text(obj.read_text() + "v 1 1 0\nvt 1 1\nf 2/2 4/4 3/3\n")  # two faces, the occluder one
    occluder = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0.5, 1, 0]], [[0, 1, 2]])
    first = plate.plate_mesh(occluder, obj, tmp_path / "cache", patch_faces=1)
    expected = plate.face_patches(np.asarray(occluder.vertices, float), np.asarray(occluder.faces), 1)
    got = first.metadata["face_patches"]
    assert got[0] == 1 and all(np.array_equal(a, b) for a, b in zip(got[1:], expected, strict=True))

    def no_count(path):
        raise AssertionError("a cached plate counted the mesh's faces again")

    monkeypatch.setattr(plate, "face_count", no_count)
    monkeypatch.setattr(plate, "face_patches", lambda *a: (_ for _ in ()).throw(AssertionError("patches again")))
    again = plate.plate_mesh(occluder, obj, tmp_path / "cache", patch_faces=1)
    assert np.array_equal(again.visual.vertex_colors, first.visual.vertex_colors)
    assert all(np.array_equal(a, b) for a, b in zip(again.metadata["face_patches"][1:], expected, strict=True))
    with pytest.raises(AssertionError, match="patches again"):  # another patch size: the colours only
        plate.plate_mesh(occluder, obj, tmp_path / "cache", patch_faces=2)


def test_the_plate_mesh_is_the_occluder_coloured_by_the_texture_and_a_new_texture_is_read_again(tmp_path):
    import os

    from occlusar.moving.plate import appearance_points, plate_mesh

    obj = _textured_obj(tmp_path / "m")
    small = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    assert plate_mesh(small, obj, None).visual.kind == "texture"  # no larger than the occluder: as it is
    obj.write_text(obj.read_text() + "v 1 1 0\nvt 1 1\nf 2/2 4/4 3/3\n")  # two faces: the occluder's one
    Image.fromarray(np.full((8, 8, 3), (200, 40, 10), np.uint8)).save(tmp_path / "m" / "scene_0.jpg")
    occluder = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0.5, 1, 0]], [[0, 1, 2]])
    v, c = appearance_points(obj)  # the numpy OBJ reader: four vertices, the texture's colour
    assert v.shape == (4, 3) and np.abs(c.astype(int) - [200, 40, 10]).max() <= 3
    first = plate_mesh(occluder, obj, tmp_path / "cache")
    assert np.array_equal(first.vertices, occluder.vertices) and np.array_equal(first.faces, occluder.faces)
    assert np.abs(first.visual.vertex_colors[:, :3].astype(int) - [200, 40, 10]).max() <= 3
    assert len(list((tmp_path / "cache").glob("plate_*.npz"))) == 1
    Image.fromarray(np.zeros((8, 8, 3), np.uint8)).save(tmp_path / "m" / "scene_0.jpg")
    os.utime(tmp_path / "m" / "scene_0.jpg", ns=(1, 1))  # another texture: another fingerprint
    again = plate_mesh(occluder, obj, tmp_path / "cache")
    assert again.visual.vertex_colors[:, :3].max() < 10
    assert len(list((tmp_path / "cache").glob("plate_*.npz"))) == 1
    with pytest.raises(InputError, match="has no appearance"):
        trimesh.creation.box().export(tmp_path / "plain.ply")
        plate_mesh(occluder, tmp_path / "plain.ply", None)


def test_the_plate_of_a_chunked_vertex_coloured_mesh_shows_its_colours():
    from occlusar.geometry import cam_from_world_looking_at
    from occlusar.moving.plate import PlateRenderer
    from occlusar.view.offscreen import Renderer

    floor = trimesh.creation.box([4.0, 4.0, 0.1]).subdivide().subdivide().subdivide()
    floor.visual.vertex_colors = np.tile([200, 60, 30, 255], (len(floor.vertices), 1)).astype(np.uint8)
    K = np.array([[80.0, 0, 48], [0, 80.0, 32], [0, 0, 1]])
    r = Renderer(96, 64)
    try:
        plate = PlateRenderer(r, floor, K, 96, 64, 0.01, 100.0, chunk_faces=200, cull_faces=False)
        assert len(plate.chunks) >= 4
        rgb, depth = plate.render(cam_from_world_looking_at([0.0, -2.0, 1.5], [0.0, 0.0, 0.0]), (16, 16, 80, 48))
    finally:
        r.close()
    assert rgb.shape == (32, 64, 3) and (depth > 0).all()
    assert np.abs(rgb.reshape(-1, 3).mean(0) - [200, 60, 30]).max() < 3


def test_the_plate_drawn_from_the_patches_that_reach_the_rectangle_is_the_whole_meshs():
    from occlusar.geometry import cam_from_world_looking_at
    from occlusar.moving.plate import PlateRenderer, face_patches
    from occlusar.view.offscreen import Renderer

    room = trimesh.creation.box([4.0, 4.0, 2.5]).subdivide().subdivide().subdivide().subdivide()
    room.invert()  # seen from inside
    room.visual.vertex_colors = np.random.default_rng(2).integers(0, 255, (len(room.vertices), 4), np.uint8)
    patch, sizes, corners = face_patches(np.asarray(room.vertices), np.asarray(room.faces), 64)
    assert sizes.sum() == len(room.faces) and sizes.max() <= 64 and np.array_equal(np.bincount(patch), sizes)
    v = np.asarray(room.vertices)[np.asarray(room.faces)]  # every face inside its patch's box
    lo, hi = corners.min(1)[patch], corners.max(1)[patch]
    assert np.all(v >= lo[:, None] - 1e-9) and np.all(v <= hi[:, None] + 1e-9)
    K = np.array([[90.0, 0, 64], [0, 90.0, 48], [0, 0, 1]])
    r = Renderer(128, 96)
    try:
        culled = PlateRenderer(r, room, K, 128, 96, 0.01, 100.0, patch_faces=64)
        whole = PlateRenderer(r, room, K, 128, 96, 0.01, 100.0, cull_faces=False)
        assert culled.culled and not whole.culled
        rect = (40, 30, 90, 80)
        for k in range(6):  # the camera turns a little per frame: the subset is kept, the pixels are the same
            cfw = cam_from_world_looking_at([0.0, -1.5, 0.2], [0.1 * k, 0.0, 0.0])
            culled.prepare(cfw, [rect])
            a, da = culled.render(cfw, rect)
            b, db = whole.render(cfw, rect)
            assert (da > 0).all() and np.abs(da - db).max() < 1e-4
            assert np.abs(a.astype(int) - b).max() <= 1
            assert 0 < culled.faces_drawn < 0.5 * len(room.faces)  # a fraction of the room reaches it
        assert culled.rebuilds < 6
        culled.close()
        whole.close()
    finally:
        r.close()


def test_the_plate_drawn_by_the_array_renderer_is_pyrenders_pixel_for_pixel():
    from occlusar.geometry import cam_from_world_looking_at
    from occlusar.moving.plate import PlateRenderer
    from occlusar.view.gl import ArrayRenderer
    from occlusar.view.offscreen import Renderer

    room = trimesh.creation.box([4.0, 4.0, 2.5]).subdivide().subdivide().subdivide()
    room.invert()  # seen from inside
    room.visual.vertex_colors = np.random.default_rng(3).integers(0, 255, (len(room.vertices), 4), np.uint8)
    room.visual.vertex_colors[:, 3] = 255
    K = np.array([[90.0, 0, 64], [0, 90.0, 48], [0, 0, 1]])
    arrays, pyr = ArrayRenderer(128, 96), Renderer(128, 96)
    try:
        a = PlateRenderer(arrays, room, K, 128, 96, 0.01, 100.0, patch_faces=64)
        b = PlateRenderer(pyr, room, K, 128, 96, 0.01, 100.0, patch_faces=64)
        half = K / [[2.0], [2.0], [1.0]]  # the plate's grid at half the resolution, as the pass draws it
        for k in range(4):
            cfw = cam_from_world_looking_at([0.0, -1.5, 0.2], [0.2 * k, 0.0, 0.1 * k])
            for rect, cam in (((40, 30, 90, 80), K), ((0, 0, 64, 48), K), ((10, 8, 40, 30), half)):
                ca, da = a.render(cfw, rect, cam)
                cb, db = b.render(cfw, rect, cam)
                assert (da > 0).any()
                assert np.array_equal(ca, cb) and np.array_equal(da, db)
        assert arrays._other is None  # drawn by the array renderer itself, not by a pyrender renderer of its own
        a.close()
        b.close()
    finally:
        arrays.close()
        pyr.close()


def test_the_plate_drawn_without_multisampling_has_one_sample_a_pixel():
    from occlusar.geometry import cam_from_world_looking_at
    from occlusar.moving.plate import PlateRenderer
    from occlusar.view.gl import ArrayRenderer
    from occlusar.view.offscreen import Renderer

    floor = trimesh.creation.box([4.0, 4.0, 0.02]).subdivide().subdivide()
    floor.visual.vertex_colors = [200, 40, 40, 255]
    box = trimesh.creation.box([0.5, 0.5, 0.5]).subdivide()
    box.apply_translation([0.0, 0.0, 0.26])
    box.visual.vertex_colors = [30, 60, 220, 255]
    scene = trimesh.util.concatenate([floor, box])
    K = np.array([[90.0, 0, 64], [0, 90.0, 48], [0, 0, 1]])
    cfw = cam_from_world_looking_at([0.3, -2.0, 1.0], [0.0, 0.0, 0.2])
    rect = (20, 10, 110, 90)
    arrays, pyr = ArrayRenderer(128, 96), Renderer(128, 96)
    try:
        one, four = (PlateRenderer(arrays, scene, K, 128, 96, 0.01, 100.0, multisample=m) for m in (False, True))
        c1, d1 = one.render(cfw, rect)
        c4, d4 = four.render(cfw, rect)
        pure = {(200, 40, 40), (30, 60, 220)}
        colours1 = {tuple(c) for c in c1[d1 > 0]}
        assert colours1 <= pure and len(colours1) == 2  # no pixel mixes the box and the floor
        assert len({tuple(c) for c in c4[d4 > 0]} - pure) > 0  # the multisampled silhouette blends them
        both = (d1 > 0) & (d4 > 0) & (c1 == c4).all(-1)
        assert both.sum() > 0.9 * (d1 > 0).sum() and np.median(np.abs(d1[both] / d4[both] - 1)) < 0.02
        # a pyrender renderer draws its own way: the option is not passed to it
        p1, p4 = (PlateRenderer(pyr, scene, K, 128, 96, 0.01, 100.0, multisample=m) for m in (False, True))
        assert all(np.array_equal(x, y) for x, y in zip(p1.render(cfw, rect), p4.render(cfw, rect), strict=True))
        for p in (one, four, p1, p4):
            p.close()
    finally:
        arrays.close()
        pyr.close()
