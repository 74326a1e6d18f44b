"""Scene units in metres, for the lengths chapter 3 gives in metres: the 30 cm of eq. 3.1's
alpha (3.3.1), the proxy distance D_M of eq. 3.10 (gamma = 10 per metre), our 2 cm RANSAC
threshold.

A scene that records ``metric_scale`` (metres per unit: the synthetic scenes, a scaled
reconstruction) uses it. Structure from motion (COLMAP, ``mvframe import``) leaves the
scale arbitrary; there the scale is estimated from the camera height: a capture walked
with a handheld camera is taken at about eye height (:data:`EYE_HEIGHT_M`) above the
ground, and the bottom of each view looks at the ground a few metres ahead. Before, these
scenes took their lengths as fractions of the proxy's bounding box, whose diagonal is the
whole capture and any outlier: on lund (a street of about 150 m, the box's diagonal 32.5
units, 1.6 m about 0.16 units) alpha came to 0.98 units, some ten metres, so the street's
two facades and its road were never told apart. Without a ground in view under the
cameras (a capture from a drone, an object on a table), a unit is taken as 1/30 of the
bounding box's diagonal, as before.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import mvframe

#: metres from the ground to a handheld camera
EYE_HEIGHT_M = 1.6
#: the bottom share of each view that is searched for the ground
GROUND_BAND = 0.15
#: resolution factor of the depth renders used for the estimate
RENDER_SCALE = 0.25


@dataclass(frozen=True)
class Units:
    """``metres_per_unit`` and where it came from: ``"metric_scale"`` (recorded),
    ``"camera_height"`` (estimated) or ``"extent"`` (1/30 of the scene's extent)."""

    metres_per_unit: float
    source: str

    def __call__(self, metres: float) -> float:
        """``metres`` in scene units."""
        return metres / self.metres_per_unit


def camera_height(scene: mvframe.Scene) -> float | None:
    """Median height of the cameras above the proxy surface seen at the bottom of their
    views, along ``scene.up``, in scene units; None when fewer than a third of the views
    (and fewer than 3) see surface below themselves there."""
    if not scene.has_proxy:
        return None
    up = np.array(scene.up, float)
    up = up / np.linalg.norm(up)
    heights = []
    for view in scene.views:
        cam = view.camera.scaled(RENDER_SCALE)
        depth = scene.proxy.render_depth(cam)
        top = int((1.0 - GROUND_BAND) * cam.height)
        rows, cols = np.nonzero(np.isfinite(depth[top:]))
        if len(rows) < 0.05 * (cam.height - top) * cam.width:
            continue
        rows = rows + top
        X = cam.unproject(np.stack([cols + 0.5, rows + 0.5], -1), depth[rows, cols])
        below = -((X - cam.center) @ up)
        h = float(np.median(below))
        if h > 0:
            heights.append(h)
    if len(heights) < max(3, len(scene) / 3):
        return None
    return float(np.median(heights))


def scene_units(scene: mvframe.Scene) -> Units:
    """The scene's metres per unit (see the module docstring)."""
    if scene.metric_scale:
        return Units(float(scene.metric_scale), "metric_scale")
    h = camera_height(scene)
    if h is not None:
        return Units(EYE_HEIGHT_M / h, "camera_height")
    return Units(30.0 / scene.extent(), "extent")
