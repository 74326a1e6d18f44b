"""Scene units in metres, for the lengths the methods give in metres: chapter 3's 30 cm
alpha (eq. 3.1), gamma per metre (eq. 3.10), the inpainting's 2 cm RANSAC threshold;
chapter 4's shadow-ray distances (eq. 4.1).

A scene that records ``metric_scale`` (metres per unit: the synthetic scenes, a scaled
reconstruction) uses it. Structure from motion (COLMAP, ``mvframe import``) leaves the
scale arbitrary; there it is estimated from the camera height: a capture walked with a
handheld camera is taken at about eye height (:data:`EYE_HEIGHT_M`) above the ground, and
the bottom of each view looks at the ground a few metres ahead. Before, such scenes took
their lengths as fractions of the proxy's bounding box, whose diagonal is the whole
capture and any outlier: on lund (a street of about 150 m, the box's diagonal 32.5 units,
1.6 m about 0.16 units) the inpainting's alpha came to 0.98 units, some ten metres, and
the relighting's metre to 0.65 units. Without a ground in view under the cameras (a
capture from a drone, an object on a table), a unit is taken as 1/30 of the bounding
box's diagonal.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import numpy as np

from .proxy import Proxy
from .scene import Scene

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


#: the most ground samples kept per view (every k-th of its ground band's pixels)
GROUND_SAMPLES_PER_VIEW = 2000


@dataclass(frozen=True)
class Ground:
    """What the cameras see at the bottom of their views (:data:`GROUND_BAND`): the
    median ``height`` of the cameras above it along ``scene.up`` and ``points`` on it
    (N, 3), at most :data:`GROUND_SAMPLES_PER_VIEW` a view, in scene units."""

    height: float
    points: np.ndarray


#: grounds already measured, per proxy object and set of cameras
_GROUNDS: weakref.WeakKeyDictionary[Proxy, dict[tuple, Ground | None]] = \
    weakref.WeakKeyDictionary()


def camera_height(scene: Scene) -> float | None:
    """Median height of the cameras above the proxy surface seen at the bottom of their
    views, along ``scene.up``, in scene units; None when fewer than a third of the views
    (and fewer than 3) see surface below themselves there."""
    ground = seen_ground(scene)
    return None if ground is None else ground.height


def seen_ground(scene: Scene) -> Ground | None:
    """The proxy surface the cameras see at the bottom of their views and their height
    above it (:class:`Ground`); None where :func:`camera_height` is. Remembered per proxy
    and cameras (every view of a relit scene asks)."""
    if not scene.has_proxy:
        return None
    up = np.array(scene.up, float)
    up = up / np.linalg.norm(up)
    key = (tuple(up.round(9)), tuple((v.id, *v.camera.center.round(9)) for v in scene.views))
    known = _GROUNDS.setdefault(scene.proxy, {})
    if key not in known:
        known[key] = _seen_ground(scene, up)
    return known[key]


def _seen_ground(scene: Scene, up: np.ndarray) -> Ground | None:
    heights, points = [], []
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
            step = math.ceil(len(X) / GROUND_SAMPLES_PER_VIEW)  # at most that many a view
            points.append(X[::step])
    if len(heights) < max(3, len(scene) / 3):
        return None
    return Ground(float(np.median(heights)), np.concatenate(points))


def scene_units(scene: Scene) -> Units:
    """The scene's metres per unit (see the module docstring)."""
    if scene.metric_scale:
        return Units(float(scene.metric_scale), "metric_scale")
    h = camera_height(scene)
    if h is not None:
        return Units(EYE_HEIGHT_M / h, "camera_height")
    return Units(30.0 / scene.extent(), "extent")
