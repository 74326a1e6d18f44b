"""sun_relight networks, losses, A.1 data pipeline and trainer, on tiny constructed data."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from relight_fixture import fake_cache

from mvframe import Camera, InputError, RunContext, Scene, View
from mvframe_sun_relight import data as D
from mvframe_sun_relight import losses as L
from mvframe_sun_relight import network as N
from mvframe_sun_relight import train as T
from mvframe_sun_relight import training as TR

C_ILL = 13


@pytest.fixture(autouse=True)
def _one_thread():
    """One torch thread: on a shared 2-core machine two OpenMP threads of these tiny
    convolutions spin against each other (20x slower)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


TINY = {"relight_channels": 6, "relight_blocks": 1, "refine_channels": 4, "refine_blocks": 1}


def _inputs(n=2, h=36, w=44, seed=0):
    """Smooth random images and blocky masks (learnable by a tiny net)."""
    g = torch.Generator().manual_seed(seed)

    def r(c, cells=6, mode="bilinear"):
        lo = torch.rand(n, c, cells, cells, generator=g)
        return torch.nn.functional.interpolate(lo, size=(h, w), mode=mode)

    m_src = (r(1, 4, "nearest") > 0.4).float()
    m_tgt = (r(1, 4, "nearest") > 0.4).float()
    return {"image": r(3), "illumination": r(C_ILL) * 2 - 1, "shadow_src": m_src,
            "shadow_tgt": m_tgt, "rgb_shadow_src": r(5), "rgb_shadow_tgt": r(5)}


def _net(ablation="none", seed=0, **sizes):
    torch.manual_seed(seed)
    cfg = N.NetConfig.for_ablation(ablation, C_ILL, tuple(f"c{i}" for i in range(C_ILL)),
                                   **{**TINY, **sizes})
    return N.SunRelightNet(cfg)


def _call(model, x, **kw):
    return model(x["image"], x["illumination"], x["shadow_src"], x["shadow_tgt"],
                 x["rgb_shadow_src"], x["rgb_shadow_tgt"], **kw)


# -- network --------------------------------------------------------------------------------
@pytest.mark.parametrize("ablation", ["none", "no_refinement", "grey_shadows", "no_buffers",
                                      "no_augmentation"])
def test_forward_shapes_each_ablation(ablation):
    model = _net(ablation)
    x = _inputs(n=2, h=36, w=44)  # not a multiple of 4: padded inside, cropped back
    if ablation == "no_buffers":
        x["illumination"] = None
    if ablation in ("grey_shadows", "no_refinement"):
        x["rgb_shadow_src"] = x["rgb_shadow_tgt"] = None
    out = _call(model, x)
    assert out["relit"].shape == out["cloudy"].shape == out["output"].shape == (2, 3, 36, 44)
    assert out["refined_src"].shape == out["refined_tgt"].shape == (2, 1, 36, 44)
    cfg = model.config
    assert hasattr(model, "refine_src") != cfg.no_refinement
    if cfg.no_refinement:  # the proxy masks go straight to the relighting net
        assert torch.equal(out["refined_src"], x["shadow_src"])
    assert model.relight.stem.in_channels == 3 + 2 + (0 if cfg.no_buffers else C_ILL)
    if not cfg.no_refinement:
        assert model.refine_src.stem.in_channels == 4 + (0 if cfg.grey_shadows else 5)
    # the full model needs what the ablations drop
    if ablation == "none":
        with pytest.raises(ValueError):
            _call(model, {**x, "illumination": None})


def test_init_he_and_zero_biases():
    model = _net(relight_channels=16, relight_blocks=2)
    for name, m in model.named_modules():
        if isinstance(m, torch.nn.Conv2d):
            assert torch.count_nonzero(m.bias) == 0, name
    w = model.relight.down2.weight  # an unscaled layer: std = sqrt(2 / fan_in)
    fan_in = w.shape[1] * w.shape[2] * w.shape[3]
    assert abs(float(w.detach().std()) / np.sqrt(2.0 / fan_in) - 1) < 0.1


def test_no_output_activation():
    model = _net()
    x = _inputs()
    with torch.no_grad():
        model.relight.head.bias.copy_(torch.tensor([2.0, 2.0, 2.0, -3.0, -3.0, -3.0]))
        model.refine_src.head.bias.fill_(1.5)
        out = _call(model, x)
    assert float(out["relit"].min()) > 1.0  # no sigmoid / tanh / clamp
    assert float(out["cloudy"].max()) < 0.0
    assert float(out["refined_src"].min()) > 1.0


