"""Filling removed pixels from other views (reproject.py): the colour consensus that keeps
a view from lending what stands in front of the surface where the proxy has nothing."""

from __future__ import annotations

import numpy as np

from mvframe import Camera, Proxy
from mvframe_inpaint_planes.reproject import Source, agreeing, cleaned_depth, reproject_fill

WALL = np.array([0.2, 0.5, 0.45], np.float32)  # the wall's sRGB colour
TRUNK = np.array([0.45, 0.3, 0.15], np.float32)  # an occluder the proxy lacks


def _wall() -> Proxy:
    """The plane y = 0, x and z in [-5, 5]."""
    v = np.array([[-5, 0, -5], [5, 0, -5], [5, 0, 5], [-5, 0, 5]], float)
    return Proxy(v, np.array([[0, 1, 2], [0, 2, 3]]))


def _camera(i: int, x: float) -> Camera:
    return Camera.look_at(f"v{i}", [x, -4.0, 0.0], [0.0, 0.0, 0.0], (0, 0, 1), 64, 48,
                          fov_x_degrees=60.0)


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
        sources.append(Source(cam.id, cam, cleaned_depth(wall, cam), None,
                              lambda img=img: img))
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

