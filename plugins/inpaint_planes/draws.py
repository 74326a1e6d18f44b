"""Choosing among RANSAC draws of the plane stage by photo-consistency (beyond the thesis).

The planes of 3.3.1 come from a random draw (the proxy's surface samples, RANSAC's
hypotheses). On a reconstructed proxy, draws whose planes look alike can still split the
images into zones (3.3.2) differently: on court32_rec, draws 2 and 3 give most of the
parked car's footprint to the walls instead of the ground, and single-draw runs with seeds
0-3 scored 14.5, 13.1, 9.0 and 10.5 dB (docs/benchmarks.md, issue 6, session 16). The
images show such a draw: the source pixels around the selection, carried through the plane
their view assigns them into the other views that see them, land on other colours when the
plane is not theirs. So the editor makes several draws and keeps the one that carries them
most consistently:

    score(draw) = mean over ring pixels p of view i and views j that see p's proxy point
                  (unoccluded, outside their targets) of |I_i(p) - I_j(C_j(X_p))|

(sRGB, channels averaged) with X_p the point of p's assigned plane on p's ray, or p's proxy
point where the draw assigns p no plane; a point carried outside view j counts
:data:`OUTSIDE`. View j sees the proxy point when its proxy depth there lies within alpha
(eq. 3.1's) of it along its ray: the pairs are the same for every draw, so a draw cannot
drop the pairs it carries badly. The ring is the source pixels within :data:`RING` of the
image width of the targets, at most :data:`SAMPLES` a view; the views are scored at
:data:`SCALE` of their resolution. Two passes through the executor, each view's image read
once in each: the rings of the views with targets (every draw's pixel-plane assignment, at
that scale), then every view against the rings of the views whose :data:`NEIGHBOURS`
nearest cameras it is among (the work stays linear in the views).

The score tells a draw that breaks the zones from one that does not; between good draws
it is no guide. With one draw each and PatchMatch's seed held (docs/benchmarks.md, issue
6, session 18): street31_rec's draws 1 and 4 score a fifth above the other six and lose
1.2-1.5 dB. On street16_rec4 the eight draws score within 0.0629-0.0638, and the two
that score highest have the two best PSNRs.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

import mvframe

from .assignment import Line3D, assign_view
from .planes import Plane
from .selection import dilate

#: resolution factor at which the views are scored
SCALE = 0.5
#: width of the ring of source pixels around the targets, as a share of the image width
RING = 0.04
#: the most ring pixels kept per view and draw
SAMPLES = 3000
#: the views a ring is scored in: the nearest cameras to its own, by centre
NEIGHBOURS = 12
#: the colour difference counted where a draw carries a pixel out of a view that sees it
OUTSIDE = 0.5


@dataclass(frozen=True)
class Draw:
    """One draw's planes and what the pixel-plane assignment needs of them."""

    planes: list[Plane]
    lines: list[Line3D]
    same: np.ndarray


@dataclass(frozen=True)
class _Ring:
    """A view's ring: the proxy points P (n, 3) of its pixels, their colours (n, 3), and
    each draw's points X (n, 3) for them."""

    vid: str
    proxy_points: np.ndarray
    colours: np.ndarray
    points: list[np.ndarray]


@dataclass(frozen=True)
class _Task:
    scene: mvframe.Scene
    vid: str
    mask: np.ndarray | None
    draws: list[Draw]
    alpha: float
    rings: list[_Ring] | None = None  # the second pass: the rings to score against


def _view_at_scale(scene: mvframe.Scene, vid: str, mask: np.ndarray | None):
    """The view's camera, proxy depth (0: empty), target and sRGB image at :data:`SCALE`."""
    import cv2

    view = scene.view(vid)
    cam = view.camera.scaled(SCALE)
    depth = scene.proxy.render_depth(cam)
    depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0)
    size = (cam.width, cam.height)
    image = cv2.resize(mvframe.imageio.linear_to_srgb(view.image()), size,
                       interpolation=cv2.INTER_AREA)
    if mask is None:
        target = np.zeros((cam.height, cam.width), bool)
    else:
        target = cv2.resize(mask.astype(np.float32), size, interpolation=cv2.INTER_AREA) > 0
    return cam, depth, target, image


