"""`mvframe bench relight` end to end on a tiny synthetic scene whose proxy is its true mesh:
every entry and key, the figures a true proxy pins down, and bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import run_cli, tree_hash
from mvframe import Proxy, RunContext, Scene
from mvframe_datasets.synth import OutdoorParams, OutdoorSynthesizer

MODELS = ("full", "no_refinement", "grey_shadows", "no_buffers", "no_augmentation", "shipped")
BASELINES = ("identity", "proxy_shadows")


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    """(the synthetic scene without a proxy, the same with its true mesh as the proxy)."""
    root = tmp_path_factory.mktemp("relight-bench")
    bare = root / "bare"
    bare.mkdir()
    p = OutdoorParams(seed=10, views=4, size="96x72", spp=4, suns=3, skies=1, eval_suns=1)
    OutdoorSynthesizer().generate(p, bare, RunContext.create(quiet=True))
    scene = Scene.load(bare)
    ctx = RunContext.create(quiet=True)
    work = ctx.derive(scene, "with-proxy")
    work.set_proxy(Proxy.load(bare / "gt" / "mesh.ply"))
    work.save(root / "true")
    return bare, root / "true"


@pytest.fixture(scope="module")
def bench(scenes, tmp_path_factory):
    _, true = scenes
    out = tmp_path_factory.mktemp("relight-json") / "relight.json"
    before = tree_hash(true)
    p = run_cli("-q", "--threads", "2", "bench", "relight", "--scene", true, "--targets", "2",
                "--views", "2", "--json", out)
    assert p.returncode == 0, p.stderr
    assert tree_hash(true) == before
    return json.loads(out.read_text())


def test_every_entry_and_key(bench):
    res = bench["results"]
    assert set(res) == set(MODELS) | set(BASELINES)
    assert bench["ours"] == "full" and "missing_weights" not in bench
    assert bench["targets"] == ["sun_01", "sun_02"] and len(bench["views"]) == 2
    assert bench["image_size"] == "96x72"
    for name, r in res.items():
        assert all(np.isfinite(r[k]) for k in ("l1", "l2", "psnr", "ssim")), name
        assert 0 < r["l1"] < 1 and 0 < r["l2"] < 1 and 0 < r["ssim"] <= 1
    for name in MODELS:
        r = res[name]
        assert r["seconds_per_view"] == pytest.approx(
            r["buffers_seconds_per_view"] + r["network_seconds_per_view"])
        assert "source_sun_error_deg" in r
    for name in BASELINES:
        assert "seconds_per_view" not in res[name] and "source_sun_error_deg" not in res[name]


def test_relighting_beats_the_unchanged_input(bench):
    res = bench["results"]
    for name in MODELS + ("proxy_shadows",):
        assert res[name]["l1"] < 0.8 * res["identity"]["l1"], (name, res[name]["l1"])


def test_a_true_proxy_casts_the_true_shadows(bench):
    """With the true mesh as the proxy, the proxy's shadow masks are the rendered truth's
    (up to pixels on shadow boundaries) and `--source-sun auto` finds the sun."""
    res = bench["results"]
    for which in ("src", "tgt"):
        assert res["proxy_shadows"][f"mask_l1_{which}"] < 0.01
        # no_refinement relights with the proxy's masks themselves
        assert res["no_refinement"][f"mask_l1_{which}"] == res["proxy_shadows"][
            f"mask_l1_{which}"]
    assert res["full"]["source_sun_error_deg"] < 3.0


def test_weights_dir(scenes, tmp_path):
    _, true = scenes
    empty = tmp_path / "empty"
    empty.mkdir()
    out = tmp_path / "a.json"
    p = run_cli("-q", "bench", "relight", "--scene", true, "--targets", "1", "--views", "1",
                "--weights-dir", empty, "--json", out)
    assert p.returncode == 0, p.stderr
    got = json.loads(out.read_text())
    assert got["ours"] == "shipped"
    assert sorted(got["missing_weights"]) == sorted(set(MODELS) - {"shipped"})
    assert set(got["results"]) == {"shipped"} | set(BASELINES)
    # a corrupt weights file is named, and nothing is written
    (empty / "full.safetensors").write_bytes(b"not a weights file")
    p = run_cli("-q", "bench", "relight", "--scene", true, "--targets", "1", "--views", "1",
                "--weights-dir", empty, "--json", tmp_path / "b.json")
    assert p.returncode == 2 and "full.safetensors" in p.stderr and "Traceback" not in p.stderr
    assert not (tmp_path / "b.json").exists()


def test_bad_scenes(scenes, tmp_path):
    bare, _ = scenes
    p = run_cli("-q", "bench", "relight", "--scene", bare, "--json", tmp_path / "a.json")
    assert p.returncode == 2 and "mvframe reconstruct" in p.stderr
    assert not (tmp_path / "a.json").exists()
    room = tmp_path / "room"
    from mvframe.core.example import make_room_scene

    make_room_scene(room, views=2, width=32, height=24, seed=0)
    p = run_cli("-q", "bench", "relight", "--scene", room, "--json", tmp_path / "b.json")
    assert p.returncode == 2 and "2 suns" in p.stderr and "Traceback" not in p.stderr
    assert not (tmp_path / "b.json").exists()
