"""What to remove, as a bool mask per view (thesis 3.2.1, 3.6.1): the scene's ``remove``
layer, a 3D box or mesh in the proxy's frame turned into masks through the proxy with
visibility, or a mask drawn in one view lifted to 3D and reprojected into all views."""

from __future__ import annotations

from collections.abc import Iterator, Mapping, MutableMapping
from pathlib import Path

import numpy as np

import mvframe

#: proxy surface this close in front of a --select-box still counts as inside (metres)
BOX_TOLERANCE_M = 0.05
#: proxy surface this close to a --select-mesh is selected (metres)
MESH_TOLERANCE_M = 0.10
#: a lifted --mask selects proxy points this close to its own points (metres), or
#: LIFT_SPACINGS times the drawn mask's pixel spacing on the surface where that is larger
LIFT_TOLERANCE_M = 0.10
LIFT_SPACINGS = 1.5


class ViewMasks(MutableMapping[str, np.ndarray]):
    """Bool masks by view id, each kept as the bits of its bounding box (``np.packbits``):
    a selection over a 300-view capture holds a few megabytes, not 300 full-size arrays.
    Reading a view gives a new full-size (H, W) bool array; writing one stores a copy."""

    def __init__(self, items: Mapping[str, np.ndarray] | None = None):
        # view: (shape, bounding box r0 r1 c0 c1, the box's bits, selected pixels)
        self._store: dict[str, tuple[tuple[int, int], tuple[int, int, int, int], np.ndarray,
                                     int]] = {}
        for key, mask in (items or {}).items():
            self[key] = mask

    def __setitem__(self, key: str, mask: np.ndarray) -> None:
        m = np.asarray(mask, bool)
        if m.ndim != 2:
            raise ValueError(f"mask of view {key!r}: shape {m.shape}, not (H, W)")
        rows = np.flatnonzero(m.any(axis=1))
        if not len(rows):
            self._store[key] = (m.shape, (0, 0, 0, 0), np.zeros(0, np.uint8), 0)
            return
        cols = np.flatnonzero(m.any(axis=0))
        r0, r1, c0, c1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
        box = m[r0:r1, c0:c1]
        self._store[key] = (m.shape, (r0, r1, c0, c1), np.packbits(box),
                            int(np.count_nonzero(box)))

    def __getitem__(self, key: str) -> np.ndarray:
        shape, (r0, r1, c0, c1), bits, _ = self._store[key]
        out = np.zeros(shape, bool)
        if r1 > r0:
            n = (r1 - r0) * (c1 - c0)
            out[r0:r1, c0:c1] = np.unpackbits(bits, count=n).reshape(r1 - r0, c1 - c0)
        return out

    def __delitem__(self, key: str) -> None:
        del self._store[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._store)

    def __len__(self) -> int:
        return len(self._store)

    def count(self, key: str) -> int:
        """The selected pixels of a view, without unpacking it."""
        return self._store[key][3]

    def shape(self, key: str) -> tuple[int, int]:
        """The (H, W) of a view's mask, without unpacking it."""
        return self._store[key][0]

    @property
    def nbytes(self) -> int:
        """The bytes the masks take here."""
        return sum(entry[2].nbytes for entry in self._store.values())


def dilate(mask: np.ndarray, pixels: int) -> np.ndarray:
    """Binary dilation by a disc of radius ``pixels``."""
    if pixels <= 0 or not mask.any():
        return mask
    import cv2

    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * pixels + 1, 2 * pixels + 1))
    return cv2.dilate(mask.astype(np.uint8), k) > 0


def _proxy_points(scene: mvframe.Scene, view: mvframe.View, ctx: mvframe.RunContext):
    """World points (H, W, 3) of the proxy seen by a view (nan where empty)."""
    depth = ctx.buffers().get("depth", scene, view).data[..., 0]
    return mvframe.geometry.depth_to_points(view.camera.K, view.camera.R, view.camera.t,
                                            np.where(depth > 0, depth, np.nan))


def box_masks(scene: mvframe.Scene, box: tuple[float, ...], ctx: mvframe.RunContext,
              view_ids: list[str] | None = None) -> ViewMasks:
    """Per-view masks of what is seen inside the axis-aligned box (x0, y0, z0, x1, y1, z1),
    with visibility through the proxy: a pixel is selected when its ray enters the box
    before it meets the proxy (or meets none), as if the box were solid.

    That is the proxy surface inside the box (what a selection in the proxy picks, 3.6.1)
    and also, where the reconstruction missed the object (a car's specular paint leaves a
    hole that the fusion bridges with the road behind it), the pixels that look into the
    box through that hole: the object is removed whether or not the proxy has it. The
    box's empty corners are selected too, as a dilation would; parts of the box hidden
    behind proxy surface in front of it are not. A box around a camera would select all
    of its view: InputError."""
    lo = np.minimum(box[:3], box[3:]).astype(np.float64)
    hi = np.maximum(box[:3], box[3:]).astype(np.float64)
    views = [v for v in scene.views if view_ids is None or v.id in view_ids]
    inside = [v.id for v in views if np.all((v.camera.center >= lo)
                                            & (v.camera.center <= hi))]
    if inside:
        raise mvframe.InputError(
            f"--select-box: the box contains the camera of view {inside[0]!r}"
            + (f" and {len(inside) - 1} more" if len(inside) > 1 else "")
            + " (all of its pixels would be selected); make the box smaller")
    tol = mvframe.units.scene_units(scene)(BOX_TOLERANCE_M)
    out = ViewMasks()
    for v in views:
        o, d = v.camera.rays()
        # distance along each unit ray to the proxy point it sees (inf: none)
        t_proxy = np.linalg.norm(_proxy_points(scene, v, ctx) - o, axis=-1)
        t_proxy = np.where(np.isfinite(t_proxy), t_proxy, np.inf)
        d = np.where(np.abs(d) < 1e-12, 1e-12, d)  # rays parallel to a slab
        t0, t1 = (lo - o) / d, (hi - o) / d
        t_in = np.maximum(np.minimum(t0, t1).max(axis=-1), 0.0)
        t_out = np.maximum(t0, t1).min(axis=-1)
        out[v.id] = (t_out >= t_in) & (t_in <= t_proxy + tol)
    return out


