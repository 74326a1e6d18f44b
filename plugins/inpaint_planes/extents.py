"""Inpainting, target and global extents and the cascade of resolutions (thesis 3.4.1).

Each view's target pixels are split by plane (the assignment of 3.3.2) and placed on their
plane by ray casting. A target pixel seen unoccluded, outside the targets, by another view
can be filled by reprojection (P_r); the others must be synthesised (P_i). Regions of
different views overlapping by more than 20 % on the plane form a group; a group's
inpainting extent E_i bounds its P_i, the target extent E_t adds its P_r, and the global
extent E_g adds source margins of 50 % of E_i's size on each side. The required
resolution of every target pixel comes from the directional derivatives of eq. 3.7.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

import mvframe

from .planes import Plane
from .rectify import footprint, rays_to_plane


@dataclass
class Region:
    """Target pixels of one view on one plane (one connected component).

    ``pixels`` (N, 2) int (column, row); ``ab`` (N, 2) their plane coordinates;
    ``reprojectable`` (N,) bool: seen by another view outside its targets (P_r);
    ``footprint`` (N,) world size of a pixel there (eq. 3.7).
    """

    view: str
    plane: int
    pixels: np.ndarray
    ab: np.ndarray
    reprojectable: np.ndarray
    footprint: np.ndarray


@dataclass
class Group:
    """Regions inpainted together in one rectified image of ``plane``; boxes are
    (a0, b0, a1, b1) in plane coordinates."""

    plane: int
    regions: list[Region] = field(default_factory=list)
    inpainting_extent: np.ndarray | None = None  # E_i
    target_extent: np.ndarray | None = None  # E_t
    global_extent: np.ndarray | None = None  # E_g
    finest: float = np.inf  # P_min of eq. 3.7

    @property
    def views(self) -> list[str]:
        return sorted({r.view for r in self.regions})


@dataclass
class ViewData:
    """What the stages need of a view in the cluster being inpainted: camera, proxy depth
    (0: empty), target mask, plane labels, and the image in sRGB encoding, decoded on first
    use and kept for the cluster (every group and level samples it; clusters bound how
    many views are held); ``exposure`` (3,), linear, how much brighter the view shows the
    scene than the cluster's common exposure, in which the rectified planes sample it
    (reproject.view_exposures; None: as it is)."""

    camera: mvframe.Camera
    depth: np.ndarray
    target: np.ndarray
    plane: np.ndarray
    view: mvframe.View | None = None
    exposure: np.ndarray | None = None
    _srgb: np.ndarray | None = field(default=None, repr=False)

    def srgb(self) -> np.ndarray:
        """The view's image, sRGB-encoded (H, W, 3) float32."""
        if self._srgb is None:
            assert self.view is not None
            self._srgb = _srgb_of(self.view)
        return self._srgb

    def __getstate__(self) -> dict:
        # a task sent to a process or a Ray worker carries the view (its file), not the
        # image decoded here: the worker decodes it where it is used
        state = self.__dict__.copy()
        if self.view is not None:
            state["_srgb"] = None
        return state

    def image_reader(self) -> SrgbReader:
        """:meth:`srgb` as a callable that is light to pickle (:class:`SrgbReader`)."""
        return SrgbReader(self)


class SrgbReader:
    """A view's sRGB image, fetched when called: the :class:`ViewData`'s decoded copy in
    this process; pickled (a task for a process or a Ray worker), only the view, without
    the ViewData's depth, target and plane arrays, decoded by the worker when used."""

    def __init__(self, vd: ViewData):
        self._vd: ViewData | None = vd
        self._view = vd.view
        self._srgb: np.ndarray | None = None

    def __call__(self) -> np.ndarray:
        if self._vd is not None:
            return self._vd.srgb()
        if self._srgb is None:
            assert self._view is not None
            self._srgb = _srgb_of(self._view)
        return self._srgb

    def __getstate__(self) -> dict:
        if self._view is None:  # nothing on disk to read it from: the pixels travel
            return self.__dict__.copy()
        return {"_vd": None, "_view": self._view, "_srgb": None}


def _srgb_of(view: mvframe.View) -> np.ndarray:
    return mvframe.imageio.linear_to_srgb(view.image())


def reprojectable(X: np.ndarray, here: str, views: dict[str, ViewData],
                  rel_tol: float = 0.02, alpha: float = 0.0) -> np.ndarray:
    """Whether plane points X (N, 3) are seen by some other view: in its image, outside its
    target, and the proxy there lies at the point's depth, within ``rel_tol`` of it or
    ``alpha`` (the plane-merging distance of eq. 3.1), whichever is larger."""
    ok = np.zeros(len(X), bool)
    for vid, vd in views.items():
        if vid == here or ok.all():
            continue
        cam = vd.camera
        uv, z = cam.project(X)
        inside = (z > 0) & cam.in_image(uv)
        if not inside.any():
            continue
        idx = np.flatnonzero(inside & ~ok)
        col = uv[idx, 0].astype(int)
        row = uv[idx, 1].astype(int)
        d = vd.depth[row, col]
        tol = np.maximum(rel_tol * z[idx], alpha)
        seen = (~vd.target[row, col]) & (d > 0) & (np.abs(d - z[idx]) < tol)
        ok[idx[seen]] = True
    return ok


