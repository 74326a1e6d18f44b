"""Scene units (mvframe.units): metres per unit recorded, or estimated from the camera
height, or 1/30 of the extent."""

import numpy as np

from mvframe import Camera, Proxy, Scene, units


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
    u = units.scene_units(s)
    assert (u.metres_per_unit, u.source) == (2.5, "metric_scale")
    assert np.isclose(u(0.30), 0.12)


def test_camera_height_gives_the_scale_of_an_unscaled_capture(tmp_path):
    # a street in some SfM unit: cameras 0.4 units above the ground, so 4 m a unit
    V, F = _grid(11, 20.0, 0.0)
    s = _scene(tmp_path, Proxy(V, F), height=0.4)
    u = units.scene_units(s)
    assert u.source == "camera_height"
    np.testing.assert_allclose(u.metres_per_unit, units.EYE_HEIGHT_M / 0.4, rtol=0.02)
    # the thesis' 30 cm in that unit
    np.testing.assert_allclose(u(0.30), 0.30 * 0.4 / units.EYE_HEIGHT_M, rtol=0.02)
    # what the height is measured on: the ground, seen ahead of every camera
    g = units.seen_ground(s)
    assert g.height == units.camera_height(s)
    assert len(g.points) > 100 and np.abs(g.points[:, 2]).max() < 1e-3


def test_no_ground_in_view_falls_back_to_the_extent(tmp_path):
    V, F = _grid(11, 20.0, 5.0)  # only a ceiling, and the cameras look up at it
    s = _scene(tmp_path, Proxy(V, F), height=0.4, look_up=True)
    u = units.scene_units(s)
    assert u.source == "extent"
    assert units.seen_ground(s) is None
    np.testing.assert_allclose(u.metres_per_unit, 30.0 / s.extent())