def test_gain_head_output_is_gain_times_input_plus_offset(tmp_path):
    model = _net(gain_head=True)
    assert model.relight.head.out_channels == 12
    x = _inputs()
    with torch.no_grad():
        model.relight.head.weight.zero_()
        model.relight.head.bias.copy_(torch.tensor(
            [np.log(0.5)] * 3 + [0.1] * 3 + [np.log(2.0)] * 3 + [0.0] * 3))
        out = _call(model, x)
    assert torch.allclose(out["relit"], 0.5 * x["image"] + 0.1, atol=1e-6)
    assert torch.allclose(out["cloudy"], 2.0 * x["image"], atol=1e-6)
    # the flag travels in the weights file; a config without it is the offset head
    path = tmp_path / "w.safetensors"
    N.save_weights(model, path)
    assert N.load_weights(path)[0].config.gain_head
    d = _net().config.to_dict()
    del d["gain_head"]
    assert not N.NetConfig.from_dict(d).gain_head


def test_cloudiness_blend_and_blur():
    model = _net()
    x = _inputs()
    with torch.no_grad():
        o0 = _call(model, x, cloudiness=0.0)
        o1 = _call(model, x, cloudiness=1.0)
        oh = _call(model, x, cloudiness=0.5)
    assert torch.equal(o0["output"], o0["relit"])
    assert torch.allclose(o1["output"], o1["cloudy"])
    assert torch.allclose(oh["output"], 0.5 * oh["relit"] + 0.5 * oh["cloudy"], atol=1e-6)
    # the blur happens between refinement and relighting: relit changes, masks do not
    assert torch.equal(o1["refined_tgt"], o0["refined_tgt"])
    assert not torch.allclose(o1["relit"], o0["relit"])
    m = torch.zeros(1, 1, 21, 21)
    m[..., 10, 10] = 1.0
    b = N.gaussian_blur(m, 2.0)
    assert abs(float(b.sum()) - 1) < 1e-5 and float(b.max()) < 0.1


def test_save_load_roundtrip(tmp_path):
    model = _net("grey_shadows", relight_channels=8)
    path = tmp_path / "w.safetensors"
    N.save_weights(model, path, {"command": "test", "steps": 3})
    assert path.read_bytes()[:8] != b"PK\x03\x04"  # not a torch zip/pickle
    m2, meta = N.load_weights(path)
    assert meta == {"command": "test", "steps": 3}
    assert m2.config == model.config and m2.config.grey_shadows
    x = _inputs()
    model.eval()
    with torch.no_grad():
        a, b, c = _call(model, x), _call(m2, x), _call(m2, x)
    for k in a:
        assert torch.equal(a[k], b[k]) and torch.equal(b[k], c[k])


def test_predict_numpy(tmp_path):
    model = _net()
    rng = np.random.default_rng(0)
    h, w = 30, 26
    inp = {"image": rng.random((h, w, 3), dtype=np.float32),
           "shadow_src": (rng.random((h, w)) > 0.5).astype(np.float32),
           "shadow_tgt": (rng.random((h, w)) > 0.5).astype(np.float32),
           "rgb_shadow_src": rng.random((h, w, 5), dtype=np.float32),
           "rgb_shadow_tgt": rng.random((h, w, 5), dtype=np.float32),
           "illumination": rng.random((h, w, C_ILL), dtype=np.float32)}
    a = N.predict(model, inp, cloudiness=0.3)
    b = N.predict(model, inp, cloudiness=0.3)
    assert a["output"].shape == (h, w, 3) and a["refined_tgt"].shape == (h, w)
    assert np.array_equal(a["output"], b["output"]) and a["output"].min() >= 0


def test_missing_and_corrupt_weights(tmp_path):
    missing = tmp_path / "nope.safetensors"
    with pytest.raises(InputError, match="nope.safetensors"):
        N.load_weights(missing)
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"\x00\x01 definitely not safetensors" * 10)
    with pytest.raises(InputError, match="junk.safetensors"):
        N.load_weights(junk)
    good = tmp_path / "good.safetensors"
    N.save_weights(_net(), good)
    cut = tmp_path / "cut.safetensors"
    cut.write_bytes(good.read_bytes()[:-100])
    with pytest.raises(InputError, match="cut.safetensors"):
        N.load_weights(cut)
    from safetensors.torch import save_file

    foreign = tmp_path / "foreign.safetensors"
    save_file({"x": torch.zeros(2)}, str(foreign))
    with pytest.raises(InputError, match="foreign.safetensors"):
        N.load_weights(foreign)


