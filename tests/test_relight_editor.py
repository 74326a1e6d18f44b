"""The relight editor's command line: bad input is refused before any work."""

import json
import shutil

import pytest

from conftest import run_cli


@pytest.fixture()
def sunny_room(room, tmp_path):
    dst = tmp_path / "room"
    shutil.copytree(room, dst)
    data = json.loads((dst / "scene.json").read_text())
    data["lighting"]["sun"] = {"direction": [0.5, 0.5, 0.70710678]}
    (dst / "scene.json").write_text(json.dumps(data))
    return dst


def bad(p, *needles, out=None):
    assert p.returncode == 2, (p.returncode, p.stderr)
    assert "Traceback" not in p.stderr
    for n in needles:
        assert n in p.stderr, (n, p.stderr)
    if out is not None:
        assert not out.exists()


def test_sun_below_horizon(sunny_room, tmp_path):
    out = tmp_path / "o"
    bad(run_cli("chain", sunny_room, "relight", "--sun", "120,-5", "--weights",
                sunny_room / "scene.json", "--out", out), "below the horizon", out=out)
    bad(run_cli("chain", sunny_room, "relight", "--sun", "north", "--out", out), "--sun",
        out=out)


def test_missing_and_corrupt_weights(sunny_room, tmp_path):
    out = tmp_path / "o"
    bad(run_cli("chain", sunny_room, "relight", "--sun", "120,30", "--weights",
                tmp_path / "none.safetensors", "--out", out), "none.safetensors", "not found",
        out=out)
    broken = tmp_path / "broken.safetensors"
    broken.write_bytes(b"\x00\x01garbage")
    bad(run_cli("chain", sunny_room, "relight", "--sun", "120,30", "--weights", broken,
                "--out", out), "broken.safetensors", out=out)


def test_no_proxy(sunny_room, tmp_path):
    data = json.loads((sunny_room / "scene.json").read_text())
    data["proxy"] = None
    (sunny_room / "scene.json").write_text(json.dumps(data))
    out = tmp_path / "o"
    bad(run_cli("chain", sunny_room, "relight", "--sun", "120,30", "--out", out),
        "needs a proxy", "mvframe reconstruct", out=out)


def test_no_source_sun(room, tmp_path):
    out = tmp_path / "o"
    w = tmp_path / "w.safetensors"
    w.write_bytes(b"x")
    bad(run_cli("chain", room, "relight", "--sun", "120,30", "--weights", w, "--out", out),
        "no sun direction", "--source-sun", out=out)


def test_auto_source_sun_without_the_detector_is_refused(sunny_room, tmp_path, monkeypatch):
    import mvframe
    from mvframe_sun_relight import detector
    from mvframe_sun_relight.editor import Relight, RelightParams

    monkeypatch.setattr(detector, "SHIPPED_DETECTOR", tmp_path / "gone.safetensors")
    scene = mvframe.Scene.load(sunny_room)
    with pytest.raises(mvframe.InputError, match="gone.safetensors.*mvframe train sun_shadows"):
        Relight().check(scene, RelightParams(sun="120,30", source_sun="auto"))
    # the luminance cue does without it
    Relight().check(scene, RelightParams(sun="120,30", source_sun="auto", auto_cue="luminance"))


def test_relight_every_view_with_the_shipped_weights(sunny_room, tmp_path):
    """The editor through the CLI: every view relit (changed, finite, same size), the new
    sun recorded; the same command gives the same images again (weights only, eval mode),
    also with the views spread over two worker processes (each loads the weights; forked
    children deadlocked in torch's thread pool before the executor spawned them)."""
    import numpy as np

    import mvframe

    outs = []
    for name, executor in (("a", "serial"), ("b", "processes")):
        out = tmp_path / name
        p = run_cli("--threads", "2", "--executor", executor, "chain", sunny_room, "relight",
                    "--sun", "200,40", "--out", out)
        assert p.returncode == 0, p.stderr
        outs.append(mvframe.Scene.load(out))
    src = mvframe.Scene.load(sunny_room)
    a, b = outs
    assert a.view_ids == src.view_ids
    for v in src.views:
        ia, ib, i0 = a.view(v.id).image(), b.view(v.id).image(), v.image()
        assert ia.shape == i0.shape and np.isfinite(ia).all()
        assert np.abs(ia - i0).mean() > 1e-3  # relit, not copied
        assert np.array_equal(ia, ib)
    frame_az_el = a.metadata["relight"]["target_sun_az_el"]
    assert frame_az_el == [200.0, 40.0]
    assert not np.allclose(a.lighting.sun.direction, src.lighting.sun.direction)
    assert a.history[-1].editor == "relight"


def test_render_relit_novel_view(sunny_room, tmp_path):
    """`render --renderer relight`: a novel view rendered by ULR, then relit at its camera:
    the same size as ULR's frame, different from it, and the coverage mask kept."""
    import numpy as np

    import mvframe

    ulr, rel = tmp_path / "ulr", tmp_path / "rel"
    view = mvframe.Scene.load(sunny_room).view_ids[3]
    p = run_cli("--threads", "1", "render", sunny_room, "--view", view, "--exclude-input",
                "--out", ulr)
    assert p.returncode == 0, p.stderr
    p = run_cli("--threads", "1", "render", sunny_room, "--renderer", "relight", "--view",
                view, "--exclude-input", "--out", rel, "--sun", "200,40")
    assert p.returncode == 0, p.stderr
    a = mvframe.imageio.read_image(ulr / f"{view}.png", "srgb8")
    b = mvframe.imageio.read_image(rel / f"{view}.png", "srgb8")
    assert a.shape == b.shape and np.abs(a - b).mean() > 1e-3
    assert (rel / f"{view}.coverage.png").is_file()
    bad(run_cli("render", sunny_room, "--renderer", "relight", "--view", view, "--out",
                tmp_path / "x", "--sun", "200,-3"), "below the horizon", out=tmp_path / "x")


def test_chain_inpaint_then_relight(tmp_path):
    """`chain S inpaint ... relight ...` (issue 7): one command, both edits in the history,
    the box removed (not relit back in) and the view relit from the inpainted image."""
    import numpy as np
    from inpaint_fixture import make_box_room

    import mvframe

    path = tmp_path / "scene"
    make_box_room(path, views=6, width=128, height=96)
    out, only = tmp_path / "out", tmp_path / "inpainted"
    common = ("-q", "--threads", "1", "chain", path, "inpaint", "--select-box",
              "1.55,-3.05,-0.05,2.65,-2.25,0.95", "--dilate", "2")
    p = run_cli(*common, "relight", "--sun", "200,40", "--source-sun", "120,45", "--view",
                "v002", "--out", out)
    assert p.returncode == 0, p.stderr
    p = run_cli(*common, "--out", only)
    assert p.returncode == 0, p.stderr
    res, inp = mvframe.Scene.load(out), mvframe.Scene.load(only)
    assert [h.editor for h in res.history] == ["inpaint", "relight"]
    relit, before = res.view("v002").image(), inp.view("v002").image()
    assert np.isfinite(relit).all() and np.abs(relit - before).mean() > 1e-3
    filled = inp.view("v002").mask("inpainted")
    assert filled.sum() > 200
    img = mvframe.imageio.tonemap(relit)[filled]
    assert (img[:, 0] - img[:, 1] < 0.3).mean() > 0.95  # no red box
    np.testing.assert_array_equal(res.view("v000").image(), inp.view("v000").image())
