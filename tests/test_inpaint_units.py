"""inpaint_planes in scene units: RANSAC's threshold grows on a proxy too noisy for 2 cm;
eq. 3.7's footprints are derivatives whatever the unit."""

import numpy as np
from test_units import _grid, _scene

from mvframe import Camera, Proxy
from mvframe_inpaint_planes import planes as pl


def test_ransac_threshold_grows_on_a_noisy_proxy(tmp_path):
    # a ground whose proxy wanders +-20 cm (metric): within 2 or 4 cm of any plane lie
    # fewer than the 30 % of points asked for, within 8 cm more
    V, F = _grid(61, 10.0, 0.0, np.random.default_rng(0), jitter=0.2)
    s = _scene(tmp_path, Proxy(V, F), height=1.6, metric_scale=1.0)
    planes = pl.estimate_planes(s, samples=6000, min_support_fraction=0.3, max_planes=2)
    assert planes and planes[0].is_ground and planes[0].normal @ [0, 0, 1] > 0.99
    assert abs(planes[0].d) < 0.05
    # the threshold stops at alpha / 2: with alpha = 6 cm it may not reach 8 cm
    assert pl.estimate_planes(s, samples=6000, min_support_fraction=0.3, alpha=0.06) == []


def test_footprint_is_the_derivative_whatever_the_unit():
    # eq. 3.7 for a camera 2 s above the ground looking 45 degrees down, at the image
    # centre. Looking along u, one pixel spans distance / f across the view (along v), the
    # footprint. Looking diagonally, both unit steps of eq. 3.3 (C(P + u) - (x, y)) change
    # the depth, and a one-unit step is a poor derivative unless a unit is small against
    # the distance: the footprint must scale with the scene (it did not: 2.7x off at
    # s = 0.1, 17 % at s = 1).
    from mvframe_inpaint_planes.planes import Plane
    from mvframe_inpaint_planes.rectify import footprint

    ground = Plane(normal=np.array([0.0, 0.0, 1.0]), d=0.0, points=np.zeros((3, 3)),
                   u=np.array([1.0, 0.0, 0.0]), v=np.array([0.0, 1.0, 0.0]))
    centre = np.array([[320.0, 240.0]])

    def fp(s, target):
        cam = Camera.look_at("c", [0, 0, 2 * s], np.array(target) * s, (0, 0, 1), 640, 480,
                             fov_x_degrees=60.0)
        return footprint(cam, ground, centre)[0], cam

    along, cam = fp(1.0, [2, 0, 0])
    np.testing.assert_allclose(along, 2 * np.sqrt(2) / cam.fx, rtol=1e-3)
    diagonal = [fp(s, [2, 2, 0])[0] / s for s in (0.1, 1.0, 10.0)]
    np.testing.assert_allclose(diagonal, diagonal[1], rtol=1e-3)
