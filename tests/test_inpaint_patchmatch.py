"""Tests of the PatchMatch inpainting engine (thesis 3.4.3) and its line-aware initialisation."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from mvframe_inpaint_planes import lines as L
from mvframe_inpaint_planes.patchmatch import (
    auto_lambda_occ,
    inpaint,
    inpaint_detailed,
    texture_features,
)

COL_A = np.array([0.8, 0.3, 0.2], np.float32)
COL_B = np.array([0.2, 0.4, 0.8], np.float32)


def square_hole(h: int, w: int, size: int) -> np.ndarray:
    hole = np.zeros((h, w), bool)
    y0, x0 = (h - size) // 2, (w - size) // 2
    hole[y0:y0 + size, x0:x0 + size] = True
    return hole


def stripes(h: int, w: int, period: int) -> np.ndarray:
    """Vertical sinusoidal stripes, grey level varying, (h, w, 3) float32."""
    x = np.arange(w, dtype=np.float32)[None, :].repeat(h, 0)
    v = 0.5 + 0.4 * np.sin(2 * np.pi * x / period)
    return np.stack([v, 0.3 + 0.5 * v, 0.9 - 0.6 * v], -1).astype(np.float32)


def checkerboard(h: int, w: int, period: int, noise: float, seed: int = 1) -> np.ndarray:
    y, x = np.mgrid[0:h, 0:w]
    c = ((x // (period // 2) + y // (period // 2)) % 2).astype(np.float32)
    img = np.stack([0.25 + 0.5 * c, 0.3 + 0.4 * c, 0.75 - 0.5 * c], -1)
    img += np.random.default_rng(seed).normal(0, noise, img.shape)
    return np.clip(img, 0, 1).astype(np.float32)


def telea(img: np.ndarray, hole: np.ndarray) -> np.ndarray:
    u8 = (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)
    return cv2.inpaint(u8, hole.astype(np.uint8), 3, cv2.INPAINT_TELEA).astype(np.float32) / 255


def edge_image(h: int, slope: float, noise: float = 0.02, seed: int = 0,
               colours: tuple[np.ndarray, np.ndarray] = (COL_A, COL_B)
               ) -> tuple[np.ndarray, np.ndarray]:
    """Two flat colours (below, above) separated by the straight line y - h/2 = slope
    (x - h/2), with Gaussian noise of standard deviation ``noise``."""
    y, x = np.mgrid[0:h, 0:h].astype(np.float32)
    below = (y - h / 2) - slope * (x - h / 2) > 0
    img = np.where(below[..., None], colours[0], colours[1])
    img = img + np.random.default_rng(seed).normal(0, noise, img.shape)
    return np.clip(img, 0, 1).astype(np.float32), below


# ----------------------------------------------------------------------------- periodic texture


def test_stripes_period_kept_and_sources_unchanged():
    img = stripes(80, 80, period=10)
    hole = square_hole(80, 80, 30)  # three periods wide
    out = inpaint(img, hole, seed=0)
    assert out.dtype == np.float32 and out.shape == img.shape
    assert np.array_equal(out[~hole], img[~hole])  # exactly unchanged
    err = np.abs(out - img)[hole].mean()
    assert err < np.abs(telea(img, hole) - img)[hole].mean() / 3
    # FFT along x of the filled block: the peak is at 3 cycles per 30 px (period 10)
    block = out[25:55, 25:55].mean(axis=2)
    spec = np.abs(np.fft.rfft(block - block.mean(axis=1, keepdims=True), axis=1)).mean(axis=0)
    assert int(np.argmax(spec)) == 3


def test_noisy_checkerboard_beats_telea():
    img = checkerboard(96, 96, period=10, noise=0.03)
    hole = square_hole(96, 96, 30)
    out = inpaint(img, hole, seed=0)
    err = np.abs(out - img)[hole].mean()
    ref = np.abs(telea(img, hole) - img)[hole].mean()
    assert err < ref / 3
    assert err < 0.05  # about the noise level: the squares are in phase
    assert np.array_equal(out[~hole], img[~hole])


def test_deterministic_for_a_seed():
    img = checkerboard(64, 64, period=8, noise=0.05)
    hole = square_hole(64, 64, 20)
    a = inpaint(img, hole, seed=3)
    b = inpaint(img, hole, seed=3)
    assert np.array_equal(a, b)


def test_ignored_pixels_are_neither_sources_nor_changed():
    img = checkerboard(64, 64, period=8, noise=0.0)
    hole = square_hole(64, 64, 16)
    source = ~hole
    source[:, :16] = False  # outside the extent: pure red, must never be copied
    img[:, :16] = (1.0, 0.0, 0.0)
    out = inpaint(img, hole, source=source, seed=0)
    assert np.array_equal(out[~hole], img[~hole])
    red = (out[..., 0] > 0.9) & (out[..., 1] < 0.1)
    assert not red[hole].any()


def test_init_single_level_keeps_a_good_guess():
    img = checkerboard(48, 48, period=8, noise=0.0)
    hole = square_hole(48, 48, 16)
    guess = np.clip(img + np.random.default_rng(0).normal(0, 0.05, img.shape), 0, 1)
    res = inpaint_detailed(img, hole, init=guess.astype(np.float32), seed=0)
    assert res.levels == 1
    assert np.abs(res.image - img)[hole].mean() < 0.02


def test_empty_hole_returns_copy():
    img = checkerboard(32, 32, period=8, noise=0.0)
    out = inpaint(img, np.zeros((32, 32), bool))
    assert np.array_equal(out, img) and out is not img


# ----------------------------------------------------------------------------- structure


def test_line_init_keeps_slanted_edge_straight():
    slope = 0.35
    img, below = edge_image(64, slope)
    hole = square_hole(64, 64, 32)
    wrong = {True: [], False: []}
    for seed in range(3):
        for li in (True, False):
            out = inpaint(img, hole, seed=seed, line_init=li)
            lab = ((out - COL_A) ** 2).sum(-1) < ((out - COL_B) ** 2).sum(-1)
            wrong[li].append(float((lab != below)[hole].mean()))
            if li:
                # per hole column, the edge row (from the count of "below" pixels) lies on
                # the true line within 1.5 px
                cols = np.arange(16, 48)
                n_below = lab[16:48, 16:48].sum(axis=0)
                row = 48 - n_below - 0.5
                true_row = 32 + slope * (cols - 32)
                assert np.abs(row - true_row).max() <= 1.5
    assert np.mean(wrong[True]) < 0.03
    assert np.mean(wrong[True]) <= np.mean(wrong[False]) + 0.005


def test_detect_lines_finds_edge_not_hole_border():
    img, _ = edge_image(96, 0.35, noise=0.0)
    hole = square_hole(96, 96, 32)
    img[hole] = 0.0  # arbitrary content must not create lines at the hole border
    seg = L.detect_lines(img, ~hole)
    assert len(seg) >= 2
    ang = np.degrees(np.arctan2(seg[:, 3] - seg[:, 1], seg[:, 2] - seg[:, 0])) % 180
    assert np.all(np.abs(ang - np.degrees(np.arctan(0.35))) < 3)
    flat = np.full((64, 64, 3), 0.5, np.float32)
    assert len(L.detect_lines(flat, ~square_hole(64, 64, 20))) == 0


def test_detect_lines_smooths_away_noise():
    """Canny's Gaussian smoothing: on a render-like noisy image (Gaussian noise of 0.06,
    about a 4-spp render's) the unsmoothed detector returns well over 50 segments, nearly
    all noise; with the default smoothing only segments of the one real edge remain."""
    h, slope = 128, 0.35
    colours = (np.float32([0.6, 0.5, 0.4]), np.float32([0.2, 0.25, 0.3]))
    hole = square_hole(h, h, 40)
    for seed in range(3):
        img, _ = edge_image(h, slope, 0.06, seed, colours)
        assert len(L.detect_lines(img, ~hole, sigma=0.0)) > 50
        seg = L.detect_lines(img, ~hole)
        ang = np.degrees(np.arctan2(seg[:, 3] - seg[:, 1], seg[:, 2] - seg[:, 0])) % 180
        assert 1 <= len(seg) <= 6
        assert np.all(np.abs(ang - np.degrees(np.arctan(slope))) < 3)
    one = L.detect_lines(img[..., :1], ~hole)  # a single-channel image smooths alike
    assert len(one) >= 1 and one.shape[1] == 4


def test_count_crossings_matches_brute_force():
    rng = np.random.default_rng(0)
    a = rng.uniform(0, 20, (7, 2))
    b = rng.uniform(0, 20, (9, 2))
    seg = rng.uniform(0, 20, (5, 4))
    got = L.count_crossings(a, b, seg)

    def cross(o, p, q):
        return (p[0] - o[0]) * (q[1] - o[1]) - (p[1] - o[1]) * (q[0] - o[0])

    for i in range(7):
        for j in range(9):
            p, q = a[i][::-1], b[j][::-1]  # (y, x) -> (x, y)
            n = 0
            for c in seg:
                c0, c1 = c[:2], c[2:]
                if cross(p, q, c0) * cross(p, q, c1) < 0 and cross(c0, c1, p) * cross(
                        c0, c1, q) < 0:
                    n += 1
            assert got[i, j] == n


def test_sampling_density_respects_lines():
    # a horizontal line y = 10 across a 40 x 20 level; targets above it
    seg = np.array([[0.0, 10.0, 39.0, 10.0]], np.float32)
    yy, xx = np.mgrid[0:20, 0:40]
    sources = np.stack([yy.ravel(), xx.ravel()], 1)
    targets = np.array([[5, 20]] * 400)
    rng = np.random.default_rng(0)
    pick = L.sample_sources(targets, sources, seg, 40, 20, rng)
    assert (sources[pick, 0] > 10).mean() < 0.01
    pick = L.sample_sources(targets, sources, None, 40, 20, rng, uniform=True)
    assert 0.3 < (sources[pick, 0] > 10).mean() < 0.6
    # eq. 3.12 with N_L = 1: sigma_l = 0.05, one crossing costs 0.5 / 0.05^2 in log
    lg = L.log_density(np.array([[5, 20]]), np.array([[5, 20], [15, 20]]), seg, 40, 20)
    expect = -0.5 * 100 / 30.0 ** 2 - 0.5 * (1 / 0.05) ** 2
    assert lg[0, 0] == 0.0 and lg[0, 1] == pytest.approx(expect)


# ----------------------------------------------------------------------------- terms of eq. 3.13


def test_auto_lambda_occ_is_eq_3_14():
    feats = np.zeros((4, 5, 2), np.float32)
    feats[..., 0] = 3.0
    feats[..., 1] = 4.0  # ||Tf|| = 5 on sources
    source = np.ones((4, 5), bool)
    source[0, 0] = False
    feats[0, 0] = (100.0, 100.0)  # not a source: ignored
    feats[1, 1] = (0.0, 0.0)  # a source of norm 0
    mean = (5.0 * 18 + 0.0) / 19
    assert auto_lambda_occ(feats, source) == pytest.approx(0.01 * mean ** 2)
    # and inpaint uses it by default on the features of the sources
    img = checkerboard(48, 48, period=8, noise=0.02)
    hole = square_hole(48, 48, 12)
    res = inpaint_detailed(img, hole, seed=0)
    window = max(3, 2 ** (res.levels - 1))
    want = auto_lambda_occ(texture_features(img, ~hole, window), ~hole)
    assert res.lambda_occ == pytest.approx(want) and want > 0
    assert inpaint_detailed(img, hole, lambda_occ=0.5).lambda_occ == 0.5


def test_texture_features_of_a_ramp():
    x = np.arange(10, dtype=np.float32)
    img = np.repeat((0.05 * x)[None, :, None], 6, 0).repeat(3, 2)
    f = texture_features(img, np.ones((6, 10), bool), window=3)
    assert f[3, 5, 0] == pytest.approx(0.05) and f[3, 5, 1] == pytest.approx(0.0)


def test_resolution_term_avoids_low_resolution_sources():
    # the same texture on both halves; the right half was sampled with 8x smaller kernels
    tile = np.random.default_rng(0).uniform(0.2, 0.8, (16, 16, 3)).astype(np.float32)
    img = np.tile(tile, (4, 6, 1))  # 64 x 96
    h, w = img.shape[:2]
    hole = np.zeros((h, w), bool)
    hole[20:44, 36:60] = True
    a_s = np.where(np.arange(w)[None, :] < w // 2, 1.0, 8.0) * np.ones((h, 1))
    a_t = np.ones((h, w))
    free = inpaint_detailed(img, hole, seed=0)
    res = inpaint_detailed(img, hole, seed=0, source_resolution=a_s.astype(np.float32),
                           target_resolution=a_t.astype(np.float32))
    left = lambda r: (r.nnf[hole][:, 1] < w // 2 - 3).mean()  # noqa: E731
    assert left(res) > 0.95
    assert left(free) < 0.8  # without the term both halves are used
    assert np.abs(res.image - img)[hole].mean() < 0.01


# ----------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"image": np.zeros((8, 8), np.float32)}, "shape"),
        ({"image": np.zeros((16, 16, 3), np.uint8)}, "float"),
        ({"hole": np.zeros((16, 16), np.uint8)}, "bool"),
        ({"hole": np.zeros((8, 16), bool)}, "shape"),
        ({"source": np.ones((16, 16), bool)}, "overlap"),
        ({"init": np.zeros((16, 16), np.float32)}, "shape"),
        ({"source_resolution": np.ones((16, 16), np.float32)}, "both"),
        ({"patch_size": 4}, "odd"),
        ({"levels": 0}, "levels"),
        ({"em_iterations": 0}, "em_iterations"),
        ({"lambda_res": -1.0}, "lambda_res"),
        ({"lambda_occ": float("nan")}, "lambda_occ"),
    ],
)
def test_validation(kwargs, message):
    img = np.full((16, 16, 3), 0.5, np.float32)
    hole = square_hole(16, 16, 4)
    args = {"image": img, "hole": hole, **kwargs}
    with pytest.raises(ValueError, match=message):
        inpaint(args.pop("image"), args.pop("hole"), **args)


def test_validation_nan_and_no_source_patch():
    img = np.full((16, 16, 3), 0.5, np.float32)
    hole = square_hole(16, 16, 4)
    bad = img.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        inpaint(bad, hole)
    with pytest.raises(ValueError, match="patch"):
        inpaint(img, square_hole(16, 16, 12))
    img, hole = checkerboard(32, 32, period=8, noise=0.0), square_hole(32, 32, 8)
    init = np.full_like(img, np.nan)  # only read in the hole
    init[hole] = 0.5
    assert np.isfinite(inpaint(img, hole, init=init)).all()
    init[hole] = np.nan
    with pytest.raises(ValueError, match="init"):
        inpaint(img, hole, init=init)


def test_same_result_with_parallel_sweeps(monkeypatch):
    import mvframe_inpaint_planes.patchmatch as pm

    img = checkerboard(48, 48, period=8, noise=0.05)
    hole = square_hole(48, 48, 16)
    serial = pm.inpaint(img, hole, seed=2)
    monkeypatch.setattr(pm, "_TARGETS_PER_THREAD", 50)  # red-black sweeps on all threads
    assert np.array_equal(pm.inpaint(img, hole, seed=2), serial)
