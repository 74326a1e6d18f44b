"""Rectified plane images: a pixel grid on a plane (thesis 3.3.1 basis u, v) and its
projective maps to and from the input images."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import mvframe

from .planes import Plane


@dataclass
class RectifiedGrid:
    """Pixels on ``plane``: pixel (x, y) (centre at +0.5) is the world point
    ``plane.from_plane_coords(corner + (x, y) * pixel_size)``; ``corner`` (2,) are the plane
    coordinates of the grid's top-left corner, ``pixel_size`` world units per pixel."""

    plane: Plane
    corner: np.ndarray
    pixel_size: float
    width: int
    height: int

    @classmethod
    def covering(cls, plane: Plane, ab_min: np.ndarray, ab_max: np.ndarray,
                 pixel_size: float) -> RectifiedGrid:
        """The grid of ``pixel_size`` covering the plane-coordinate box [ab_min, ab_max]."""
        size = np.maximum(np.ceil((ab_max - ab_min) / pixel_size), 1).astype(int)
        return cls(plane, np.asarray(ab_min, float), float(pixel_size), int(size[0]),
                   int(size[1]))

    def same_as(self, other: RectifiedGrid) -> bool:
        """The same pixels on the same plane (the dataclass's ``==`` cannot compare the
        corner arrays)."""
        return (self.plane is other.plane and self.pixel_size == other.pixel_size
                and self.width == other.width and self.height == other.height
                and np.array_equal(self.corner, other.corner))

    def at_scale(self, factor: int) -> RectifiedGrid:
        """The same area with pixels ``factor`` times larger (a coarser cascade level)."""
        return RectifiedGrid(self.plane, self.corner, self.pixel_size * factor,
                             max(1, -(-self.width // factor)), max(1, -(-self.height // factor)))

    def world(self, xy: np.ndarray) -> np.ndarray:
        """Grid coordinates (..., 2) (continuous, centres at +0.5) to world points (..., 3)."""
        return self.plane.from_plane_coords(self.corner + np.asarray(xy) * self.pixel_size)

    def grid_coords(self, X: np.ndarray) -> np.ndarray:
        """World points (..., 3) (on or near the plane) to grid coordinates (..., 2)."""
        return (self.plane.to_plane_coords(X) - self.corner) / self.pixel_size

    def pixel_centres(self) -> np.ndarray:
        """(h, w, 2) grid coordinates of every pixel centre."""
        return np.stack(np.meshgrid(np.arange(self.width) + 0.5,
                                    np.arange(self.height) + 0.5), axis=-1)

    def homography_to(self, camera: mvframe.Camera) -> np.ndarray:
        """3x3 H with image ~ H @ (x, y, 1) for grid coordinates (x, y) (both with the
        +0.5 pixel-centre convention): K [R s u | R s v | R X0 + t]."""
        p = self.plane
        s = self.pixel_size
        X0 = p.origin + self.corner[0] * p.u + self.corner[1] * p.v
        M = np.column_stack([camera.R @ (s * p.u), camera.R @ (s * p.v),
                             camera.R @ X0 + camera.t])
        return camera.K @ M

    def homography_from(self, camera: mvframe.Camera) -> np.ndarray:
        """Inverse of :meth:`homography_to`: image coordinates to grid coordinates."""
        return np.linalg.inv(self.homography_to(camera))


def apply_homography(H: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Map points (..., 2) through a 3x3 homography; points sent to infinity give nan."""
    ph = xy @ H[:, :2].T + H[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        w = ph[..., 2:3]
        out = ph[..., :2] / w
    return np.where(np.abs(w) > 1e-12, out, np.nan)


def rays_to_plane(camera: mvframe.Camera, plane: Plane, uv: np.ndarray) -> np.ndarray:
    """World points (..., 3) where the rays through pixels uv (..., 2) meet the plane; nan
    where they miss it (parallel or behind the camera)."""
    o, d = camera.rays(uv)
    s = plane.intersect_rays(o, d)
    return o + d * np.where(np.isfinite(s), s, np.nan)[..., None]


def footprint(camera: mvframe.Camera, plane: Plane, uv: np.ndarray) -> np.ndarray:
    """Eq. 3.7: world length of a one-pixel image displacement along the image basis
    vectors u_i, v_i (eq. 3.3), per pixel (...); the smaller of the two directions, i.e.
    the finest detail the image resolves on the plane there."""
    X = rays_to_plane(camera, plane, uv)
    # the directional derivative, by a step small against the distance: eq. 3.3 writes
    # u_i = C(P + u) - (x, y) with a unit step, a metre on the synthetic scenes but some
    # ten metres on lund (SfM units), where the step left the view and the footprints near
    # the camera came out under 1e-5 units (the cascade's P_min: its finest grids 1 x 1)
    h = 1e-3 * np.linalg.norm(X - camera.center, axis=-1)[..., None]
    ui = (camera.project(X + h * plane.u)[0] - uv) / h
    vi = (camera.project(X + h * plane.v)[0] - uv) / h
    # a unit pixel step along u_i moves 1/|u_i| world units along u (eq. 3.7)
    with np.errstate(divide="ignore", invalid="ignore"):
        du = 1.0 / np.linalg.norm(ui, axis=-1)
        dv = 1.0 / np.linalg.norm(vi, axis=-1)
    return np.fmin(du, dv)
