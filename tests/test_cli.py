"""The command line end to end: chains with a third-party plugin, rendering, and every
kind of bad input (status 2, one message, no traceback, nothing written, input intact)."""

import json
import shutil

import pytest

from conftest import run_cli, tree_hash


@pytest.fixture()
def scene(room, tmp_path):
    dst = tmp_path / "scene"
    shutil.copytree(room, dst)
    return dst


def assert_bad_input(proc, *needles, out=None):
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if "error" in ln]
    assert len(lines) == 1, proc.stderr
    for n in needles:
        assert n in proc.stderr, (n, proc.stderr)
    if out is not None:
        assert not out.exists()
        assert not list(out.parent.glob(f".{out.name}.tmp-*"))


def test_plugins_json_lists_builtin_and_thirdparty(thirdparty_installed):
    p = run_cli("plugins", "--json")
    assert p.returncode == 0, p.stderr
    entries = json.loads(p.stdout)
    by = {(e["kind"], e["name"]): e for e in entries}
    assert by[("renderer", "ulr")]["plugin"] == "builtin"
    assert by[("editor", "exposure")]["plugin"].startswith("mvframe-thirdparty-example")
    assert all({"name", "kind", "plugin", "status"} <= set(e) for e in entries)


def test_chain_runs_a_thirdparty_editor(scene, tmp_path, thirdparty_installed):
    before = tree_hash(scene)
    out = tmp_path / "edited"
    p = run_cli("-q", "chain", scene, "exposure", "--stops", "1", "relief", "--strength",
                "0.3", "--out", out)
    assert p.returncode == 0, p.stderr
    assert tree_hash(scene) == before
    info = json.loads(run_cli("info", out, "--json").stdout)
    assert info["views"] == 12 and info["has_proxy"] is True
    assert [h["editor"] for h in info["history"]] == ["exposure", "relief"]
    h = info["history"][0]
    assert h["params"] == {"stops": 1.0, "view": None}
    assert h["plugin"].startswith("mvframe-thirdparty-example") and h["plugin_version"] == "0.3.1"
    assert len(h["input_digest"]) == 64
    assert info["image_size"]["v000"] == [160, 120]
    # the exposure step doubled the linear values (up to 8-bit rounding and clipping)
    from mvframe import Scene

    a = Scene.load(scene).view("v004").image()
    b = Scene.load(tmp_path / "edited").view("v004").image()
    assert not (tmp_path / "edited" / "steps").exists()
    m = a < 0.4
    import numpy as np

    ratio = np.median(b[m] / np.maximum(a[m], 1e-3))
    assert 1.3 < ratio < 2.1  # 2x exposure then relief shading in [0.7, 1]


def test_chain_out_before_steps_and_keep_intermediate(scene, tmp_path, thirdparty_installed):
    out = tmp_path / "e"
    p = run_cli("-q", "chain", scene, "--out", out, "--keep-intermediate", "exposure",
                "--stops", "0.5", "exposure", "--stops", "0.5")
    assert p.returncode == 0, p.stderr
    steps = sorted(x.name for x in (out / "steps").iterdir())
    assert steps == ["01-exposure", "02-exposure"]
    inter = json.loads(run_cli("info", out / "steps" / "01-exposure", "--json").stdout)
    assert len(inter["history"]) == 1


def test_step_help_shows_params(scene, thirdparty_installed):
    p = run_cli("chain", scene, "exposure", "--help")
    assert p.returncode == 0 and "--stops" in p.stdout and "exposure change in stops" in p.stdout


def test_render_held_out_view(scene, tmp_path):
    out = tmp_path / "r"
    p = run_cli("-q", "render", scene, "--renderer", "ulr", "--view", "v002", "--exclude-input",
                "--out", out)
    assert p.returncode == 0, p.stderr
    from mvframe import Scene, imageio, metrics

    img = imageio.read_image(out / "v002.png")
    cov = imageio.read_mask(out / "v002.coverage.png")
    assert metrics.psnr(img, Scene.load(scene).view("v002").image(), cov) > 27


def test_render_camera_and_path_files(scene, tmp_path):
    from mvframe import Camera

    cams = [Camera.look_at(f"f{i}", [2.0 - i * 0.2, 0.5, 1.5], [0, 0, 1.2], [0, 0, 1], 80, 60)
            .model_dump(mode="json") for i in range(3)]
    (tmp_path / "one.json").write_text(json.dumps(cams[0]))
    (tmp_path / "path.json").write_text(json.dumps(cams))
    assert run_cli("-q", "render", scene, "--camera", tmp_path / "one.json", "--out",
                   tmp_path / "a").returncode == 0
    p = run_cli("-q", "render", scene, "--path", tmp_path / "path.json", "--out", tmp_path / "b")
    assert p.returncode == 0, p.stderr
    assert sorted(x.name for x in (tmp_path / "b").glob("f*.png") if "coverage" not in x.name) \
        == ["f0.png", "f1.png", "f2.png"]


# -- bad input ---------------------------------------------------------------------------
def test_invalid_scene_json_names_the_field(scene, tmp_path, thirdparty_installed):
    data = json.loads((scene / "scene.json").read_text())
    data["views"][3]["camera"]["width"] = "wide"
    (scene / "scene.json").write_text(json.dumps(data))
    before = tree_hash(scene)
    out = tmp_path / "o"
    p = run_cli("chain", scene, "exposure", "--out", out)
    assert_bad_input(p, "views.3.camera.width", "scene.json", out=out)
    assert tree_hash(scene) == before


