"""Camera and geometry: projection conventions and round trips."""

import numpy as np
import pytest
from pydantic import ValidationError

from mvframe import Camera, geometry


def cam(**kw):
    base = dict(id="c", width=64, height=48, fx=50.0, fy=52.0, cx=32.0, cy=24.0)
    base.update(kw)
    return Camera(**base)


def test_project_unproject_round_trip():
    rng = np.random.default_rng(0)
    c = Camera.look_at("c", [1, 2, 0.5], [0, 0, 5], [0, -1, 0], 640, 480, 60)
    pts = rng.uniform(-2, 2, (1000, 3)) + [0, 0, 6]
    uv, z = c.project(pts)
    back = c.unproject(uv, z)
    np.testing.assert_allclose(back, pts, atol=1e-9)


def test_pixel_centre_convention():
    # A point on the optical axis lands on the principal point; the centre of pixel
    # (i, j) is (i + 0.5, j + 0.5).
    c = cam()
    uv, z = c.project(np.array([[0.0, 0.0, 3.0]]))
    np.testing.assert_allclose(uv[0], [32.0, 24.0])
    centres = geometry.pixel_centers(64, 48)
    assert centres[0, 0].tolist() == [0.5, 0.5]
    assert centres[47, 63].tolist() == [63.5, 47.5]
    # the ray through a pixel centre hits a plane point that projects back to that centre
    o, d = c.rays()
    p = o + d[10, 20] * 4.0
    np.testing.assert_allclose(c.project(p[None])[0][0], [20.5, 10.5], atol=1e-9)


def test_opencv_axes_and_look_at():
    c = Camera.look_at("c", [0, 0, 0], [0, 0, 10], [0, -1, 0], 64, 48)
    # x right, y down: a world point to the right (+x) and below (+y) lands right/below
    uv, _ = c.project(np.array([[1.0, 1.0, 10.0]]))
    assert uv[0, 0] > c.cx and uv[0, 1] > c.cy
    np.testing.assert_allclose(c.center, 0, atol=1e-12)
    np.testing.assert_allclose(c.forward, [0, 0, 1], atol=1e-12)


def test_opengl_conversion_round_trip():
    c = Camera.look_at("c", [3, -1, 2], [0, 0, 0], [0, 0, 1], 64, 48)
    c2w = geometry.opencv_w2c_to_opengl_c2w(c.R, c.t)
    # OpenGL cameras look down -z: the third column of c2w points backwards
    np.testing.assert_allclose(-c2w[:3, 2], c.forward, atol=1e-12)
    R, t = geometry.opengl_c2w_to_opencv_w2c(c2w)
    np.testing.assert_allclose(R, c.R, atol=1e-12)
    np.testing.assert_allclose(t, c.t, atol=1e-12)


def test_json_round_trip_and_immutability():
    c = Camera.look_at("c", [3, -1, 2], [0, 0, 0], [0, 0, 1], 64, 48)
    c2 = Camera.model_validate_json(c.model_dump_json())
    assert c2 == c
    with pytest.raises(ValidationError):
        c.fx = 3.0
    with pytest.raises(ValueError):
        c.R[0, 0] = 2.0  # read-only array


def test_invalid_cameras_rejected():
    with pytest.raises(ValidationError, match="width"):
        cam(width=0)
    with pytest.raises(ValidationError, match="rotation"):
        cam(R=np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValidationError, match="non-finite"):
        cam(t=[0, np.nan, 0])


def test_scaled_camera_keeps_projection():
    c = Camera.look_at("c", [0, 0, 0], [0, 0, 10], [0, -1, 0], 64, 48)
    s = c.scaled(0.5)
    p = np.array([[0.5, -0.3, 4.0]])
    np.testing.assert_allclose(s.project(p)[0], c.project(p)[0] * 0.5, atol=1e-9)


def test_bilinear_sample_pixel_centres():
    img = np.arange(4 * 5 * 3, dtype=np.float32).reshape(4, 5, 3)
    uv = np.array([[0.5, 0.5], [4.5, 3.5], [1.0, 0.5]])
    s = geometry.bilinear_sample(img, uv)
    np.testing.assert_allclose(s[0], img[0, 0])
    np.testing.assert_allclose(s[1], img[3, 4])
    np.testing.assert_allclose(s[2], (img[0, 0] + img[0, 1]) / 2)


def test_shape_errors_are_clear():
    with pytest.raises(ValueError, match=r"expected shape \(3, 3\)"):
        geometry.project(np.eye(3), np.eye(2), np.zeros(3), np.zeros((4, 3)))
