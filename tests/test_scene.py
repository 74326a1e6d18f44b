"""Scene folders: load, save, derive, validation, streaming."""

import json
import shutil

import numpy as np
import pytest

from mvframe import Camera, InputError, Scene, SceneFormatError, imageio
from mvframe.core.scene import edit_record


def small_scene(tmp_path, n=3):
    cams = [Camera.look_at(f"v{i}", [i, 0, 0], [0, 0, 5], [0, -1, 0], 16, 12) for i in range(n)]
    src = tmp_path / "src"
    paths = []
    for i in range(n):
        p = src / f"img{i}.png"
        imageio.write_image(p, np.full((12, 16, 3), 0.1 * (i + 1), np.float32))
        paths.append(p)
    s = Scene.new(tmp_path / "staging", cams, paths, name="small")
    s.save(tmp_path / "scene")
    return tmp_path / "scene"


def test_save_load_round_trip(tmp_path):
    folder = small_scene(tmp_path)
    s = Scene.load(folder)
    assert len(s) == 3 and s.name == "small"
    data = json.loads((folder / "scene.json").read_text())
    assert data["format"] == "mvframe.scene" and data["version"] == 1
    assert all(not v["image"]["path"].startswith("/") for v in data["views"])
    img = s.view("v1").image()
    assert img.shape == (12, 16, 3) and img.dtype == np.float32
    np.testing.assert_allclose(img, 0.2, atol=2e-3)


def test_derive_never_touches_the_input(tmp_path):
    folder = small_scene(tmp_path)
    before = {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()}
    s = Scene.load(folder)
    with pytest.raises(RuntimeError, match="read-only"):
        s.set_image("v0", np.zeros((12, 16, 3), np.float32))
    d = s.derive(tmp_path / "work")
    d.set_image("v0", np.ones((12, 16, 3), np.float32))
    d.set_mask("v0", "remove", np.eye(12, 16, dtype=bool))
    d.add_history(edit_record("x", "p", "1", {}, s.digest()))
    d.save(tmp_path / "out")
    after = {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()}
    assert before == after
    o = Scene.load(tmp_path / "out")
    np.testing.assert_allclose(o.view("v0").image(), 1.0)
    np.testing.assert_array_equal(o.view("v0").mask("remove"), np.eye(12, 16, dtype=bool))
    assert o.view("v1").mask("remove") is None
    assert len(o.history) == 1 and o.digest() != s.digest()


def test_digest_is_content_based(tmp_path):
    folder = small_scene(tmp_path)
    shutil.copytree(folder, tmp_path / "copy")
    assert Scene.load(folder).digest() == Scene.load(tmp_path / "copy").digest()


def test_validation_error_names_the_field(tmp_path):
    folder = small_scene(tmp_path)
    data = json.loads((folder / "scene.json").read_text())
    data["views"][1]["camera"]["fx"] = -3
    (folder / "scene.json").write_text(json.dumps(data))
    with pytest.raises(SceneFormatError, match=r"views\.1\.camera\.fx"):
        Scene.load(folder)


def test_path_escaping_the_folder_is_refused(tmp_path):
    folder = small_scene(tmp_path)
    data = json.loads((folder / "scene.json").read_text())
    data["views"][0]["image"]["path"] = "../src/img0.png"
    (folder / "scene.json").write_text(json.dumps(data))
    with pytest.raises(SceneFormatError, match="escapes the scene folder"):
        Scene.load(folder)
    # through a symlink too
    data["views"][0]["image"]["path"] = "images/link.png"
    (folder / "images" / "link.png").symlink_to(tmp_path / "src" / "img0.png")
    (folder / "scene.json").write_text(json.dumps(data))
    with pytest.raises(SceneFormatError, match="escapes"):
        Scene.load(folder)


def test_missing_and_truncated_images_name_file_and_view(tmp_path):
    folder = small_scene(tmp_path)
    s = Scene.load(folder)
    p = s.view("v2").image_path
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match=r"v2.*truncated|truncated.*v2"):
        s.view("v2").image()
    p.unlink()
    with pytest.raises(InputError, match="not found"):
        s.view("v2").image()


def test_up_from_cameras_and_extent(tmp_path):
    s = Scene.load(small_scene(tmp_path))
    np.testing.assert_allclose(s.up, [0, -1, 0], atol=1e-9)  # look_at with up (0,-1,0)
    assert s.extent() > 0


def test_views_stream(tmp_path):
    # a View holds paths, not pixels: iterating keeps no image alive
    import gc
    import weakref

    s = Scene.load(small_scene(tmp_path))
    refs = []
    for v in s.views:
        img = v.image()
        refs.append(weakref.ref(img)) if hasattr(img, "__weakref__") else None
        del img
    gc.collect()
    assert all(r() is None for r in refs)


def test_view_lookup_lists_ids(tmp_path):
    s = Scene.load(small_scene(tmp_path))
    with pytest.raises(InputError, match="v0, v1, v2"):
        s.view("nope")
