"""Filling removed pixels from other views (reproject.py): the colour consensus that keeps
a view from lending what stands in front of the surface where the proxy has nothing, the
sources' consensus that lends through the plane where the proxy has no surface, and the
sources' exposure brought to the view's."""

from __future__ import annotations

import numpy as np

import mvframe
from mvframe import Camera, Proxy
from mvframe_inpaint_planes.reproject import (
    Source,
    agreeing,
    cleaned_depth,
    consensus_fill,
    exposure_gains,
    reproject_fill,
    view_exposures,
    with_gain,
)

WALL = np.array([0.2, 0.5, 0.45], np.float32)  # the wall's sRGB colour
TRUNK = np.array([0.45, 0.3, 0.15], np.float32)  # an occluder the proxy lacks


def _wall() -> Proxy:
    """The plane y = 0, x and z in [-5, 5]."""
    v = np.array([[-5, 0, -5], [5, 0, -5], [5, 0, 5], [-5, 0, 5]], float)
    return Proxy(v, np.array([[0, 1, 2], [0, 2, 3]]))


def _camera(i: int, x: float) -> Camera:
    return Camera.look_at(f"v{i}", [x, -4.0, 0.0], [0.0, 0.0, 0.0], (0, 0, 1), 64, 48,
                          fov_x_degrees=60.0)


def _source(cam: Camera, img: np.ndarray, depth: np.ndarray) -> Source:
    """A view without a target that lends ``img`` (sRGB) through ``depth``."""
    return Source(cam.id, cam, depth, None, lambda: img)


def test_agreeing():
    c = np.array([[0.2, 0.2, 0.2], [0.21, 0.2, 0.2], [0.8, 0.1, 0.1], [0.19, 0.2, 0.21]],
                 np.float32)[:, None]  # four sources, one point
    a = agreeing(c, np.ones((4, 1), bool), tol=0.1)
    assert a[:, 0].tolist() == [True, True, False, True]
    # fewer than three candidates: nothing to compare, every one agrees
    assert agreeing(c[:2], np.ones((2, 1), bool)).all()
    two = np.ones((4, 1), bool)
    two[1:3] = False
    assert agreeing(c, two)[:, 0].tolist() == [True, False, False, True]
    # none within tol of the median: the nearest to it alone
    far = np.array([[0.0] * 3, [0.5] * 3, [1.0] * 3], np.float32)[:, None]
    assert agreeing(far, np.ones((3, 1), bool), tol=0.01)[:, 0].tolist() == [False, True, False]


def test_a_view_seeing_an_occluder_the_proxy_lacks_lends_nothing():
    wall = _wall()
    target_cam = _camera(0, 0.0)
    target = np.zeros((48, 64), bool)
    target[18:30, 26:38] = True
    sources = []
    for i, x in enumerate([0.5, -1.0, 1.5, -2.0], start=1):
        cam = _camera(i, x)
        img = np.broadcast_to(WALL, (48, 64, 3)).copy()
        if i == 1:  # the nearest view: a trunk near its camera hides the wall's middle
            img[:, 16:48] = TRUNK
        sources.append(_source(cam, img, cleaned_depth(wall, cam)))
    depth = cleaned_depth(wall, target_cam)
    vals, ok = reproject_fill(target_cam, target, depth, sources)
    assert ok.all()
    np.testing.assert_allclose(vals, np.broadcast_to(WALL, vals.shape), atol=1e-5)
    # without the consensus the nearest view lends its trunk
    vals1, ok1 = reproject_fill(target_cam, target, depth, sources, consensus=1)
    assert ok1.all() and np.abs(vals1 - TRUNK).max(-1).mean() < 1e-5
    # two sources cannot outvote each other: the nearest lends
    vals2, _ = reproject_fill(target_cam, target, depth, sources[:2])
    assert np.abs(vals2 - TRUNK).max(-1).mean() < 1e-5


def _textured_wall(cam: Camera) -> np.ndarray:
    """The plane y = 0 as ``cam`` sees it, painted with smooth stripes (sRGB, (H, W, 3))."""
    o, d = cam.rays()
    X = o + (-o[1] / d[..., 1])[..., None] * d
    x, z = X[..., 0], X[..., 2]
    return np.stack([0.5 + 0.3 * np.sin(9 * x + 2 * z), 0.5 + 0.3 * np.sin(7 * z - 3 * x),
                     0.5 + 0.2 * np.sin(11 * x) * np.cos(5 * z)], -1).astype(np.float32)


def _consensus_case():
    """A target view of a striped wall and four sources, none with proxy surface on the
    wall (MVS failed there); the nearest has an occluder its proxy has in front of the
    middle, the second a trunk its proxy lacks."""
    target_cam = _camera(0, 0.0)
    target = np.zeros((48, 64), bool)
    target[14:34, 20:44] = True
    sources = []
    for i, x in enumerate([0.7, -0.9, 1.4, -1.6], start=1):
        cam = _camera(i, x)
        img = _textured_wall(cam)
        depth = np.zeros((48, 64), np.float32)
        if i == 1:
            img[:, 20:44] = TRUNK
            depth[:, 20:44] = 1.0
        if i == 2:
            img[:, 30:36] = TRUNK
        sources.append(_source(cam, img, depth))
    rows, cols = np.nonzero(target)
    true_z = cleaned_depth(_wall(), target_cam)[rows, cols]
    return target_cam, target, sources, true_z, _textured_wall(target_cam)[rows, cols]