# -- losses ---------------------------------------------------------------------------------
def test_w1_on_constructed_masks():
    gt = torch.tensor([[1.0, 0.0, 0.0, 1.0]]).view(1, 1, 1, 4)
    proxy = torch.tensor([[1.0, 1.0, 0.0, 0.0]]).view(1, 1, 1, 4)
    w1 = L.weight_w1(gt, proxy)
    # pixel 1: truth in shadow, proxy lit -> a caster missing from the proxy -> 1/10;
    # pixel 3 (proxy over-reconstruction) and the agreeing pixels keep weight 1
    assert w1.flatten().tolist() == pytest.approx([1.0, 0.1, 1.0, 1.0])


def test_w2_on_constructed_masks():
    gt = torch.tensor([1.0, 0.0, 1.0, 0.0]).view(1, 1, 1, 4)
    r = torch.tensor([1.0, 1.0, 0.5, 2.0], requires_grad=True).view(1, 1, 1, 4)
    w2 = L.weight_w2(r, gt)
    assert w2.flatten().tolist() == pytest.approx([1.0, 0.1, 0.55, 0.1])
    assert not w2.requires_grad


def test_perceptual_substitute():
    x = torch.rand(1, 3, 24, 24)
    assert float(L.perceptual_map(x, x).abs().max()) < 1e-4
    y = x.clone()
    y[..., 8:16, 8:16] += 0.5
    m = L.perceptual_map(y, x)
    assert m.shape == (1, 1, 24, 24)
    assert float(m[..., 10:14, 10:14].mean()) > float(m[..., :4, :4].mean()) + 0.3


def test_losses_keys_and_refinement_flag():
    model = _net()
    x = _inputs()
    out = _call(model, x)
    batch = {"target": torch.rand(2, 3, 36, 44), "cloudy": torch.rand(2, 3, 36, 44),
             "gt_src": x["shadow_src"], "gt_tgt": x["shadow_tgt"],
             "shadow_tgt": x["shadow_tgt"]}
    ls = {k: v.detach() for k, v in L.relight_losses(out, batch).items()}
    assert set(ls) == {"total", "relight", "cloudy", "src", "tgt"}
    assert float(ls["total"]) == pytest.approx(sum(float(ls[k]) for k in
                                                   ("relight", "cloudy", "src", "tgt")))
    l0 = {k: v.detach() for k, v in L.relight_losses(out, batch, refinement=False).items()}
    assert float(l0["src"]) == 0 and float(l0["tgt"]) == 0


def test_loss_reaches_all_three_subnetworks():
    model = _net()
    x = _inputs()
    batch = {"target": torch.rand(2, 3, 36, 44), "cloudy": torch.rand(2, 3, 36, 44),
             "gt_src": 1 - x["shadow_src"], "gt_tgt": 1 - x["shadow_tgt"],
             "shadow_tgt": x["shadow_tgt"]}
    L.relight_losses(_call(model, x), batch)["total"].backward()
    for sub in (model.refine_src, model.refine_tgt, model.relight):
        g = sum(float(p.grad.abs().sum()) for p in sub.parameters() if p.grad is not None)
        assert g > 0


def test_loss_decreases_short_training():
    torch.manual_seed(0)
    model = _net(relight_channels=8, relight_blocks=1)
    x = _inputs(n=2, h=32, w=32, seed=3)
    # a learnable relighting: darken where the target mask shadows, brighten where the
    # source mask did
    img = x["image"]
    target = img * (0.4 + 0.6 * x["shadow_tgt"]) / (0.4 + 0.6 * x["shadow_src"]) * 0.7
    batch = {"target": target, "cloudy": img * 0.5, "gt_src": x["shadow_src"],
             "gt_tgt": x["shadow_tgt"], "shadow_tgt": x["shadow_tgt"]}
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    hist = []
    for _ in range(50):
        ls = L.relight_losses(_call(model, x), batch)
        opt.zero_grad()
        ls["total"].backward()
        opt.step()
        hist.append(float(ls["total"].detach()))
    assert np.mean(hist[-5:]) < 0.7 * hist[0]