def test_path_escaping_scene(scene, tmp_path, thirdparty_installed):
    data = json.loads((scene / "scene.json").read_text())
    data["views"][0]["masks"] = {"remove": "../../etc/passwd"}
    (scene / "scene.json").write_text(json.dumps(data))
    before = tree_hash(scene)
    out = tmp_path / "o"
    p = run_cli("chain", scene, "exposure", "--out", out)
    assert_bad_input(p, "escapes the scene folder", "views.0.masks.remove", out=out)
    assert tree_hash(scene) == before
    p = run_cli("info", scene)
    assert_bad_input(p, "escapes the scene folder")


def test_scene_without_poses_is_refused(scene, tmp_path, thirdparty_installed):
    data = json.loads((scene / "scene.json").read_text())
    data["metadata"]["needs_poses"] = True
    (scene / "scene.json").write_text(json.dumps(data))
    out = tmp_path / "o"
    p = run_cli("chain", scene, "exposure", "--out", out)
    assert_bad_input(p, "no camera poses", "mvframe reconstruct", out=out)


def test_missing_image_names_file_and_view(scene, tmp_path, thirdparty_installed):
    (scene / "images" / "v005.png").unlink()
    before = tree_hash(scene)
    out = tmp_path / "o"
    p = run_cli("-q", "chain", scene, "exposure", "--out", out)
    assert_bad_input(p, "v005.png", "view 'v005'", "not found", out=out)
    assert tree_hash(scene) == before


def test_truncated_image_names_file_and_view(scene, tmp_path, thirdparty_installed):
    img = scene / "images" / "v007.png"
    img.write_bytes(img.read_bytes()[:300])
    before = tree_hash(scene)
    out = tmp_path / "o"
    p = run_cli("-q", "chain", scene, "exposure", "--out", out)
    assert_bad_input(p, "v007.png", "view 'v007'", "truncated", out=out)
    assert tree_hash(scene) == before


def test_unknown_editor_lists_available(scene, tmp_path, thirdparty_installed):
    out = tmp_path / "o"
    p = run_cli("chain", scene, "inpaintx", "--out", out)
    assert_bad_input(p, "unknown editor 'inpaintx'", "exposure", "relief", out=out)


def test_unknown_renderer_lists_available(scene, tmp_path):
    out = tmp_path / "o"
    p = run_cli("render", scene, "--renderer", "nerf", "--view", "v000", "--out", out)
    assert_bad_input(p, "unknown renderer 'nerf'", "ulr", out=out)


def test_missing_requirement(scene, tmp_path, thirdparty_installed):
    data = json.loads((scene / "scene.json").read_text())
    data["proxy"] = None
    (scene / "scene.json").write_text(json.dumps(data))
    before = tree_hash(scene)
    out = tmp_path / "o"
    p = run_cli("chain", scene, "relief", "--out", out)
    assert_bad_input(p, "needs a proxy", "mvframe reconstruct", out=out)
    assert tree_hash(scene) == before
    p = run_cli("render", scene, "--view", "v000", "--out", out)
    assert_bad_input(p, "renderer 'ulr' needs a proxy", out=out)


def test_invalid_option_value(scene, tmp_path, thirdparty_installed):
    before = tree_hash(scene)
    out = tmp_path / "o"
    p = run_cli("chain", scene, "exposure", "--stops", "loud", "--out", out)
    assert_bad_input(p, "--stops", "'loud'", out=out)
    p = run_cli("chain", scene, "exposure", "--stops", "99", "--out", out)
    assert_bad_input(p, "--stops", "less than or equal to 10", out=out)
    p = run_cli("chain", scene, "exposure", "--view", "nope", "--out", out)
    assert_bad_input(p, "no view 'nope'", out=out)
    p = run_cli("chain", scene, "exposure", "--bogus", "1", "--out", out)
    assert_bad_input(p, "--bogus", out=out)
    assert tree_hash(scene) == before


def test_output_rules(scene, tmp_path, thirdparty_installed):
    out = tmp_path / "o"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    p = run_cli("chain", scene, "exposure", "--out", out)
    assert_bad_input(p, "already exists")
    assert (out / "keep.txt").read_text() == "mine"
    p = run_cli("chain", scene, "exposure", "--out", scene / "inside")
    assert_bad_input(p, "must not be, contain or lie inside the input")
    p = run_cli("chain", scene, "exposure")
    assert_bad_input(p, "--out OUT is required")


def test_not_a_scene(tmp_path):
    p = run_cli("info", tmp_path)
    assert_bad_input(p, "not an mvframe scene")
    (tmp_path / "scene.json").write_text("{not json")
    p = run_cli("info", tmp_path)
    assert_bad_input(p, "not valid JSON")


def test_synth_bad_input(tmp_path):
    out = tmp_path / "o"
    p = run_cli("synth", "outdoor", "--size", "0x0", "--out", out)
    assert_bad_input(p, "--size", out=out)
    p = run_cli("synth", "outdoor", "--views", "1", "--out", out)
    assert_bad_input(p, "--views", "at least 2", out=out)
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    p = run_cli("synth", "outdoor", "--views", "2", "--size", "32x24", "--out",
                blocker / "scene")
    assert_bad_input(p, "cannot write the output there")