def test_the_consensus_fill_lends_through_the_plane_where_the_proxy_has_no_surface():
    cam, target, sources, true_z, truth = _consensus_case()
    rows, cols = np.nonzero(target)
    # the proxy has no surface anywhere: the proxy's reprojection lends nothing
    _, ok0 = reproject_fill(cam, target, np.zeros((48, 64), np.float32), sources)
    assert not ok0.any()
    # through the (right) plane the sources that agree lend, the mean of their colours
    none = np.zeros(len(rows))
    vals, ok = consensus_fill(cam, target, [none, true_z], sources)
    assert ok.mean() > 0.6
    assert np.abs(vals[ok] - truth[ok]).mean() < 0.01
    # nothing of the occluder the nearest view's proxy has, nor of the trunk the second's
    # lacks (where that view sees it, the sources disagree and nothing is lent)
    assert np.abs(vals[ok] - TRUNK).max(-1).min() > 0.05
    uv, _ = sources[1].camera.project(cam.unproject(np.stack([cols + 0.5, rows + 0.5], -1),
                                                    true_z))
    behind_trunk = (uv[:, 0] >= 31) & (uv[:, 0] < 35)
    assert behind_trunk.any() and not ok[behind_trunk].any()
    # the cleaned proxy's depth comes first: given it, the plane is not used
    vals1, ok1 = consensus_fill(cam, target, [true_z, 0.5 * true_z], sources)
    np.testing.assert_array_equal(ok1, ok)
    np.testing.assert_allclose(vals1[ok], vals[ok])
    # through a plane 8 % too near the stripes disagree: nothing is lent
    _, ok_off = consensus_fill(cam, target, [none, 0.92 * true_z], sources)
    assert not ok_off.any()


def test_what_a_differently_exposed_view_lends_takes_the_edited_views_exposure():
    wall = _wall()
    cam = _camera(0, 0.0)
    target = np.zeros((48, 64), bool)
    target[16:32, 22:42] = True
    own = 0.6 * _textured_wall(cam)  # sRGB under 0.5: linear under 0.22, doubled unclipped
    # three views exposed and white-balanced otherwise (linear gains per channel)
    exposures = [np.array([2.0, 1.6, 1.2]), np.array([0.5, 0.5, 0.6]), np.ones(3)]
    sources = []
    for i, (x, g) in enumerate(zip([0.6, -0.8, 1.3], exposures, strict=True), start=1):
        c = _camera(i, x)
        lin = mvframe.imageio.srgb_to_linear(0.6 * _textured_wall(c)) * g.astype(np.float32)
        img = mvframe.imageio.linear_to_srgb(lin)
        sources.append(_source(c, img, cleaned_depth(wall, c)))
    depth = cleaned_depth(wall, cam)
    gains = exposure_gains(cam, target, depth, own, sources)
    for src, g in zip(sources, exposures, strict=True):
        np.testing.assert_allclose(gains[src.id], g, rtol=0.03)
    rows, cols = np.nonzero(target)
    truth = own[rows, cols]
    # the nearest view lends: as it is, its exposure; brought to the view's, the view's own
    raw, ok = reproject_fill(cam, target, depth, sources)
    assert ok.all() and np.abs(raw - truth).mean() > 0.05
    matched, ok = reproject_fill(cam, target, depth,
                                 [with_gain(s, gains[s.id]) for s in sources])
    assert ok.all() and np.abs(matched - truth).mean() < 0.01
    # a view that shares too little of the surface around the target is left as it is
    away = Camera.look_at("v9", [30.0, -4.0, 0.0], [30.0, 0.0, 0.0], (0, 0, 1), 64, 48,
                          fov_x_degrees=60.0)
    lone = _source(away, own, cleaned_depth(wall, away))
    assert np.array_equal(exposure_gains(cam, target, depth, own, [lone])["v9"], np.ones(3))


def test_the_views_exposures_are_solved_from_every_pair_that_shares_surface():
    """view_exposures: four views of the striped wall exposed and white-balanced otherwise
    (one with a target, left out of what it measures) and one that shares nothing."""
    wall = _wall()
    exposures = [np.ones(3), np.array([2.0, 1.6, 1.2]), np.array([0.5, 0.5, 0.6]),
                 np.array([1.0, 1.3, 0.8])]
    sources = []
    for i, (x, g) in enumerate(zip([0.0, 0.6, -0.8, 1.3], exposures, strict=True)):
        c = _camera(i, x)
        lin = mvframe.imageio.srgb_to_linear(0.6 * _textured_wall(c)) * g.astype(np.float32)
        sources.append(_source(c, mvframe.imageio.linear_to_srgb(lin), cleaned_depth(wall, c)))
    target = np.zeros((48, 64), bool)
    target[16:32, 22:42] = True
    own = sources[0]
    sources[0] = Source(own.id, own.camera, own.depth, target, own.image)
    away = Camera.look_at("v9", [30.0, -4.0, 0.0], [30.0, 0.0, 0.0], (0, 0, 1), 64, 48,
                          fov_x_degrees=60.0)
    sources.append(_source(away, own.image(), cleaned_depth(wall, away)))
    found = view_exposures(sources)
    # against the views' common exposure, the geometric mean of the four that share surface
    common = np.exp(np.mean(np.log(exposures), axis=0))
    for src, g in zip(sources, exposures, strict=False):
        np.testing.assert_allclose(found[src.id], g / common, rtol=0.03)
    np.testing.assert_allclose(found["v9"], np.ones(3))
    # too few samples (every 8th pixel of a 64 x 48 view: 48): nothing measured
    assert all(np.array_equal(g, np.ones(3))
               for g in view_exposures(sources, samples=48).values())