# -- A.1 compositing and augmentation ---------------------------------------------------------
def test_a1_random_variable_ranges():
    rng = np.random.default_rng(0)
    augs = [D.draw_augmentation(rng) for _ in range(3000)]
    sky = np.array([a.sky_scale for a in augs])
    sun = np.array([a.sun_scale for a in augs])
    e = np.array([a.exposure for a in augs])
    wb = np.array([a.white_balance for a in augs])
    g = np.array([a.gamma for a in augs])
    assert 0.5 <= sky.min() < 0.52 and 1.95 < sky.max() <= 2.0
    assert abs(np.log2(sky).mean()) < 0.05  # uniform in log2 around 1
    assert 2 ** -0.1 <= sun.min() and sun.max() <= 2 ** 0.1
    assert np.std(np.log2(sun[:, 0] / sun[:, 1])) > 0.05  # per channel, not shared
    assert 0.25 <= e.min() < 0.27 and 3.8 < e.max() <= 4.0
    assert 2 ** -0.1 <= wb.min() and wb.max() <= 2 ** 0.1
    assert 2.0 <= g.min() < 2.02 and 2.78 < g.max() <= 2.8
    off = D.draw_augmentation(rng, augment=False)
    assert off.exposure == 1.0 and np.all(off.white_balance == 1) and off.gamma == N.INFER_GAMMA
    assert 2 ** -0.1 <= off.sun_scale.min() and 0.5 <= off.sky_scale <= 2  # compositing stays


def test_a1_composite_develop_and_clip():
    aug = D.Augmentation(np.array([1.0, 2.0, 0.5], np.float32), 0.5, 2.0,
                         np.array([1.0, 1.0, 0.5], np.float32), 2.0)
    sun = np.full((2, 2, 3), 0.5, np.float32)
    sky = np.full((2, 2, 3), 0.2, np.float32)
    lin = D.composite(sun, sky, aug)
    assert lin[0, 0].tolist() == pytest.approx([0.6, 1.1, 0.35])
    src = D.develop(lin, aug, 1.0)
    tgt = D.develop(lin, aug, 2.0)
    expect = (np.array([0.6, 1.1, 0.35]) * 2.0 * np.array([1.0, 1.0, 0.5])) ** 0.5
    assert tgt[0, 0].tolist() == pytest.approx(expect.tolist(), rel=1e-5)
    assert src[0, 0].tolist() == pytest.approx(np.minimum(expect, 1).tolist(), rel=1e-5)
    assert src.max() <= 1.0 and tgt.max() > 1.0
    big = D.develop(np.full((1, 1, 3), 100.0, np.float32), aug, 2.0)
    assert np.all(big == 2.0)


def test_training_samples_share_the_random_variables(tmp_path):
    sc = fake_cache(tmp_path)
    td = D.TrainingData([sc], crop=32)
    rng = np.random.default_rng(5)
    for _ in range(20):
        s = td.sample(rng)
        assert s["image"].shape == (32, 32, 3) and s["illumination"].shape == (32, 32, 13)
        assert s["image"].max() <= 1.0 and s["target"].max() <= 2.0
        assert s["rgb_shadow_src"].shape == (32, 32, 5)
        # same compositing and development for the image and the RGB shadow colours
        np.testing.assert_allclose(s["rgb_shadow_src"][..., :3], s["image"], rtol=1e-5)
        assert set(np.unique(s["gt_src"])) <= {0.0, 1.0}
        assert not np.array_equal(s["gt_src"], s["gt_tgt"])  # two different suns
    b = td.batch(rng, 3)
    assert b["image"].shape == (3, 3, 32, 32) and b["gt_tgt"].shape == (3, 1, 32, 32)
    assert b["illumination"].dtype == torch.float32


def test_training_target_exceeds_one_and_source_does_not(tmp_path):
    sc = fake_cache(tmp_path)
    td = D.TrainingData([sc], crop=16)
    rng = np.random.default_rng(0)
    src = [td.sample(rng) for _ in range(60)]
    assert max(float(s["image"].max()) for s in src) == 1.0  # clipped at 1
    assert max(float(s["target"].max()) for s in src) > 1.0  # up to 2
    assert max(float(s["target"].max()) for s in src) <= 2.0
    td0 = D.TrainingData([sc], crop=16, augment=False)
    s = td0.sample(rng)
    # no augmentation: exposure 1, gamma 2.4 -> the cloudy target is (0.2 * 1.5) ** (1/2.4)
    np.testing.assert_allclose(s["cloudy"], 0.3 ** (1 / 2.4), rtol=2e-3)


