"""`mvframe bench inpaint` on a tiny synthetic courtyard against its object-free truth: every
method's keys, figures checked against what the test measures itself, and bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import run_cli, tree_hash
from mvframe import RunContext, Scene, imageio, metrics
from mvframe_datasets.synth import OutdoorParams, OutdoorSynthesizer
from mvframe_inpaint_planes.bench import _true_background, consistency
from mvframe_inpaint_planes.selection import dilate, layer_masks

METHODS = ("planes", "telea", "patchmatch_per_view", "reprojection_only")
KEYS = ("psnr", "ssim", "l1", "consistency", "seconds_per_view", "peak_memory_mb")


@pytest.fixture(scope="module")
def street(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "street"
    out.mkdir()
    p = OutdoorParams(seed=10, views=4, size="128x96", spp=4, suns=1, skies=1, eval_suns=1)
    # (the seed draws a courtyard; naming the variant would draw a different one)
    OutdoorSynthesizer().generate(p, out, RunContext.create(quiet=True))
    return out


@pytest.fixture(scope="module")
def unedited(street):
    """What the input scores itself, objects in place: the figures no removal may keep."""
    scene = Scene.load(street)
    gt = scene.files["gt"]
    masks = {k: dilate(m, 3) for k, m in layer_masks(scene, "removable").items()}
    truth = {k: imageio.read_image(gt / "composite_noobj" / f"{k}.exr", "linear_exr")
             for k in masks}
    images = {k: scene.view(k).image() for k in masks}
    psnr = np.mean([metrics.psnr(images[k], truth[k], masks[k]) for k in masks])
    return {"psnr": float(psnr), "masks": masks,
            "consistency": consistency(images, masks, scene, _true_background(gt))}


@pytest.fixture(scope="module")
def bench(street, tmp_path_factory):
    out = tmp_path_factory.mktemp("bench-json") / "inpaint.json"
    before = tree_hash(street)
    p = run_cli("-q", "--threads", "2", "bench", "inpaint", "--scene", street, "--proxy", "true",
                "--json", out)
    assert p.returncode == 0, p.stderr
    assert tree_hash(street) == before  # the scene is read, never written
    return json.loads(out.read_text())


def test_every_method_and_key(bench, unedited):
    assert bench["benchmark"] == "inpaint" and bench["ours"] == "planes"
    res = bench["results"]
    assert set(res) == set(METHODS)
    assert sum(int(m.sum()) for m in unedited["masks"].values()) > 1000
    for name in METHODS:
        r = res[name]
        assert all(np.isfinite(r[k]) for k in KEYS), (name, r)
        # every method removed the objects: far nearer the truth than the input is
        assert r["psnr"] > unedited["psnr"] + 4, (name, r["psnr"], unedited["psnr"])
        assert 0 < r["ssim"] <= 1 and 0 < r["l1"] < 1
        assert r["seconds_per_view"] > 0 and r["peak_memory_mb"] > 0
    # the methods that make depth report it; with --proxy true the cleaned proxy is the
    # true mesh less the objects, so reprojection_only's depth is the truth's
    assert res["reprojection_only"]["depth_error_m"] == pytest.approx(0.0, abs=1e-6)
    assert res["reprojection_only"]["depth_coverage"] == 1.0
    assert 0 <= res["planes"]["depth_error_m"] < 0.02
    assert "depth_error_m" not in res["telea"] and "depth_error_m" not in res["patchmatch_per_view"]


def test_ours_is_split_by_its_layers(bench):
    r = bench["results"]["planes"]
    assert 0 < r["synthesised_share"] < 1
    assert np.isfinite(r["psnr_synthesised"]) and np.isfinite(r["psnr_reprojected"])
    assert "synthesised_share" not in bench["results"]["telea"]
    # the synthesised fill's level against the truth's, split by the truth's sunlight: the
    # whole is the pixel-weighted sum of its two parts
    share = r["synthesised_sunlit_share"]
    assert 0 <= share <= 1
    assert abs(r["synthesised_bias"]) < 0.5
    parts = [(share, "synthesised_bias_sunlit"), (1 - share, "synthesised_bias_shadowed")]
    assert r["synthesised_bias"] == pytest.approx(
        sum(w * r[k] for w, k in parts if w > 0), abs=1e-9)
    assert "synthesised_bias" not in bench["results"]["telea"]
    # and by the object-free truth's surfaces: walls and ground
    assert 0 <= r["synthesised_vertical_share"] <= 1
    assert any(np.isfinite(r[f"psnr_synthesised_{k}"]) for k in ("vertical", "horizontal"))


def test_synthesised_bias_by_the_truths_sunlight(tmp_path):
    """The fill's level: a view whose synthesised left half is brighter than the truth and
    whose right half is exact has that difference as its sunlit bias (the left half sunlit)
    and none as its shadowed one; the whole is their pixel-weighted mean."""
    from mvframe_inpaint_planes.bench import _by_layer

    h, w = 8, 12
    truth = np.full((h, w, 3), 0.05, np.float32)
    image = truth.copy()
    image[:, : w // 2] = 0.2
    removed = np.zeros((h, w), bool)
    removed[2:6] = True  # 48 pixels, all synthesised
    sunlit = np.zeros((h, w), bool)
    sunlit[:, : w // 2] = True
    imageio.write_mask(tmp_path / "v.png", sunlit)

    class View:
        mask_paths = {"inpainted_synthesised": None}

        def mask(self, name):
            return removed

    class Out:
        def view(self, k):
            return View()

    r = _by_layer(Out(), ["v"], {"v": removed}, {"v": image}, {"v": truth},
                  {"v": tmp_path / "v.png"})
    step = float(imageio.tonemap(np.float32(0.2)) - imageio.tonemap(np.float32(0.05)))
    assert r["synthesised_share"] == 1.0 and r["synthesised_sunlit_share"] == 0.5
    assert r["synthesised_bias_sunlit"] == pytest.approx(step, abs=1e-6)
    assert r["synthesised_bias_shadowed"] == pytest.approx(0.0, abs=1e-9)
    assert r["synthesised_bias"] == pytest.approx(step / 2, abs=1e-6)
    without = _by_layer(Out(), ["v"], {"v": removed}, {"v": image}, {"v": truth})
    assert without["synthesised_bias"] == pytest.approx(step / 2, abs=1e-6)
    assert "synthesised_bias_sunlit" not in without
    assert "psnr_synthesised_vertical" not in without
    # split by the truth's surfaces: the left half a wall, the right half ground, and the
    # top row no surface at all (NaN: neither)
    upness = np.where(np.arange(w) < w // 2, 0.0, 1.0)[None].repeat(h, 0)
    upness[2] = np.nan
    by = _by_layer(Out(), ["v"], {"v": removed}, {"v": image}, {"v": truth},
                   upness=lambda k: upness)
    assert by["synthesised_vertical_share"] == pytest.approx(18 / 48)
    assert by["psnr_synthesised_vertical"] == pytest.approx(-10 * np.log10(step ** 2), abs=1e-4)
    assert by["psnr_synthesised_horizontal"] == np.inf  # the ground's fill is exact


def test_multi_view_methods_are_consistent(bench, unedited):
    """Consistency is the mean colour difference between the removed pixels of a view and
    those they reproject onto through the true geometry: the objects left in place are far
    from it, a fill through shared planes or other views much nearer than per-view
    PatchMatch."""
    res = bench["results"]
    assert unedited["consistency"] > 0.1
    assert res["planes"]["consistency"] < unedited["consistency"] / 3
    assert res["reprojection_only"]["consistency"] < unedited["consistency"] / 3
    assert res["planes"]["consistency"] < res["patchmatch_per_view"]["consistency"]


def test_methods_option(street, tmp_path):
    out = tmp_path / "b.json"
    p = run_cli("-q", "bench", "inpaint", "--scene", street, "--proxy", "true", "--methods",
                "telea", "--json", out)
    assert p.returncode == 0, p.stderr
    assert set(json.loads(out.read_text())["results"]) == {"telea"}
    p = run_cli("-q", "bench", "inpaint", "--scene", street, "--proxy", "true", "--methods",
                "telea,nope", "--json", tmp_path / "c.json")
    assert p.returncode == 2 and "nope" in p.stderr and "Traceback" not in p.stderr
    assert not (tmp_path / "c.json").exists()


def test_bad_scenes(street, box_room_dir, tmp_path):
    # a scene without a proxy, asked to use its own
    p = run_cli("-q", "bench", "inpaint", "--scene", street, "--json", tmp_path / "a.json")
    assert p.returncode == 2 and "mvframe reconstruct" in p.stderr
    assert not (tmp_path / "a.json").exists()
    # a scene without the object-free truth
    p = run_cli("-q", "bench", "inpaint", "--scene", box_room_dir, "--json", tmp_path / "b.json")
    assert p.returncode == 2 and "composite_noobj" in p.stderr and "Traceback" not in p.stderr
    assert not (tmp_path / "b.json").exists()
    # no mask layer of that name
    p = run_cli("-q", "bench", "inpaint", "--scene", street, "--proxy", "true", "--layer", "nope",
                "--json", tmp_path / "c.json")
    assert p.returncode == 2 and "'nope'" in p.stderr
    assert not (tmp_path / "c.json").exists()


@pytest.fixture(scope="module")
def box_room_dir(tmp_path_factory):
    from inpaint_fixture import make_box_room

    out = tmp_path_factory.mktemp("bench-room") / "room"
    make_box_room(out, views=3, width=64, height=48)
    return out


def test_seeds_option_reports_the_mean_of_the_runs(street, tmp_path):
    """--seeds N runs ours with the run's seed and the next ones: each run's figures are in
    ``planes_per_seed``, the entry is their mean, with the lowest and highest PSNR."""
    out = tmp_path / "s.json"
    p = run_cli("-q", "--threads", "2", "--seed", "3", "bench", "inpaint", "--scene", street,
                "--proxy", "true", "--methods", "planes,telea", "--seeds", "2", "--json", out)
    assert p.returncode == 0, p.stderr
    doc = json.loads(out.read_text())
    runs = doc["planes_per_seed"]
    assert [r["seed"] for r in runs] == [3, 4]
    ours = doc["results"]["planes"]
    for key in ("psnr", "ssim", "l1", "consistency", "seconds_per_view"):
        assert ours[key] == pytest.approx(np.mean([r[key] for r in runs]))
    assert ours["psnr_min"] == min(r["psnr"] for r in runs)
    assert ours["psnr_max"] == max(r["psnr"] for r in runs)
    assert ours["peak_memory_mb"] == max(r["peak_memory_mb"] for r in runs)
    assert "psnr_min" not in doc["results"]["telea"]
