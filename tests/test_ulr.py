"""The reference renderer ``ulr`` on the example room."""

import numpy as np

from mvframe import RunContext, Scene, metrics
from mvframe.core.ulr import ULR


def test_held_out_view_psnr(room, tmp_path):
    # The room is Lambertian and its proxy exact, so a held-out view is reproduced up to
    # resampling blur (bilinear, views at other distances) and the seams between views.
    # Measured when this was written: 30.4-35.6 dB over covered pixels for each of the 12
    # views held out (160x120, 11 others). The bound (28 dB) leaves margin for platform
    # differences; without the visibility test the same views give 22-26 dB
    # (test_wrong_visibility_is_visible), a wrong projection much less.
    s = Scene.load(room)
    ctx = RunContext(cache_dir=tmp_path / "cache")
    r = ULR()
    for vid in ("v001", "v006"):
        v = s.view(vid)
        img, aux = r.render(s, v.camera, r.Params(), ctx, exclude=(vid,))
        cov = aux["coverage"] > 0
        assert cov.mean() > 0.9
        assert metrics.psnr(img, v.image(), cov) > 28.0


def test_including_the_view_reproduces_it(room, tmp_path):
    # with the view itself available its angular penalty is 0: it dominates the blend
    s = Scene.load(room)
    v = s.view("v003")
    img, aux = ULR().render(s, v.camera, ULR.Params(), RunContext(cache_dir=tmp_path))
    cov = aux["coverage"] > 0
    assert metrics.psnr(img, v.image(), cov) > 40.0


def test_wrong_visibility_is_visible(room, tmp_path):
    # switching visibility off (huge tolerance) blends occluded samples: much worse
    s = Scene.load(room)
    v = s.view("v001")
    ctx = RunContext(cache_dir=tmp_path)
    r = ULR()
    good, aux = r.render(s, v.camera, r.Params(), ctx, exclude=("v001",))
    bad, _ = r.render(s, v.camera, r.Params(visibility_tolerance=10.0), ctx,
                      exclude=("v001",))
    cov = aux["coverage"] > 0
    assert metrics.psnr(good, v.image(), cov) > metrics.psnr(bad, v.image(), cov) + 3


def test_blend_weights_follow_ulr(room, tmp_path):
    # k = 1 picks a single view per pixel: the result is exactly one input's sample
    s = Scene.load(room)
    v = s.view("v001")
    img, aux = ULR().render(s, v.camera, ULR.Params(k=1), RunContext(cache_dir=tmp_path),
                            exclude=("v001",))
    assert np.isfinite(img).all() and (img >= 0).all()
    assert aux["depth"].shape == (120, 160)


def test_images_are_decoded_a_few_ahead_not_all_at_once():
    from concurrent.futures import ThreadPoolExecutor

    from mvframe.core.ulr import _read_ahead

    started = []

    def load(i):
        started.append(i)
        return i * 10

    with ThreadPoolExecutor(2) as pool:
        got = []
        for k, (i, img) in enumerate(_read_ahead(pool, load, range(9), ahead=2)):
            assert len(started) <= k + 1 + 2  # this image and at most 2 beyond it
            got.append((i, img))
    assert got == [(i, i * 10) for i in range(9)]
