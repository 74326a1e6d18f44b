"""Tests of the inpaint_planes resampling machinery: EWA filtering, source labelling with an
MRF, Poisson blending (thesis 3.4.2 and 3.4.4)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy import ndimage

from mvframe_inpaint_planes.labelling import (
    _edges,
    _Energy,
    composite,
    data_costs,
    label_switches,
    select_sources,
)
from mvframe_inpaint_planes.poisson import poisson_blend, poisson_blend_seams, seam_mask
from mvframe_inpaint_planes.resampling import (
    ewa_sample,
    homography_coords,
    point_sample,
    warp_homography,
)


def checkerboard(n: int, square: int = 2) -> np.ndarray:
    """(n, n, 1) float32 checkerboard of 0/1 squares of ``square`` pixels (mean 0.5)."""
    yy, xx = np.mgrid[:n, :n]
    return (((xx // square) + (yy // square)) % 2).astype(np.float32)[..., None]


def smooth_image(h: int, w: int) -> np.ndarray:
    yy, xx = np.mgrid[:h, :w] / 40.0
    return np.stack([np.sin(xx) + 0.5 * yy, 0.5 * np.cos(yy), 0.3 * xx * yy], axis=-1)


# --- EWA resampling -----------------------------------------------------------------------

def test_identity_homography_returns_the_image():
    img = np.random.default_rng(0).random((30, 40, 3)).astype(np.float32)
    values, inv_area = warp_homography(img, np.eye(3), (30, 40))
    np.testing.assert_allclose(values, img, atol=1e-6)
    np.testing.assert_allclose(inv_area, 1.0)


def test_magnification_matches_bilinear():
    img = np.random.default_rng(1).random((30, 40, 3)).astype(np.float32)
    H = np.array([[0.37, 0.0, 3.3], [0.0, 0.41, 5.1], [0.0, 0.0, 1.0]])
    values, inv_area = warp_homography(img, H, (50, 60))
    coords, _ = homography_coords(H, (50, 60))
    ref = np.stack([ndimage.map_coordinates(img[..., c], [coords[..., 1] - 0.5,
                                                          coords[..., 0] - 0.5], order=1)
                    for c in range(3)], axis=-1)
    assert np.isfinite(values).all()
    np.testing.assert_allclose(values, ref, atol=1e-5)
    np.testing.assert_allclose(inv_area, 1.0 / (0.37 * 0.41))


@pytest.mark.parametrize("sx, sy", [(6.0, 6.0), (0.5, 0.5), (2.0, 3.0)])
def test_inverse_area_is_one_over_footprint_area(sx, sy):
    """A destination pixel covering sx x sy source pixels has A_p = 1 / (sx sy)."""
    _, inv_area = warp_homography(np.zeros((64, 64, 1), np.float32),
                                  np.diag([sx, sy, 1.0]), (8, 8))
    np.testing.assert_allclose(inv_area, 1.0 / (sx * sy))


def test_homography_jacobian_is_analytic():
    H = np.array([[1.3, 0.2, 4.0], [-0.1, 0.9, 2.0], [0.003, 0.002, 1.0]])
    coords, jac = homography_coords(H, (12, 15))
    eps = 1e-4
    Hx = H @ np.array([[1, 0, eps], [0, 1, 0], [0, 0, 1]])  # destination shifted by +eps x
    Hy = H @ np.array([[1, 0, 0], [0, 1, eps], [0, 0, 1]])
    dx = (homography_coords(Hx, (12, 15))[0] - coords) / eps
    dy = (homography_coords(Hy, (12, 15))[0] - coords) / eps
    np.testing.assert_allclose(jac[..., :, 0], dx, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(jac[..., :, 1], dy, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("H", [
    np.diag([6.0, 6.0, 1.0]),                                         # scale 1/6
    np.array([[4.0, 0.5, 10.0], [0.2, 5.0, 20.0], [0.004, 0.001, 1.0]]),  # perspective
    np.diag([8.0, 1.0, 1.0]),                                         # anisotropic
    np.diag([25.0, 25.0, 1.0]),                                       # pyramid levels
], ids=["scale6", "perspective", "anisotropic", "scale25"])
def test_checkerboard_minification_is_free_of_aliasing(H):
    src = checkerboard(600)
    shape = (int(600 / H[1, 1]) // 2 * 2, int(600 / H[0, 0]))
    if H[2, 0] != 0:
        shape = (90, 90)
    values, _ = warp_homography(src, H, shape)
    coords, _ = homography_coords(H, shape)
    ok = np.isfinite(values[..., 0])
    assert ok.mean() > 0.7
    ewa = values[ok]
    point = point_sample(src, coords)[ok]
    assert abs(ewa.mean() - 0.5) < 0.01
    assert ewa.std() < 0.02, ewa.std()  # the true signal is a flat mean grey
    assert point.std() > 0.3  # point sampling: strong moiré


def test_footprint_leaving_the_source_or_on_masked_pixels_is_invalid():
    src = np.full((40, 40, 1), 0.25, np.float32)
    mask = np.ones((40, 40), bool)
    src[10:30, 10:30] = 100.0  # a target: must never bleed into sources
    mask[10:30, 10:30] = False
    values, _ = warp_homography(src, np.diag([2.0, 2.0, 1.0]), (25, 25), mask)
    ok = np.isfinite(values[..., 0])
    np.testing.assert_allclose(values[ok], 0.25, atol=1e-6)
    assert not ok[20:, :].any() and not ok[:, 20:].any()  # beyond the source (x, y > 40)
    assert not ok[6:14, 6:14].any()  # on the masked target
    assert ok[1:3, 1:3].all()
    # Non-finite coordinates are invalid, the rest unaffected.
    coords, jac = homography_coords(np.eye(3), (4, 4))
    coords[0, 0] = np.nan
    v, _ = ewa_sample(src, coords, jac)
    assert np.isnan(v[0, 0]).all() and np.isfinite(v[1:, 1:]).all()


def test_behind_camera_and_bad_inputs():
    H = np.array([[1.0, 0, 0], [0, 1.0, 0], [-0.05, 0, 1.0]])  # w <= 0 for x >= 20
    v, _ = warp_homography(np.ones((100, 100, 1), np.float32), H, (5, 30))
    assert np.isnan(v[:, 20:]).all() and np.isfinite(v[1:, 1:12]).all()
    with pytest.raises(ValueError, match="jacobian"):
        ewa_sample(np.zeros((4, 4, 1)), np.zeros((2, 2, 2)), np.zeros((2, 2, 2)))
    with pytest.raises(ValueError, match="coords"):
        ewa_sample(np.zeros((4, 4, 1)), np.zeros((2, 2)), np.zeros((2, 2, 2, 2)))
    with pytest.raises(ValueError, match="mask"):
        ewa_sample(np.zeros((4, 4, 1)), np.zeros((2, 2, 2)), np.zeros((2, 2, 2, 2)),
                   np.ones((3, 3), bool))
    with pytest.raises(ValueError, match="3x3"):
        warp_homography(np.zeros((4, 4, 1)), np.eye(2), (2, 2))


# --- source labelling ---------------------------------------------------------------------

def two_label_case(seed: int = 1):
    """Costs favour label 0 on the left, 1 on the right, noisy near x = w/2; label 1
    invalid on a block right of the boundary, no label on a corner block."""
    rng = np.random.default_rng(seed)
    h, w = 40, 60
    x = (np.arange(w) + 0.5) / w
    costs = np.stack([np.broadcast_to(x, (h, w)), np.broadcast_to(1 - x, (h, w))]).copy()
    band = np.abs(x - 0.5) < 0.15
    costs += np.abs(rng.normal(0, 0.3, (2, h, w))) * band
    costs[1, 10:20, 31:36] = np.inf
    costs[:, 30:35, 0:5] = np.inf
    tex = rng.random((h, w, 3)) * 0.1
    colours = np.stack([tex + 0.3, tex + 0.6])
    return costs, colours


def test_pairwise_term_is_eq_3_11():
    """V_pq (a numba loop over the edges) is eq. 3.11, weight * sum_c |I^a_c(p) - I^b_c(q)|
    and 0 for equal labels, and the photomontage form |I^a(p) - I^b(p)| + |I^a(q) - I^b(q)|,
    to the last bit of the numpy expressions."""
    rng = np.random.default_rng(3)
    n_labels, n, c, e = 5, 300, 3, 2000
    col = rng.random((n_labels, n, c))
    lp, lq = rng.integers(0, n_labels, e), rng.integers(0, n_labels, e)
    p, q = rng.integers(0, n, e), rng.integers(0, n, e)
    same = lp == lq
    thesis = np.where(same, 0.0, 0.7 * np.abs(col[lp, p] - col[lq, q]).sum(-1))
    montage = np.where(same, 0.0, 0.7 * (np.abs(col[lp, p] - col[lq, p]).sum(-1)
                                         + np.abs(col[lp, q] - col[lq, q]).sum(-1)))
    costs = np.zeros((n_labels, n))
    assert np.array_equal(_Energy(costs, col, 0.7, "thesis").pair(lp, lq, p, q), thesis)
    assert np.array_equal(_Energy(costs, col, 0.7, "photomontage").pair(lp, lq, p, q), montage)
    assert same.any() and (thesis[same] == 0).all() and (thesis[~same] > 0).all()


@pytest.mark.parametrize("mode", ["thesis", "photomontage"])
def test_mrf_gives_a_clean_boundary_and_never_an_invalid_label(mode):
    costs, colours = two_label_case()
    labels, info = select_sources(costs, colours, mode=mode)
    seen = np.isfinite(costs).any(axis=0)
    per_pixel = np.where(seen, np.argmin(costs, axis=0), -1)
    assert label_switches(labels) < label_switches(per_pixel) / 5
    assert label_switches(labels) <= 50  # about one switch per row
    assert info["energy_final"] < info["energy_initial"]
    assert 0 < info["fraction_mrf"] < 0.6
    chosen = np.take_along_axis(costs, np.maximum(labels, 0)[None], axis=0)[0]
    assert np.isfinite(chosen[labels >= 0]).all()
    assert (labels[10:20, 31:36] == 0).all()
    assert (labels[30:35, 0:5] == -1).all() and (labels[~seen] == -1).all()
    assert (labels[seen] >= 0).all()
    # Homogeneous pixels keep their per-pixel minimum.
    assert (labels[:20, :8] == 0).all() and (labels[:, -8:] == 1).all()


def test_alpha_expansion_reaches_the_optimum_of_a_binary_problem():
    rng = np.random.default_rng(3)
    h, w = 3, 4
    costs = rng.random((2, h, w))
    colours = rng.random((2, h, w, 3))
    labels, info = select_sources(costs, colours, mode="photomontage", smoothness=0.3)
    energy = _Energy(costs.reshape(2, -1), colours.reshape(2, h * w, 3), 0.3, "photomontage")
    p, q = _edges((h, w))
    best = min(energy.total(np.array(lab), p, q)
               for lab in itertools.product([0, 1], repeat=h * w))
    assert info["n_mrf"] == h * w  # every pixel free; two labels: the cut is exact
    assert info["energy_final"] == pytest.approx(best)
    assert energy.total(labels.ravel(), p, q) == pytest.approx(info["energy_final"])


def test_data_costs_and_composite():
    a = np.array([[[1.0, 0.25]], [[np.inf, 4.0]]])
    d = np.array([[[0.01, np.nan]], [[0.0, 0.02]]])
    cost = data_costs(a, d)
    np.testing.assert_allclose(cost, [[[1.1, np.inf]], [[np.inf, 4.2]]])
    labels, _ = select_sources(cost, np.zeros((2, 1, 2, 3)))
    assert labels.tolist() == [[0, 1]]
    cols = np.arange(2 * 1 * 2 * 3, dtype=float).reshape(2, 1, 2, 3)
    np.testing.assert_allclose(composite(cols, labels), [[cols[0, 0, 0], cols[1, 0, 1]]])
    with pytest.raises(ValueError, match="colours"):
        select_sources(cost, np.zeros((2, 1, 3, 3)))
    with pytest.raises(ValueError, match="costs"):
        select_sources(-cost, np.zeros((2, 1, 2, 3)))


# --- Poisson blending ---------------------------------------------------------------------

def test_poisson_blend_removes_the_seam_of_an_offset_patch():
    h, w = 64, 80
    base = smooth_image(h, w)
    region = np.zeros((h, w), bool)
    region[20:44, 25:60] = True
    yy, xx = np.mgrid[:h, :w]
    texture = 0.05 * np.sin(xx / 3.0)[..., None] * np.cos(yy / 4.0)[..., None]
    patch = base + 0.3 + texture
    pasted = np.where(region[..., None], patch, base)
    out = poisson_blend(base, region, patch)

    def boundary_jump(img):
        inner = region & ~ndimage.binary_erosion(region)
        outer = ndimage.binary_dilation(region) & ~region
        return abs(img[inner].mean() - img[outer].mean())

    assert boundary_jump(pasted) > 0.25
    assert boundary_jump(out) < 0.02
    np.testing.assert_array_equal(out[~region], base[~region].astype(np.float32))
    inner = ndimage.binary_erosion(region, iterations=4)[:, :-1]
    gx_out, gx_patch = np.diff(out, axis=1)[inner], np.diff(patch, axis=1)[inner]
    assert np.abs(gx_out - gx_patch).mean() < 0.15 * np.abs(gx_patch).mean()
    # A constant offset is removed exactly: the result is the smooth image.
    np.testing.assert_allclose(poisson_blend(base, region, base + 0.3), base, atol=1e-4)


def test_poisson_blend_agree_ignores_the_boundary_that_is_not_the_content():
    # the fill is the background, 0.02 off its surroundings (a view-dependent difference);
    # below the region the boundary is a dark band (what the removed object left)
    h, w = 48, 64
    base = np.full((h, w, 3), 0.5)
    region = np.zeros((h, w), bool)
    region[12:36, 16:48] = True
    image = base.copy()
    image[36:40, 10:54] = 0.1
    fill = np.full((h, w, 3), 0.52)
    pulled = poisson_blend(image, region, fill)
    robust = poisson_blend(image, region, fill, agree=0.1)
    # all of the boundary pulls the fill down towards the band; the agreeing one only
    # brings it to its surroundings' 0.5
    assert pulled[region].mean() < 0.45
    np.testing.assert_allclose(robust[region], 0.5, atol=1e-3)
    np.testing.assert_array_equal(robust[~region], image[~region].astype(np.float32))
    # with no boundary agreeing, the content is kept as it is
    np.testing.assert_allclose(poisson_blend(image * 0 + 0.1, region, fill, agree=0.1)[region],
                               0.52, atol=1e-3)


def test_seam_blending_of_two_sources_with_a_brightness_offset():
    h, w = 48, 64
    base = smooth_image(h, w)
    yy, xx = np.mgrid[:h, :w]
    labels = np.where(xx < 30 + 5 * np.sin(yy / 4.0), 0, 1)
    labels[:4, :6] = -1
    sources = np.stack([base, base + 0.2])
    comp = composite(sources, labels)
    seams = seam_mask(labels)

    def seam_jump(img):
        d = np.abs(np.diff(img, axis=1)).sum(axis=-1)
        cross = (labels[:, 1:] != labels[:, :-1]) & (labels[:, 1:] >= 0) & (labels[:, :-1] >= 0)
        return d[cross].mean()

    assert seam_jump(comp) > 0.5
    out, info = poisson_blend_seams(comp, labels, sources)
    assert info["seam_pixels"] == seams.sum()
    diff = (out - base)[labels >= 0]
    assert diff.std() < 1e-3  # the same image up to a constant: seam-free
    assert np.isnan(out[:4, :6]).all()
    out0, _ = poisson_blend_seams(comp, labels)  # zero guidance across the seam
    assert seam_jump(out0) < 0.1 * seam_jump(comp)
    banded, info = poisson_blend_seams(comp, labels, sources, band=6)
    assert info["n_unknowns"] < (labels >= 0).sum() / 2
    assert seam_jump(banded) < 0.15 * seam_jump(comp)


def test_poisson_bad_inputs():
    with pytest.raises(ValueError, match="agree"):
        poisson_blend(np.zeros((4, 4, 3)), np.zeros((4, 5), bool), np.zeros((4, 4, 3)))
    with pytest.raises(ValueError, match="lam"):
        poisson_blend_seams(np.zeros((4, 4, 3)), np.zeros((4, 4), int), lam=0.0)
    with pytest.raises(ValueError, match="labels"):
        poisson_blend_seams(np.zeros((4, 4, 3)), np.zeros((4, 4)))
    out = poisson_blend(np.ones((4, 4, 3)), np.zeros((4, 4), bool), np.zeros((4, 4, 3)))
    np.testing.assert_array_equal(out, 1.0)


def test_thesis_smoothness_never_raises_the_energy_with_three_labels():
    rng = np.random.default_rng(5)
    costs = rng.random((3, 24, 24)) * 0.5
    costs[2, :, :8] = np.inf
    colours = rng.random((3, 24, 24, 3))
    labels, info = select_sources(costs, colours, smoothness=0.5)
    assert info["energy_final"] <= info["energy_initial"]
    assert info["n_mrf"] == 24 * 24 and info["moves_accepted"] > 0
    assert (labels[:, :8] != 2).all() and (labels >= 0).all()


def test_pipeline_adapters():
    from mvframe_inpaint_planes.labelling import label_sources
    from mvframe_inpaint_planes.poisson import blend_into, blend_seams
    from mvframe_inpaint_planes.resampling import homography_points

    H = np.array([[1.3, 0.2, 4.0], [-0.1, 0.9, 2.0], [0.003, 0.002, 1.0]])
    grid_coords, grid_jac = homography_coords(H, (3, 4))
    pts = np.stack(np.meshgrid(np.arange(4) + 0.5, np.arange(3) + 0.5), axis=-1).reshape(-1, 2)
    coords, jac = homography_points(H, pts)
    np.testing.assert_allclose(coords, grid_coords.reshape(-1, 2))
    np.testing.assert_allclose(jac, grid_jac.reshape(-1, 2, 2))
    costs, colours = two_label_case()
    np.testing.assert_array_equal(label_sources(costs, colours), select_sources(costs,
                                                                                colours)[0])
    base = smooth_image(16, 16)
    region = np.zeros((16, 16), bool)
    region[4:9, 5:11] = True
    np.testing.assert_allclose(blend_into(base, base + 1.0, region), base, atol=1e-4)
    labels = np.zeros((16, 16), int)
    labels[:, 8:] = 1
    out = blend_seams(composite(np.stack([base, base + 0.1]), labels), labels)
    assert out.shape == (16, 16, 3)


def test_seam_guidance_ignores_sources_beyond_their_coverage():
    """Two sources, each covering just its own label region (a smooth ramp, one 0.1
    brighter): given as NaN outside their coverage the seam is removed and the level stays
    near the sources'; given as zeros there (how the rectified sampling stored them before
    session 4), the zeros enter the seam guidance and half the seam stays."""
    h, w = 40, 60
    ramp = np.linspace(0.4, 0.6, w)[None, :, None] * np.ones((h, 1, 3))
    labels = np.zeros((h, w), int)
    labels[:, w // 2:] = 1
    src = np.full((2, h, w, 3), np.nan)
    src[0, :, : w // 2] = ramp[:, : w // 2]
    src[1, :, w // 2:] = ramp[:, w // 2:] + 0.1
    comp = np.where(labels[..., None] == 0, src[0], src[1])
    good, _ = poisson_blend_seams(comp, labels, src, band=8)
    bad, _ = poisson_blend_seams(comp, labels, np.nan_to_num(src), band=8)

    def jump(im):
        return float(np.abs(im[:, w // 2] - im[:, w // 2 - 1]).mean())

    assert jump(good) < 0.02 and jump(comp) > 0.1
    assert jump(bad) > 0.04
    assert np.abs(good - comp).max() < 0.12