def test_held_out_scenes_refused(tmp_path):
    cam = Camera(id="v0", width=8, height=8, fx=8.0, fy=8.0, cx=4.0, cy=4.0)
    views = [View(id="v0", camera=cam, image_path=tmp_path / "x.png")]
    held = Scene(views, name="s", metadata={"synth": {"params": {"seed": 901}}})
    with pytest.raises(InputError, match="held out"):
        D.check_trainable(held, tmp_path / "s901")
    named = Scene(views, name="street7", metadata={"synth": {"params": {"seed": 7}}})
    with pytest.raises(InputError, match="held out"):
        D.check_trainable(named, tmp_path / "street7", holdout=("7",))
    dirs = np.array([[1.0, 0, 0], [0.99, 0.141, 0], [-1.0, 0, 0]])
    assert D.spread_suns(dirs, 2) == [0, 2]  # farthest from sun 0 first


# -- trainer --------------------------------------------------------------------------------
def _trainer_with(sc: D.SceneCache, monkeypatch) -> T.SunRelightTrainer:
    def prepare(self, params, cfg, cache_root, ctx):
        rgb = not (cfg.grey_shadows or cfg.no_refinement)
        return D.TrainingData([sc], crop=params.crop, rgb_shadows=rgb,
                              augment=params.ablation != "no_augmentation")

    monkeypatch.setattr(T.SunRelightTrainer, "prepare_data", prepare)
    return T.SunRelightTrainer()


def _params(out: Path, **kw) -> T.SunRelightParams:
    base = {"data": ["unused"], "out": str(out), "crop": 24, "batch": 2, "seed": 3,
            "log_every": 1, "relight_channels": 4, "relight_blocks": 1,
            "refine_channels": 2, "refine_blocks": 1, "minutes": 5}
    return T.SunRelightParams(**{**base, **kw})


def test_trainer_resume_continues_from_saved_step(tmp_path, monkeypatch):
    sc = fake_cache(tmp_path)
    tr = _trainer_with(sc, monkeypatch)
    ctx = RunContext.create(executor="serial", threads=1, quiet=True, cache_dir=tmp_path / "c")
    # uninterrupted: 4 steps
    a = tr.train(_params(tmp_path / "a.safetensors", max_steps=4, resume=False), ctx)
    assert a["steps"] == 4
    # 2 steps, then resume to 4 from the checkpoint
    b_out = tmp_path / "b.safetensors"
    b1 = tr.train(_params(b_out, max_steps=2, resume=False), ctx)
    assert b1["steps"] == 2 and TR.checkpoint_path(b_out).is_file()
    _, dec = TR.load_checkpoint(TR.checkpoint_path(b_out))
    assert dec["info"]["step"] == 2
    b2 = tr.train(_params(b_out, max_steps=4), ctx)
    assert b2["steps"] == 4 and b2["resumed_from"] == 2
    steps = [json.loads(x)["step"] for x in TR.log_path(b_out).read_text().splitlines()]
    assert steps == [1, 2, 3, 4]
    # model, Adam and RNG states all restored: the same weights as the straight run
    ma, meta_a = N.load_weights(tmp_path / "a.safetensors")
    mb, meta_b = N.load_weights(b_out)
    for (k, va), vb in zip(ma.state_dict().items(), mb.state_dict().values(), strict=True):
        assert torch.allclose(va, vb, atol=1e-6), k
    assert meta_b["steps"] == 4 and meta_b["data_seeds"] == [7] and "command" in meta_b
    # a checkpoint of another model is refused
    with pytest.raises(InputError, match="--no-resume"):
        tr.train(_params(b_out, max_steps=6, ablation="no_refinement"), ctx)


def test_trainer_rejects_bad_out(tmp_path, monkeypatch):
    tr = _trainer_with(fake_cache(tmp_path), monkeypatch)
    with pytest.raises(InputError, match="safetensors"):
        tr.train(_params(tmp_path / "w.pt"),
                 RunContext.create(executor="serial", threads=1, quiet=True))
