"""One group's rectified inpainting (thesis 3.4.1.2-3.4.3): the cascade of resolution
levels, each resampled from the input images (EWA, source labelling, Poisson at seams)
and completed by PatchMatch, coarse to fine; then sampling back into the input views."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import mvframe

from . import labelling, patchmatch, poisson, resampling, selection
from .extents import Group, ViewData, cascade_levels
from .planes import Plane
from .rectify import RectifiedGrid
from .reproject import at_gain


@dataclass
class Level:
    """One cascade level: its grid, the completed image (h, w, 3) in sRGB encoding,
    ``sampled`` (h, w) pixels taken from input images, ``synthesised`` pixels made by
    PatchMatch, and ``inverse_area`` (h, w) of the chosen sources."""

    grid: RectifiedGrid
    image: np.ndarray
    sampled: np.ndarray
    synthesised: np.ndarray
    inverse_area: np.ndarray


@dataclass
class GroupResult:
    plane: int
    levels: list[Level]  # finest first
    target_extent: np.ndarray  # E_t (a0, b0, a1, b1)
    views: frozenset[str] = frozenset()  # the views whose target regions made the group


#: largest side of a rectified image in pixels (``--max-size``). 1536 in session 19, for
#: street16_rec4 (+0.50 dB); on two more 16-view streets it cost 0.44 and 0.30 dB, with
#: 1.9-2.4 times the memory and 1.75-1.94 times the time (docs/benchmarks.md, issue 6,
#: sessions 19-20)
MAX_SIZE = 768


@dataclass
class Settings:
    levels: int = 0  # 0: auto_levels
    max_size: int = MAX_SIZE
    gamma: float = 10.0
    patch_size: int = 7
    seed: int = 0
    metres_per_unit: float = 1.0  # D_M of eq. 3.8 is in metres
    texture: bool = True  # each level from its own PatchMatch pyramid, not the coarser fill
    alpha: float = 0.3  # off-plane threshold (scene units)


def _box_union(a, b):
    return np.concatenate([np.minimum(a[:2], b[:2]), np.maximum(a[2:], b[2:])])


def level_boxes(group: Group, finest: float, levels: int):
    """Target-extent boxes (a0, b0, a1, b1) of every level (finest first): level l covers
    the target pixels whose required level is at most l (region expansion of 3.4.1.2)."""
    ab = np.concatenate([r.ab for r in group.regions])
    fp = np.concatenate([r.footprint for r in group.regions])
    lev = cascade_levels(fp, finest, levels)
    boxes = []
    for level in range(levels):
        sel = lev <= level
        if not sel.any():
            boxes.append(None)
            continue
        boxes.append(np.concatenate([ab[sel].min(0), ab[sel].max(0)]))
    last = boxes[-1] if boxes[-1] is not None else group.target_extent
    boxes[-1] = _box_union(last, group.target_extent)
    return boxes, lev


#: most cascade levels ``auto_levels`` gives a group
MAX_AUTO_LEVELS = 8


def auto_levels(group: Group, quantile: float = 99.0, least: int = 3) -> int:
    """Levels enough for the group's target pixels (3.4.1.2: n levels, halving the
    resolution from P_min): from P_min to the ``quantile`` of their footprints (pixels at
    the horizon of a plane have unbounded ones), at least ``least`` (the coarser levels
    initialise the finer ones' PatchMatch), at most :data:`MAX_AUTO_LEVELS`.

    With a fixed three, the last level took every coarser pixel and its grid was capped
    by ``max_size`` over their box: in lund's view 20 the ground's footprints run from 3 mm
    (at the bottom of the view) to 0.3 m (down the street, 99th percentile), and the road where the
    car stood was read from a level of 0.045 units (about 44 cm) a pixel: a blurred
    patch."""
    fp = np.concatenate([r.footprint for r in group.regions])
    fp = fp[np.isfinite(fp) & (fp > 0)]
    if not len(fp) or not np.isfinite(group.finest) or group.finest <= 0:
        return least
    ratio = float(np.percentile(fp, quantile)) / group.finest
    return int(np.clip(np.ceil(np.log2(max(ratio, 1.0))) + 1, least, MAX_AUTO_LEVELS))


def level_pixel_size(finest: float, level: int, lo: np.ndarray, hi: np.ndarray,
                     max_size: int) -> float:
    """Pixel size of cascade level ``level`` over the box [lo, hi]: ``finest * 2**level``
    (eq. 3.7's P_min doubled per level), coarser where the grid would exceed ``max_size``
    pixels on a side.

    The cap is the level's own: a street's ground group spans tens of metres (the far
    views' target pixels land far behind the object), and capping its finest level by
    that global extent made the close views' fill a blurred upsampling (lund's road where
    the car stood: 0.046 units a pixel for target pixels whose footprints are 0.0007-0.010).
    With the cascade, the finest level covers only the target pixels that need it, a
    smaller box."""
    size = float(np.max(np.asarray(hi, float) - np.asarray(lo, float)))
    return max(finest * 2.0**level, size / max_size)


def _with_margin(box, group: Group):
    """A level's grid box: its target box plus the group's source margins (clipped to E_g)."""
    ge = group.global_extent
    size = box[2:] - box[:2]
    lo = np.maximum(box[:2] - 0.5 * size, ge[:2])
    hi = np.minimum(box[2:] + 0.5 * size, ge[2:])
    return lo, hi


def sample_sources(grid: RectifiedGrid, views: dict[str, ViewData], settings: Settings,
                   plane_index: int):
    """Candidate source colours (L, h, w, 3) (sRGB encoding; each view's brought to the
    cluster's common exposure, ``ViewData.exposure``), costs D_p (L, h, w) of eq. 3.8 (inf
    where a view cannot provide the pixel) and inverse areas (L, h, w).

    A view provides a grid pixel when the image pixel it lands on is a source pixel
    assigned to this plane (3.3.2) and not a target, and the proxy point there is within
    5 alpha of the plane point (not another object in front). Where the proxy has no depth
    at all (textureless road, a hole of the MVS), the pixel-plane assignment alone decides,
    inside the plane's support (:meth:`Plane.within_support`), with D_M taken as alpha: such
    samples are used where no view with depth provides the pixel."""
    h, w = grid.height, grid.width
    colours, costs, areas = [], [], []
    X = grid.world(grid.pixel_centres())
    support = grid.plane.within_support(X)
    for vd in views.values():
        cam = vd.camera
        uv, z = cam.project(X)
        inside = (z > 0) & cam.in_image(uv)
        if inside.mean() < 1e-4:
            continue
        col = np.clip(uv[..., 0].astype(int), 0, cam.width - 1)
        row = np.clip(uv[..., 1].astype(int), 0, cam.height - 1)
        d = vd.depth[row, col]
        # D_M: distance between the plane point and the proxy point seen through it
        dm = np.abs(z - d) / np.maximum(z, 1e-9) * np.linalg.norm(X - cam.center, axis=-1)
        # the thesis weighs D_M in the cost only; points far off the plane (another object
        # in front, > 5 alpha) are not the plane at all
        mine = inside & ~vd.target[row, col] & (vd.plane[row, col] == plane_index)
        no_depth = ~(np.isfinite(d) & (d > 0))
        ok = mine & ~no_depth & (dm < 5 * settings.alpha)
        free = mine & no_depth & support
        ok |= free
        dm = np.where(free, settings.alpha, dm)
        if not ok.any():
            continue
        H = grid.homography_to(cam)
        rows, cols = np.nonzero(ok)
        pts = np.stack([cols + 0.5, rows + 0.5], -1).astype(np.float64)
        coords, jac = resampling.homography_points(H, pts)
        img = vd.srgb()
        vals, inv = resampling.ewa_sample(img, coords[:, None], jac[:, None], mask=~vd.target)
        vals, inv = at_gain(vals[:, 0], vd.exposure), inv[:, 0]  # the common exposure
        good = np.isfinite(vals).all(-1)
        values = np.zeros((h, w, 3), np.float32)
        inv_area = np.full((h, w), np.inf, np.float32)
        keep = np.zeros((h, w), bool)
        values[rows[good], cols[good]] = vals[good]
        inv_area[rows[good], cols[good]] = inv[good]
        keep[rows[good], cols[good]] = True
        # eq. 3.8 (D_M in metres)
        cost = np.where(keep, inv_area + settings.gamma * dm * settings.metres_per_unit, np.inf)
        colours.append(values)
        costs.append(cost.astype(np.float32))
        areas.append(inv_area)
    if not colours:
        return (np.zeros((0, h, w, 3), np.float32), np.zeros((0, h, w), np.float32),
                np.zeros((0, h, w), np.float32))
    return np.stack(colours), np.stack(costs), np.stack(areas)


def target_coverage(grid: RectifiedGrid, views: dict[str, ViewData],
                    plane_index: int) -> tuple[np.ndarray, np.ndarray]:
    """Where the views' targets land on the grid: ``needed`` (h, w) bool, the grid pixels
    that some view's target pixel assigned to this plane sees (what the write-back will
    read), and A_t(I_min(t)) of eq. 3.15-3.16 (h, w), the smallest inverse area over the
    views in which the pixel lands in a target (where it will be reprojected)."""
    h, w = grid.height, grid.width
    X = grid.world(grid.pixel_centres())
    best = np.full((h, w), np.inf, np.float32)
    needed = np.zeros((h, w), bool)
    for vd in views.values():
        cam = vd.camera
        uv, z = cam.project(X)
        inside = (z > 0) & cam.in_image(uv)
        if not inside.any():
            continue
        col = np.clip(uv[..., 0].astype(int), 0, cam.width - 1)
        row = np.clip(uv[..., 1].astype(int), 0, cam.height - 1)
        tgt = inside & vd.target[row, col]
        if not tgt.any():
            continue
        needed |= tgt & (vd.plane[row, col] == plane_index)
        _, jac = resampling.homography_coords(grid.homography_to(cam), (h, w))
        with np.errstate(invalid="ignore"):  # NaN behind the camera, outside ``tgt``
            det = np.abs(np.linalg.det(jac))
        inv_area = 1.0 / np.maximum(np.nan_to_num(det, nan=0.0), 1e-12)
        best = np.where(tgt, np.minimum(best, inv_area), best)
    return needed, best


def inpaint_group(group: Group, planes: list[Plane], views: dict[str, ViewData],
                  settings: Settings) -> GroupResult:
    """Inpaint one group's rectified image, cascade level by level, coarse to fine."""
    plane = planes[group.plane]
    n_levels = settings.levels or auto_levels(group)
    boxes, _ = level_boxes(group, group.finest, n_levels)
    te = group.target_extent
    results: list[Level | None] = [None] * n_levels
    previous: Level | None = None
    for level in reversed(range(n_levels)):
        box = boxes[level]
        if box is None:
            continue
        lo, hi = _with_margin(box, group)
        grid = RectifiedGrid.covering(plane, lo, hi, level_pixel_size(
            group.finest, level, lo, hi, settings.max_size))
        if previous is not None and settings.texture and grid.same_as(previous.grid):
            # the coarser level's box and cap gave this level the same grid (both capped
            # by max_size over one box): the same sources, hole and PatchMatch seed would
            # give the same image again (street16_rec4 with max_size 768: 2 of 13 calls).
            # The level is left out: the write-back reads the coarser one for its pixels
            continue
        colours, costs, areas = sample_sources(grid, views, settings, group.plane)
        h, w = grid.height, grid.width
        if len(costs):
            labels = labelling.label_sources(costs, colours)
            lab = np.clip(labels, 0, None)
            rows, cols = np.indices((h, w))
            image = colours[lab, rows, cols]
            sampled = labels >= 0
            inv_area = np.where(sampled, areas[lab, rows, cols], np.inf)
            # a source's colours are zeros where it provides nothing: NaN there, so that
            # the seam guidance takes no gradient from a source beyond its own coverage
            # (with the zeros, a seam along a coverage edge took its gradient from 0)
            have = np.isfinite(costs)[..., None]
            image = poisson.blend_seams(image, labels, sources=np.where(have, colours, np.nan),
                                        band=16)
        else:
            image = np.zeros((h, w, 3), np.float32)
            sampled = np.zeros((h, w), bool)
            inv_area = np.full((h, w), np.inf, np.float32)
        # hole: pixels of the target extent that no view provides (the inpainting extent)
        ab = grid.plane.to_plane_coords(grid.world(grid.pixel_centres()))
        in_target = np.all((ab >= te[:2]) & (ab <= te[2:]), axis=-1)
        # ... that some view's target will read back: E_t is a box, and on a wide group
        # (a street's ground) much of it lies where no target lands, behind walls; filling
        # that too would make it the context of the fill that matters
        needed, a_t = target_coverage(grid, views, group.plane)
        hole = in_target & ~sampled & selection.dilate(needed, 2 * settings.patch_size)
        # 3.4.1.2 runs PatchMatch's coarse-to-fine upscaling through the cascade: each level
        # from the coarser level's fill (--no-texture). By default each level runs its own
        # pyramid from the line-aware start (eq. 3.12) instead, a measured departure: EM
        # from the resampled start at one resolution stays smooth (lund's road: blur where
        # the cobbles should go) and drifts (court32_rec: the wall behind the car came out
        # one flat brown; docs/benchmarks.md, session 17). The coarser fill is resampled
        # only where it is used: as that start, or where no patch fits (below)
        coarser = None
        if previous is not None and hole.any() and not settings.texture:
            coarser = resample_level(previous, grid)
        source = near_sources(hole, sampled)
        patch = _fitting_patch(source, settings.patch_size)
        # what is synthesised: the hole, where PatchMatch (or the coarser level) fills it;
        # nothing where no patch fits in the sampled pixels and there is no coarser level
        # (the hole stays empty, and the write-back leaves it to the membrane fill rather
        # than writing the empty image back as black)
        synthesised = np.zeros_like(hole)
        if hole.any() and patch:
            image = patchmatch.inpaint(
                image, hole, source=source, init=coarser,
                source_resolution=np.where(np.isfinite(inv_area), inv_area, 0).astype(
                    np.float32),
                target_resolution=np.nan_to_num(a_t, posinf=0).astype(np.float32),
                patch_size=patch, seed=settings.seed)
            synthesised = hole
        elif hole.any() and previous is not None:
            if coarser is None:
                coarser = resample_level(previous, grid)
            image = np.where(hole[..., None], coarser, image)
            synthesised = hole
        previous = results[level] = Level(grid, image.astype(np.float32), sampled,
                                          synthesised, inv_area.astype(np.float32))
    return GroupResult(group.plane, [r for r in results if r is not None], te,
                       frozenset(group.views))


def near_sources(hole: np.ndarray, sampled: np.ndarray, min_reach: int = 16) -> np.ndarray:
    """The sampled pixels PatchMatch may copy from: those within the hole's half-thickness
    (the largest distance of a hole pixel to its border, at least ``min_reach`` pixels)
    of the hole: L / 2 for a square hole of side L, the thesis's margin.

    E_g's source margins (3.4.1.1) make the sources the surroundings of what is inpainted:
    50 % of E_i's size on each side. E_i is one box per group, and a group can be a row of
    holes far apart (a street's parked cars, chained by regions that overlap): its margins
    then span the street, and the pavement hidden behind a car was filled from the sunlit
    road metres away. Here the margin is kept around the hole itself. A thinner band
    starves PatchMatch's coarse levels of source patches (half the half-thickness filled a
    test hole in a shadow with the sunlit colour beside it)."""
    import cv2

    if not hole.any():
        return sampled
    inner = cv2.distanceTransform(np.pad(hole, 1).astype(np.uint8), cv2.DIST_L2, 5)
    reach = max(float(inner.max()), float(min_reach))
    outer = cv2.distanceTransform((~hole).astype(np.uint8), cv2.DIST_L2, 5)
    return sampled & (outer <= reach)


def _fitting_patch(source: np.ndarray, patch: int) -> int:
    """The largest odd patch size <= ``patch`` (at least 3) with a patch fully inside the
    source, 0 when none fits (a level too coarse for its sources is then left to the next,
    finer level)."""
    import cv2

    for k in range(patch, 2, -2):
        inner = cv2.erode(source.astype(np.uint8), np.ones((k, k), np.uint8),
                          borderType=cv2.BORDER_CONSTANT, borderValue=0)
        if inner.any():
            return k
    return 0


def resample_level(level: Level, grid: RectifiedGrid) -> np.ndarray:
    """``level``'s image on another grid of the same plane (bilinear; for cascade
    initialisation)."""
    X = grid.world(grid.pixel_centres())
    xy = level.grid.grid_coords(X)
    return mvframe.geometry.bilinear_sample(level.image, xy)