def find_regions(view_id: str, views: dict[str, ViewData], planes: list[Plane],
                 min_pixels: int = 20, alpha: float = 0.0) -> list[Region]:
    """The target regions of one view, per plane and connected component."""
    import cv2

    vd = views[view_id]
    cam = vd.camera
    out = []
    for pi in np.unique(vd.plane[vd.target]):
        if pi < 0:
            continue
        m = (vd.target & (vd.plane == pi)).astype(np.uint8)
        n, comp = cv2.connectedComponents(m, connectivity=8)
        for c in range(1, n):
            rows, cols = np.nonzero(comp == c)
            if len(rows) < min_pixels:
                continue
            uv = np.stack([cols + 0.5, rows + 0.5], -1)
            X = rays_to_plane(cam, planes[pi], uv)
            good = np.isfinite(X[:, 0])
            # a plane point beyond anything the proxy shows is not where the pixel looks
            # (rays grazing the plane); such pixels are left to the membrane fill
            far = 1.5 * float(vd.depth.max())
            good &= np.linalg.norm(np.nan_to_num(X) - cam.center, axis=1) < far
            if good.sum() < min_pixels:
                continue
            X, uv = X[good], uv[good]
            out.append(Region(
                view=view_id, plane=int(pi), pixels=np.stack([cols[good], rows[good]], -1),
                ab=planes[pi].to_plane_coords(X),
                reprojectable=reprojectable(X, view_id, views, alpha=alpha),
                footprint=footprint(cam, planes[pi], uv)))
    return out


def _cells(ab: np.ndarray, cell: float) -> set[tuple[int, int]]:
    return set(map(tuple, np.unique(np.floor(ab / cell).astype(np.int64), axis=0)))


def group_regions(regions: list[Region], cell: float, overlap: float = 0.2) -> list[Group]:
    """Union of regions (same plane, different views) whose to-inpaint parts overlap by
    more than ``overlap`` of the smaller one, rasterised on the plane with ``cell``."""
    n = len(regions)
    parent = list(range(n))

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    cells = []
    for r in regions:
        part = r.ab[~r.reprojectable] if (~r.reprojectable).any() else r.ab
        cells.append(_cells(part, cell))
    for i in range(n):
        for j in range(i + 1, n):
            if regions[i].plane != regions[j].plane:
                continue
            a, b = cells[i], cells[j]
            inter = len(a & b)
            if inter and inter > overlap * min(len(a), len(b)):
                parent[find(i)] = find(j)
    groups: dict[int, Group] = {}
    for i, r in enumerate(regions):
        g = groups.setdefault(find(i), Group(plane=r.plane))
        g.regions.append(r)
    return list(groups.values())


def _box(ab: np.ndarray) -> np.ndarray:
    return np.concatenate([ab.min(axis=0), ab.max(axis=0)])


def set_extents(groups: list[Group], planes: list[Plane], source_margin: float = 0.5,
                centres: np.ndarray | None = None) -> None:
    """E_i, E_t, E_g and P_min of every group (3.4.1.1-3.4.1.2).

    E_g stays within the plane's support: the box of its inliers, and for the ground also
    the camera ``centres`` (N, 3) it runs on under (the MVS leaves dark road without depth,
    so the ground's inliers alone can stop short of the road in front of the cameras).
    """
    for g in groups:
        ab_all = np.concatenate([r.ab for r in g.regions])
        ab_i = np.concatenate([r.ab[~r.reprojectable] for r in g.regions])
        g.finest = float(np.nanmin(np.concatenate([r.footprint for r in g.regions])))
        g.target_extent = _box(ab_all)
        g.inpainting_extent = _box(ab_i) if len(ab_i) else None
        # source margins: 50 % of the inpainting region's size on each side; where the
        # plane's support ends on one side, the other side gets the rest
        core = g.inpainting_extent if g.inpainting_extent is not None else g.target_extent
        size = np.maximum(core[2:] - core[:2], 4 * g.finest)
        plane = planes[g.plane]
        on_plane = plane.to_plane_coords(plane.points)
        if plane.is_ground and centres is not None and len(centres):
            on_plane = np.concatenate([on_plane, plane.to_plane_coords(np.asarray(centres))])
        support = _box(on_plane)
        lo = g.target_extent[:2] - source_margin * size
        hi = g.target_extent[2:] + source_margin * size
        short_lo = np.maximum(support[:2] - lo, 0)
        short_hi = np.maximum(hi - support[2:], 0)
        lo = np.maximum(lo - short_hi, np.minimum(support[:2], g.target_extent[:2]))
        hi = np.minimum(hi + short_lo, np.maximum(support[2:], g.target_extent[2:]))
        g.global_extent = np.concatenate([lo, hi])


def cascade_levels(footprints: np.ndarray, finest: float, levels: int) -> np.ndarray:
    """Level of each pixel: 0 where the footprint is within [P_min, 2 P_min), 1 within
    [2 P_min, 4 P_min), ... clipped to ``levels - 1`` (3.4.1.2)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        lev = np.floor(np.log2(np.maximum(footprints / finest, 1.0)))
    return np.clip(np.nan_to_num(lev, nan=levels - 1), 0, levels - 1).astype(int)
