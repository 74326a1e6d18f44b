"""The inpainted proxy (thesis 3.4.3.3): remove the removed objects' vertices from the
mesh (by 3.4.3.3's rule or by a vote, :func:`kept_faces`), then fill the holes with the
planes of the rectified images (a vertex every 10 rectified pixels)."""

from __future__ import annotations

from typing import Literal

import numpy as np

import mvframe

from .planes import Plane

#: most vertices on a side of a hole-filling plane patch
MAX_PATCH_SIDE = 512

#: how the cleaning decides that a proxy vertex belongs to the removed objects
Cleaning = Literal["vote", "visible"]


def clean_proxy(scene: mvframe.Scene, masks: dict[str, np.ndarray], ctx: mvframe.RunContext,
                rel_tol: float = 0.02, rule: Cleaning = "vote") -> mvframe.Proxy:
    """The proxy without the selected objects (see :func:`kept_faces`)."""
    return submesh(scene.proxy, kept_faces(scene, masks, ctx, rel_tol, rule))


def submesh(proxy: mvframe.Proxy, keep: np.ndarray) -> mvframe.Proxy:
    """The faces of ``proxy`` where ``keep`` (bool, per face), with their attributes."""
    V = proxy.vertices
    used = np.unique(proxy.faces[keep])
    remap = np.full(len(V), -1, np.int64)
    remap[used] = np.arange(len(used))
    extra = {k: getattr(proxy, k)[used] for k in ("vertex_colors", "albedo", "confidence")
             if getattr(proxy, k) is not None}
    return mvframe.Proxy(V[used], remap[proxy.faces[keep]], **extra)


def kept_faces(scene: mvframe.Scene, masks: dict[str, np.ndarray], ctx: mvframe.RunContext,
               rel_tol: float = 0.02, rule: Cleaning = "vote") -> np.ndarray:
    """Which faces of the proxy the cleaning keeps (bool, per face).

    A vertex counts, over the views, how often it is the visible surface (unoccluded on
    the proxy) inside a target and how often outside one. ``"visible"`` is 3.4.3.3's rule:
    a vertex seen in some target and never outside one is removed with its triangles.
    ``"vote"`` (the default) removes it when it is seen inside targets more often than
    outside: on an MVS proxy an object's own vertices are "seen outside" its masks where
    its surface is fattened past the silhouette or where the proxy lacks what hides it
    (court32_rec's person, by a tree trunk the proxy lacks: kept by the thesis's rule,
    it lent the trunk's colours to the person's outline in every view).
    """
    proxy = scene.proxy
    V = proxy.vertices
    inside_n = np.zeros(len(V), np.int32)
    outside_n = np.zeros(len(V), np.int32)
    for view in scene.views:
        cam = view.camera
        uv, z = cam.project(V)
        inside = (z > 0) & cam.in_image(uv)
        if not inside.any():
            continue
        depth = ctx.buffers().get("depth", scene, view).data[..., 0]
        idx = np.flatnonzero(inside)
        col = uv[idx, 0].astype(int)
        row = uv[idx, 1].astype(int)
        seen = np.abs(depth[row, col] - z[idx]) < rel_tol * z[idx]
        idx, col, row = idx[seen], col[seen], row[seen]
        m = masks.get(view.id)
        tgt = m[row, col] if m is not None else np.zeros(len(idx), bool)
        inside_n[idx[tgt]] += 1
        outside_n[idx[~tgt]] += 1
    if rule == "visible":
        invalid = (inside_n > 0) & (outside_n == 0)
    elif rule == "vote":
        invalid = (inside_n > 0) & (outside_n < inside_n)
    else:
        raise ValueError(f"cleaning rule {rule!r}: expected 'vote' or 'visible'")
    return ~invalid[proxy.faces].any(axis=1)


def plane_patch(plane: Plane, box: np.ndarray, spacing: float):
    """A grid mesh (vertices (N, 3), faces (M, 3)) on ``plane`` over the plane-coordinate
    box (a0, b0, a1, b1), one vertex every ``spacing``, faces oriented along the normal."""
    na = max(2, int(np.ceil((box[2] - box[0]) / spacing)) + 1)
    nb = max(2, int(np.ceil((box[3] - box[1]) / spacing)) + 1)
    a = np.linspace(box[0], box[2], na)
    b = np.linspace(box[1], box[3], nb)
    aa, bb = np.meshgrid(a, b)
    V = plane.from_plane_coords(np.stack([aa, bb], -1).reshape(-1, 2))
    i = np.arange(na * nb).reshape(nb, na)
    q0, q1, q2, q3 = i[:-1, :-1], i[:-1, 1:], i[1:, 1:], i[1:, :-1]
    F = np.concatenate([np.stack([q0, q1, q2], -1).reshape(-1, 3),
                        np.stack([q0, q2, q3], -1).reshape(-1, 3)])
    return V, F


def fill_holes(proxy: mvframe.Proxy, planes: list[Plane], results) -> mvframe.Proxy:
    """Add, for every inpainted group, a plane mesh over its target extent (where the
    cleaned proxy has its hole), a vertex every 10 pixels of its finest level, at most
    :data:`MAX_PATCH_SIDE` vertices a side (a target extent reaching far along a plane seen
    at a grazing angle is many times the finest level's box)."""
    Vs, Fs = [proxy.vertices], [proxy.faces]
    off = len(proxy.vertices)
    for res in results:
        side = float(np.max(res.target_extent[2:] - res.target_extent[:2]))
        spacing = max(10 * res.levels[0].grid.pixel_size, side / MAX_PATCH_SIDE)
        V, F = plane_patch(planes[res.plane], res.target_extent, spacing)
        Vs.append(V)
        Fs.append(F + off)
        off += len(V)
    if len(Vs) == 1:
        return proxy
    n_new = off - len(proxy.vertices)

    def pad(a, fill):
        if a is None:
            return None
        return np.concatenate([a, np.full((n_new,) + a.shape[1:], fill, a.dtype)])

    return mvframe.Proxy(np.concatenate(Vs), np.concatenate(Fs),
                         vertex_colors=pad(proxy.vertex_colors, 0.5),
                         albedo=pad(proxy.albedo, 0.5), confidence=pad(proxy.confidence, 0.5))
