"""Scene units of inpaint_planes: metres per unit recorded, or estimated from the camera
height; RANSAC's threshold grows on a proxy too noisy for 2 cm."""

import numpy as np

from mvframe import Camera, Proxy, Scene
from mvframe_inpaint_planes import planes as pl
from mvframe_inpaint_planes.units import EYE_HEIGHT_M, scene_units


def _grid(n: int, size: float, z, rng=None, jitter: float = 0.0):
    """A triangulated n x n grid over [-size, size]^2 at height z (+ uniform jitter)."""
    a = np.linspace(-size, size, n)
    xx, yy = np.meshgrid(a, a)
    zz = np.full_like(xx, z)
    if jitter:
        zz = zz + rng.uniform(-jitter, jitter, zz.shape)
    V = np.stack([xx, yy, zz], -1).reshape(-1, 3)
    i = np.arange(n * n).reshape(n, n)
    F = np.concatenate([np.stack([i[:-1, :-1], i[:-1, 1:], i[1:, 1:]], -1).reshape(-1, 3),
                        np.stack([i[:-1, :-1], i[1:, 1:], i[1:, :-1]], -1).reshape(-1, 3)])
    return V, F


def _scene(tmp_path, proxy: Proxy, height: float, look_up: bool = False,
           metric_scale=None) -> Scene:
    """Six cameras at ``height`` above z = 0 walking along x, looking ahead and a little
    down (or up at the sky), in an arbitrary unit; proxy given."""
    cams = []
    for i in range(6):
        eye = np.array([-2.0 + 0.6 * i, 0.3 * (i % 2), height])
        target = eye + np.array([3.0, 0.0, (1.0 if look_up else -0.6) * height * 2])
        cams.append(Camera.look_at(f"v{i}", eye, target, (0, 0, 1), 64, 48,
                                   fov_x_degrees=70.0))
    staging = tmp_path / "s.staging"
    scene = Scene.new(staging, cams, [staging / "x.png"] * len(cams), up=(0, 0, 1),
                      metric_scale=metric_scale)
    for c in cams:
        scene.set_image(c.id, np.full((48, 64, 3), 0.5, np.float32), "srgb16")
    scene.set_proxy(proxy)
    scene.save(tmp_path / "s")
    return Scene.load(tmp_path / "s")


def test_recorded_metric_scale_is_used(tmp_path):
    V, F = _grid(11, 20.0, 0.0)
    s = _scene(tmp_path, Proxy(V, F), height=0.4, metric_scale=2.5)
    u = scene_units(s)
    assert (u.metres_per_unit, u.source) == (2.5, "metric_scale")
    assert np.isclose(u(0.30), 0.12)


def test_camera_height_gives_the_scale_of_an_unscaled_capture(tmp_path):
    # a street in some SfM unit: cameras 0.4 units above the ground, so 4 m a unit
    V, F = _grid(11, 20.0, 0.0)
    s = _scene(tmp_path, Proxy(V, F), height=0.4)
    u = scene_units(s)
    assert u.source == "camera_height"
    np.testing.assert_allclose(u.metres_per_unit, EYE_HEIGHT_M / 0.4, rtol=0.02)
    # the thesis' 30 cm in that unit
    np.testing.assert_allclose(u(0.30), 0.30 * 0.4 / EYE_HEIGHT_M, rtol=0.02)


def test_no_ground_in_view_falls_back_to_the_extent(tmp_path):
    V, F = _grid(11, 20.0, 5.0)  # only a ceiling, and the cameras look up at it
    s = _scene(tmp_path, Proxy(V, F), height=0.4, look_up=True)
    u = scene_units(s)
    assert u.source == "extent"
    np.testing.assert_allclose(u.metres_per_unit, 30.0 / s.extent())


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
