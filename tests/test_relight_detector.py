"""The shadow detector of `--source-sun auto` (detector.py), its trainer `mvframe train
sun_shadows` and the estimate's detector cue, on tiny constructed data."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from relight_fixture import fake_cache

from mvframe import Camera, InputError, RunContext, View
from mvframe_sun_relight import data as D
from mvframe_sun_relight import detector as DET
from mvframe_sun_relight import estimate as E
from mvframe_sun_relight import network as N
from mvframe_sun_relight import train as T
from mvframe_sun_relight import training as TR


@pytest.fixture(autouse=True)
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def test_samples_hold_only_the_keys_asked_for(tmp_path):
    sc = fake_cache(tmp_path, sun_in_shadow=True)
    full = D.TrainingData([sc], crop=24)
    few = D.TrainingData([sc], crop=24, keys=("image", "gt_src"))
    a, b = full.sample(np.random.default_rng(4)), few.sample(np.random.default_rng(4))
    assert set(a) == set(D.SAMPLE_KEYS) and set(b) == {"image", "gt_src"}
    # the same draws: the same crop, sun and augmentation
    np.testing.assert_array_equal(a["image"], b["image"])
    np.testing.assert_array_equal(a["gt_src"], b["gt_src"])
    assert few.batch(np.random.default_rng(0), 3)["image"].shape == (3, 3, 24, 24)
    with pytest.raises(ValueError, match="unknown sample keys"):
        D.TrainingData([sc], keys=("image", "depth"))


def _params(out: Path, **kw) -> T.ShadowDetectorParams:
    base = {"data": ["unused"], "out": str(out), "crop": 24, "batch": 4, "seed": 1,
            "log_every": 10, "channels": 4, "blocks": 1, "minutes": 5, "lr": 3e-3}
    return T.ShadowDetectorParams(**{**base, **kw})


def test_detector_training_lowers_the_loss_and_resumes(tmp_path, monkeypatch):
    sc = fake_cache(tmp_path, sun_in_shadow=True)

    def prepare(self, params, cfg, cache_root, ctx):
        return D.TrainingData([sc], crop=params.crop, rgb_shadows=False,
                              keys=("image", "gt_src"))

    monkeypatch.setattr(T.ShadowDetectorTrainer, "prepare_data", prepare)
    tr = T.ShadowDetectorTrainer()
    ctx = RunContext.create(executor="serial", threads=1, quiet=True, cache_dir=tmp_path / "c")
    out = tmp_path / "det.safetensors"
    res = tr.train(_params(out, max_steps=150, resume=False), ctx)
    log = [json.loads(x)["bce"] for x in TR.log_path(out).read_text().splitlines()]
    assert res["steps"] == 150 and res["trainer"] == "sun_shadows"
    assert log[-1] < 0.6 * log[0], log
    model, meta = DET.load_detector(out)
    assert meta["steps"] == 150 and meta["data_seeds"] == [7]
    # resumes from its checkpoint; the relighting trainer refuses that checkpoint
    res2 = tr.train(_params(out, max_steps=160), ctx)
    assert res2["resumed_from"] == 150 and res2["steps"] == 160
    monkeypatch.setattr(T.SunRelightTrainer, "prepare_data",
                        lambda self, params, cfg, cache_root, c: D.TrainingData([sc], crop=24))
    with pytest.raises(InputError, match="--no-resume"):
        T.SunRelightTrainer().train(T.SunRelightParams(
            data=["unused"], out=str(out), relight_channels=4, relight_blocks=1,
            refine_channels=2, refine_blocks=1, max_steps=1), ctx)


def test_detector_weights_round_trip(tmp_path):
    torch.manual_seed(0)
    model = DET.ShadowDetector(DET.DetectorConfig(channels=4, blocks=1))
    path = tmp_path / "d.safetensors"
    DET.save_detector(model, path, {"note": "test"})
    loaded, meta = DET.load_detector(path)
    assert meta == {"note": "test"}
    img = np.random.default_rng(0).random((30, 40, 3)).astype(np.float32)
    a, b = DET.lit_probability(loaded, img), DET.lit_probability(loaded, img)
    assert a.shape == (30, 40) and np.array_equal(a, b) and 0 <= a.min() <= a.max() <= 1
    # a photo wider than the working width is detected at that width
    big = np.zeros((384, 512, 3), np.float32)
    assert DET.lit_probability(loaded, big).shape == (192, 256)
    # damaged, missing, or the relighting net's file: one clear error naming it
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(path.read_bytes()[:100])
    for p in (bad, tmp_path / "missing.safetensors"):
        with pytest.raises(InputError, match=p.name):
            DET.load_detector(p)
    relight = tmp_path / "r.safetensors"
    N.save_weights(N.SunRelightNet(N.NetConfig(illum_channels=13, relight_channels=4,
                                               relight_blocks=1, refine_channels=2,
                                               refine_blocks=1)), relight)
    with pytest.raises(InputError, match="not a shadow detector"):
        DET.load_detector(relight)


def test_the_cue_is_the_detectors_block_averaged_probability(tmp_path, monkeypatch):
    """With a detector, the estimate correlates the candidate suns' shadows with the
    detector's lit probability, block-averaged like the luminance it replaces."""
    h, w = 24, 32
    img = np.full((h, w, 3), 0.5, np.float32)
    view = View(id="v0", camera=Camera(id="v0", width=w, height=h, fx=30.0, fy=30.0,
                                       cx=w / 2, cy=h / 2), image_path=tmp_path / "x.png")
    monkeypatch.setattr(View, "image", lambda self: img)
    prob = np.zeros((h, w), np.float32)
    prob[:, : w // 2] = 1.0
    prob[0, 0] = 0.0
    monkeypatch.setattr(DET, "lit_probability", lambda model, image: prob)
    valid = np.ones((h // 4, w // 4), bool)
    cue = E._cue(view, h // 4, w // 4, 4, valid, detector=object())
    expect = prob.reshape(h // 4, 4, w // 4, 4).mean(axis=(1, 3))
    np.testing.assert_allclose(cue, expect)
    assert cue[0, 0] == pytest.approx(15 / 16) and cue[0, -1] == 0.0
    lum = E._cue(view, h // 4, w // 4, 4, valid, detector=None)
    assert np.allclose(lum, math.log(0.5), atol=0.05)  # log luminance of a grey 0.5


def test_shipped_detector_loads():
    model, meta = DET.load_detector(DET.SHIPPED_DETECTOR)
    assert meta["trainer"] == "sun_shadows" and meta["steps"] > 0 and "command" in meta
    assert all(s < 900 for s in meta["data_seeds"])  # never the held-out scenes