def _ring(t: _Task) -> _Ring:
    """First pass: the ring pixels of one view with targets, their proxy points, and their
    points on each draw's planes (the proxy point where a draw assigns a pixel none)."""
    cam, depth, target, image = _view_at_scale(t.scene, t.vid, t.mask)
    around = dilate(target, max(2, round(RING * cam.width))) & ~target & (depth > 0)
    rows, cols = np.nonzero(around)
    keep = np.unique(np.linspace(0, len(rows) - 1, min(len(rows), SAMPLES)).astype(int)) \
        if len(rows) else np.zeros(0, int)
    rows, cols = rows[keep], cols[keep]
    uv = np.stack([cols + 0.5, rows + 0.5], -1).astype(np.float64)
    P = cam.unproject(uv, depth[rows, cols])
    origin, dirs = cam.rays(uv)
    points = []
    for draw in t.draws:
        label = assign_view(draw.planes, draw.lines, cam, depth, target, t.alpha,
                            same=draw.same).plane[rows, cols]
        X = P.copy()
        for k, plane in enumerate(draw.planes):
            on = label == k
            if on.any():
                s = plane.intersect_rays(origin, dirs[on])
                hit = np.isfinite(s)
                X[np.flatnonzero(on)[hit]] = origin + s[hit, None] * dirs[on][hit]
        points.append(X.astype(np.float32))
    return _Ring(t.vid, P.astype(np.float32), image[rows, cols].astype(np.float32), points)


def _score(t: _Task) -> np.ndarray:
    """Second pass: one view against the rings given: (draws, 2) sums of colour
    differences and counts. The pairs compared are the same for every draw: the ring
    pixels whose proxy point this view sees; a draw's point that falls outside the view
    counts :data:`OUTSIDE`."""
    cam, depth, target, image = _view_at_scale(t.scene, t.vid, t.mask)
    out = np.zeros((len(t.draws), 2))

    def pixel(X):
        uv, z = cam.project(X.astype(np.float64))
        inside = (z > 0) & cam.in_image(uv)
        col = np.clip(np.nan_to_num(uv[..., 0], nan=-1).astype(int), 0, cam.width - 1)
        row = np.clip(np.nan_to_num(uv[..., 1], nan=-1).astype(int), 0, cam.height - 1)
        return inside, row, col, z

    for ring in t.rings or []:
        inside, row, col, z = pixel(ring.proxy_points)
        d = depth[row, col]
        along = np.linalg.norm(ring.proxy_points - cam.center, axis=-1) / np.maximum(z, 1e-12)
        seen = inside & (d > 0) & ~target[row, col] & (np.abs(d - z) * along < t.alpha)
        if not seen.any():
            continue
        c0 = ring.colours[seen]
        for k, X in enumerate(ring.points):
            inside_k, row_k, col_k, _ = pixel(X[seen])
            diff = np.abs(image[row_k, col_k] - c0).mean(-1)
            out[k, 0] += np.where(inside_k, diff, OUTSIDE).sum()
            out[k, 1] += len(diff)
    return out


def photo_consistency(scene: mvframe.Scene, masks: Mapping[str, np.ndarray],
                      draws: list[Draw], alpha: float, ctx: mvframe.RunContext
                      ) -> np.ndarray:
    """Each draw's score (lower is more consistent; inf where no ring pixel was seen by
    another view), the mean colour difference of the module docstring."""
    with_targets = [vid for vid, m in masks.items() if m is not None and m.any()]
    # tasks built a window at a time (each carries its view's full-size mask); the rings
    # and scores they return are small
    rings = list(ctx.imap(_ring, (_Task(scene, vid, masks[vid], draws, alpha)
                                  for vid in with_targets), "inpaint plane draws",
                          total=len(with_targets)))
    ids = [v.id for v in scene.views]
    centres = np.array([v.camera.center for v in scene.views])
    seen_in: dict[str, list[_Ring]] = {vid: [] for vid in ids}
    for ring in rings:
        gap = np.linalg.norm(centres - centres[ids.index(ring.vid)], axis=1)
        near = [j for j in np.argsort(gap, kind="stable") if ids[j] != ring.vid]
        for j in near[:NEIGHBOURS]:
            seen_in[ids[j]].append(ring)
    scored = [vid for vid in ids if seen_in[vid]]
    parts = list(ctx.imap(_score, (_Task(scene, vid, masks.get(vid), draws, alpha, seen_in[vid])
                                   for vid in scored), "inpaint plane draws, scored",
                          total=len(scored)))
    total = np.sum(parts, axis=0) if parts else np.zeros((len(draws), 2))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(total[:, 1] > 0, total[:, 0] / total[:, 1], np.inf)