def mesh_masks(scene: mvframe.Scene, mesh_path: Path, ctx: mvframe.RunContext,
               tolerance: float | None = None) -> ViewMasks:
    """Per-view masks of the proxy surface within ``tolerance`` (scene units; default
    :data:`MESH_TOLERANCE_M`) of a selection mesh (a closed mesh: points inside it are
    selected too)."""
    import trimesh

    try:
        m = trimesh.load(mesh_path, force="mesh", process=False)
    except Exception as exc:  # noqa: BLE001
        raise mvframe.InputError(f"--select-mesh {mesh_path}: cannot read ({exc})") from None
    if len(m.faces) == 0:
        raise mvframe.InputError(f"--select-mesh {mesh_path}: the mesh has no triangles")
    tol = tolerance if tolerance is not None else \
        mvframe.units.scene_units(scene)(MESH_TOLERANCE_M)
    # open3d's ray-casting scene gives the distance to the triangles and, for a closed
    # mesh, inside / outside by counting crossings (3 rays a point, for rays along edges);
    # float32 there, so coordinates are taken about the mesh's centre
    import open3d as o3d

    centre = m.vertices.mean(axis=0)
    rs = o3d.t.geometry.RaycastingScene()
    rs.add_triangles(o3d.core.Tensor((m.vertices - centre).astype(np.float32)),
                     o3d.core.Tensor(np.asarray(m.faces, np.uint32)))
    out = ViewMasks()
    for v in scene.views:
        X = _proxy_points(scene, v, ctx)
        ok = np.isfinite(X[..., 0])
        sel = np.zeros(ok.shape, bool)
        if ok.any():
            q = o3d.core.Tensor((X[ok] - centre).astype(np.float32))
            near = rs.compute_distance(q).numpy() < tol
            if m.is_watertight:
                near |= rs.compute_occupancy(q, nsamples=3).numpy() > 0
            sel[ok] = near
        out[v.id] = sel
    return out


def lifted_masks(scene: mvframe.Scene, view_id: str, mask: np.ndarray,
                 ctx: mvframe.RunContext, tolerance: float | None = None
                 ) -> ViewMasks:
    """A mask drawn in one view, lifted to 3D through the proxy and reprojected: a pixel of
    another view is selected when its proxy point lies within ``tolerance`` of a lifted
    point (so occluded parts of the object are not selected). ``tolerance`` is in scene
    units; by default :data:`LIFT_TOLERANCE_M`, or :data:`LIFT_SPACINGS` times the median
    distance between the lifted points of neighbouring pixels where that is larger (a
    mask drawn in a far view samples the surface sparsely)."""
    from scipy.spatial import cKDTree

    src = scene.view(view_id)
    if mask.shape != (src.camera.height, src.camera.width):
        raise mvframe.InputError(f"--mask: size {mask.shape[::-1]} differs from view "
                                 f"{view_id!r} ({src.camera.width}x{src.camera.height})")
    X = _proxy_points(scene, src, ctx)
    lifted = mask & np.isfinite(X[..., 0])
    pts = X[lifted]
    if len(pts) == 0:
        raise mvframe.InputError(f"--mask: the mask covers no proxy surface in view "
                                 f"{view_id!r}")
    if tolerance is None:
        steps = [np.linalg.norm(X[:, 1:] - X[:, :-1], axis=-1)[lifted[:, 1:] & lifted[:, :-1]],
                 np.linalg.norm(X[1:] - X[:-1], axis=-1)[lifted[1:] & lifted[:-1]]]
        steps = np.concatenate(steps)
        spacing = float(np.median(steps)) if len(steps) else 0.0
        tolerance = max(mvframe.units.scene_units(scene)(LIFT_TOLERANCE_M),
                        LIFT_SPACINGS * spacing)
    tol = tolerance
    tree = cKDTree(pts)
    out = ViewMasks({view_id: mask})
    for v in scene.views:
        if v.id == view_id:
            continue
        Y = _proxy_points(scene, v, ctx)
        ok = np.isfinite(Y[..., 0])
        sel = np.zeros(ok.shape, bool)
        if ok.any():
            d, _ = tree.query(Y[ok], distance_upper_bound=tol)
            sel[ok] = np.isfinite(d)
        out[v.id] = sel
    return out


def layer_masks(scene: mvframe.Scene, layer: str, pixels: int = 0) -> ViewMasks:
    """The existing mask layer of every view that has it, dilated by ``pixels``; one view
    is read at a time."""
    out = ViewMasks()
    for v in scene.views:
        if (m := v.mask(layer)) is not None:
            out[v.id] = dilate(m, pixels)
    return out
