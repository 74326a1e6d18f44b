"""Pixel-plane assignment through plane-intersection zones (thesis 3.3.2, eq. 3.4-3.6).

The intersection lines of the scene's planes, reprojected into an image, cut it into a
few zones, each identified by a bitwise code (one bit per line: which side of it a pixel
lies on). Each zone gets one plane by minimising eq. 3.6 with a greedy depth-first search
in the tree of labellings, so plane boundaries follow the exact intersection lines.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import mvframe

from .planes import Plane


@dataclass
class Line3D:
    """Intersection line of planes ``a`` and ``b``: ``point + s * direction``."""

    a: int
    b: int
    point: np.ndarray
    direction: np.ndarray


@dataclass
class Assignment:
    """Result for one view: ``plane`` (H, W) int plane index per pixel (-1: none),
    ``zones`` (H, W) int zone index, ``zone_plane`` (Z,) the label of each zone, the
    ``energy`` of eq. 3.6 and the lines that cut the image."""

    plane: np.ndarray
    zones: np.ndarray
    zone_plane: np.ndarray
    energy: float
    lines: list[Line3D]


def _meeting_lines(planes: list[Plane], near: float, max_points: int, seed: int):
    """(i, j, Line3D) for every plane pair, not exactly parallel, whose intersection line
    passes within ``near`` of both planes' inlier points (where the two really meet)."""
    rng = np.random.default_rng(seed)
    sub = []
    for p in planes:
        pts = p.points
        if len(pts) > max_points:
            pts = pts[rng.choice(len(pts), max_points, replace=False)]
        sub.append(pts)
    out = []
    for i in range(len(planes)):
        for j in range(i + 1, len(planes)):
            ni, nj = planes[i].normal, planes[j].normal
            direction = np.cross(ni, nj)
            if np.linalg.norm(direction) < 1e-6:
                continue
            direction /= np.linalg.norm(direction)
            A = np.stack([ni, nj, direction])
            point = np.linalg.solve(A, [planes[i].d, planes[j].d, 0.0])

            def gap(pts, point=point, direction=direction):
                r = pts - point
                return np.linalg.norm(r - np.outer(r @ direction, direction), axis=1).min()

            if gap(sub[i]) < near and gap(sub[j]) < near:
                out.append((i, j, Line3D(i, j, point, direction)))
    return out


def lines_and_bends(planes: list[Plane], near: float, parallel_degrees: float = 15.0,
                    max_points: int = 4000, seed: int = 0) -> tuple[list[Line3D], np.ndarray]:
    """The intersection lines that cut the images, and which planes stand in for each
    other, from one pass over the plane pairs that meet (:func:`_meeting_lines`: the line
    passes within ``near`` of both planes' inlier points, so planes that never meet in the
    scene do not cut images needlessly).

    ``lines``: the meeting lines of pairs that are not near-parallel. ``same`` (P, P)
    bool: each plane itself, and near-parallel planes that meet (one facade that bends by
    less than ``parallel_degrees``, which eq. 3.4 already counts as one). Their common
    line is not drawn (it would cut a wall into slivers), but each cuts the ground along
    its own line; where the two ground lines cross in an image, the strict C(z_i, z_j) of
    eq. 3.5 leaves only the ground for the zone above both (street16: every pixel of every
    view on the ground). :func:`assign_view` lets such planes stand in for each other in
    C. Parallel planes that do not meet (the two sides of a street, walls metres apart)
    stay distinct.
    """
    cos_par = np.cos(np.radians(parallel_degrees))
    lines = []
    same = np.eye(len(planes), dtype=bool)
    for i, j, ln in _meeting_lines(planes, near, max_points, seed):
        if abs(planes[i].normal @ planes[j].normal) <= cos_par:
            lines.append(ln)
        else:
            same[i, j] = same[j, i] = True
    return lines, same


def image_line(camera: mvframe.Camera, line: Line3D) -> np.ndarray:
    """The homogeneous 2D line (3,) of a 3D line seen by ``camera`` (pixel-centre
    coordinates): the cross product of the images of two of its points."""
    P = camera.K @ np.hstack([camera.R, camera.t[:, None]])
    p1 = P @ np.append(line.point, 1.0)
    p2 = P @ np.append(line.point + line.direction, 1.0)
    l = np.cross(p1, p2)
    n = np.linalg.norm(l[:2])
    return l / n if n > 0 else l


def zone_codes(camera: mvframe.Camera, lines: list[Line3D]):
    """Bitwise zone codes (H, W) int64 (bit k: side of line k) for the lines that cross
    the image, and the list of those lines."""
    w, h = camera.width, camera.height
    corners = np.array([[0, 0, 1], [w, 0, 1], [0, h, 1], [w, h, 1]], float)
    crossing = []
    for ln in lines:
        l = image_line(camera, ln)
        s = corners @ l
        if s.min() < 0 < s.max():
            crossing.append((ln, l))
    crossing = crossing[:62]
    u = np.arange(w) + 0.5
    v = np.arange(h) + 0.5
    code = np.zeros((h, w), dtype=np.int64)
    for k, (_, l) in enumerate(crossing):
        side = (l[0] * u[None, :] + l[1] * v[:, None] + l[2]) > 0
        code |= side.astype(np.int64) << k
    return code, [c[0] for c in crossing]


def pixel_planes(planes: list[Plane], camera: mvframe.Camera, depth: np.ndarray,
                 tolerance: float) -> np.ndarray:
    """Closest plane (H, W) int of each pixel's proxy point, -1 where the proxy is not hit
    or no plane lies within ``tolerance`` (the noisy association of Fig. 3.4)."""
    h, w = depth.shape
    uv = np.stack(np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5), -1)
    valid = depth > 0
    X = camera.unproject(uv[valid], depth[valid].astype(np.float64))
    out = np.full((h, w), -1, dtype=np.int32)
    if not planes or not valid.any():
        return out
    dist = np.abs(np.stack([p.distance(X) for p in planes], axis=1))
    best = dist.argmin(axis=1)
    ok = dist[np.arange(len(best)), best] < tolerance
    out[valid] = np.where(ok, best, -1)
    return out


def first_hit_shares(planes: list[Plane], camera: mvframe.Camera, zones: np.ndarray,
                     nz: int, stride: int = 4) -> np.ndarray:
    """(Z, P): the share of each zone's pixels (every ``stride``-th row and column) whose
    ray meets plane P first within its support (:meth:`Plane.within_support`): where the
    proxy says nothing, the plane a pixel would see were the planes all there is."""
    sub = zones[stride // 2::stride, stride // 2::stride]
    rows, cols = np.indices(sub.shape) * stride + stride // 2
    uv = np.stack([cols.ravel() + 0.5, rows.ravel() + 0.5], -1).astype(np.float64)
    origin = camera.center
    dirs = camera.unproject(uv, np.ones(len(uv))) - origin
    s = np.stack([p.intersect_rays(origin, dirs) for p in planes], 1)  # (N, P)
    for k, p in enumerate(planes):
        hit = np.isfinite(s[:, k])
        if hit.any():
            inside = p.within_support(origin + dirs[hit] * s[hit, k, None])
            s[np.flatnonzero(hit)[~inside], k] = np.inf
    first = np.where(np.isfinite(s).any(1), s.argmin(1), -1)
    z = sub.ravel()
    shares = np.zeros((nz, len(planes)))
    ok = first >= 0
    np.add.at(shares, (z[ok], first[ok]), 1.0)
    return shares / np.maximum(np.bincount(z, minlength=nz), 1)[:, None]


def assign_view(planes: list[Plane], lines: list[Line3D], camera: mvframe.Camera,
                depth: np.ndarray, target: np.ndarray, tolerance: float,
                parallel_degrees: float = 15.0, node_budget: int = 20000,
                same: np.ndarray | None = None) -> Assignment:
    """Assign every pixel of one view to a plane (eq. 3.4-3.6).

    ``depth`` (H, W) proxy z-depth (0: empty), ``target`` (H, W) bool pixels to inpaint
    (excluded from the compactness counts: only source pixels vote); ``same`` (P, P) bool
    planes that stand in for each other in eq. 3.5's C (:func:`lines_and_bends`;
    default: none).
    """
    h, w = depth.shape
    code, crossing = zone_codes(camera, lines)
    codes, zones = np.unique(code.ravel(), return_inverse=True)
    zones = zones.reshape(h, w).astype(np.int32)
    nz, npl = len(codes), len(planes)
    if npl == 0:
        return Assignment(np.full((h, w), -1, np.int32), zones, np.full(nz, -1), 0.0, crossing)
    assoc = pixel_planes(planes, camera, depth, tolerance)
    assoc[target] = -1
    # P_N(z, pi): pixels of zone z associated to pi or to any plane parallel to it (eq. 3.4)
    counts = np.zeros((nz, npl))
    ok = assoc >= 0
    np.add.at(counts, (zones[ok], assoc[ok]), 1)
    normals = np.array([p.normal for p in planes])
    parallel = np.abs(normals @ normals.T) > np.cos(np.radians(parallel_degrees))
    PN = counts @ parallel.T.astype(float)
    e_z = PN.max(axis=1, keepdims=True) - PN  # (Z, planes): eq. 3.4 for every label
    # eq. 3.4 ties parallel planes (a facade and a setback 0.4 m before it get the same
    # P_N): among them the plane with more pixels of its own wins; zones where the votes
    # still tie (none at all: textureless ground without MVS depth, a zone that is mostly
    # target) go to the plane their rays meet first. The two terms together stay below
    # one vote, so that P_N decides before them; the own votes weigh twice the first hit
    own = counts / np.maximum(counts.max(axis=1, keepdims=True), 1.0)
    e_z = (e_z + 0.5 * (1.0 - own)
           + 0.25 * (1.0 - first_hit_shares(planes, camera, zones, nz)))

    # connected zones: adjacent pixels whose codes differ by exactly one bit (eq. 3.5),
    # constrained only where the line they share is seen there (:func:`line_seen`)
    allowed: dict[tuple[int, int], set[int]] = {}
    # C(z_i, z_j) of each crossing line: its two planes, and those standing in for them
    own = [{ln.a, ln.b} if same is None
           else set(np.flatnonzero(same[ln.a] | same[ln.b]).tolist()) for ln in crossing]
    yy, xx = np.indices((h, w)).astype(np.float64)
    for a, b, py, px in ((zones[:, :-1], zones[:, 1:], yy[:, :-1], xx[:, :-1] + 0.5),
                         (zones[:-1, :], zones[1:, :], yy[:-1, :] + 0.5, xx[:-1, :])):
        diff = a != b
        uv = np.stack([px[diff] + 0.5, py[diff] + 0.5], -1)
        pairs, inverse = np.unique(np.stack([np.minimum(a[diff], b[diff]),
                                             np.maximum(a[diff], b[diff])], 1), axis=0,
                                   return_inverse=True)
        inverse = inverse.ravel()
        for q, (zi, zj) in enumerate(pairs):
            x = int(codes[zi] ^ codes[zj])
            if x and x & (x - 1) == 0:
                k = x.bit_length() - 1
                if line_seen(camera, crossing[k], uv[inverse == q], planes,
                             skip=own[k]).mean() <= 0.5:
                    continue
                allowed[(int(zi), int(zj))] = own[k]
    neighbours: dict[int, list[tuple[int, set[int]]]] = {z: [] for z in range(nz)}
    for (zi, zj), C in allowed.items():
        neighbours[zi].append((zj, C))
        neighbours[zj].append((zi, C))

    labels, energy = _greedy_search(e_z, neighbours, node_budget)
    if labels is None:  # no labelling satisfies every intersection within the budget
        labels, energy = _soft_labelling(e_z, neighbours)
    plane = np.asarray(labels, dtype=np.int32)[zones]
    return Assignment(plane, zones, np.asarray(labels), energy, crossing)


def line_seen(camera: mvframe.Camera, line: Line3D, uv: np.ndarray,
              planes: list[Plane], skip: set[int] | None = None) -> np.ndarray:
    """(N,) bool: whether the pixels uv (N, 2) on the image of ``line`` see it: the point
    of the 3D line nearest each pixel's ray is in front of the camera and no other plane
    is met before it on the ray within its support. ``skip``: the planes that are the
    line's own (default: its two; with :func:`lines_and_bends`' ``same``, also those that
    stand in for them, a bend of the same facade in front of the line).

    The image of a 3D line is the whole 2D line, but a pixel on it sees the line only
    there. Beyond the vanishing point the 2D line is the image of the line's points behind
    the camera (lund's two facade-ground lines, which crossed there and left the ground as
    the only label of every zone); below the ground, the image of two walls' corner line
    runs on through the ground in front of the corner (court32_rec: the ground zones on
    either side were then allowed only the walls, and the parked car's footprint was
    filled with wall). Eq. 3.5 holds where the intersection is seen."""
    o = camera.center
    d = camera.unproject(uv, np.ones(len(uv))) - o
    e, p = line.direction, line.point
    w0 = o - p
    a, b, c = (d * d).sum(1), d @ e, e @ e
    den = a * c - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (b * (e @ w0) - c * (d @ w0)) / np.where(np.abs(den) > 1e-12, den, np.inf)
    seen = t > 0
    own = {line.a, line.b} if skip is None else skip | {line.a, line.b}
    for k, plane in enumerate(planes):
        if k in own or not seen.any():
            continue
        s = plane.intersect_rays(o, d)
        first = np.flatnonzero(seen & np.isfinite(s) & (s < 0.999 * t))
        if len(first):
            seen[first[plane.within_support(o + d[first] * s[first, None])]] = False
    return seen


def _soft_labelling(e_z: np.ndarray, neighbours, sweeps: int = 10):
    """Fallback when no labelling meets every constraint of eq. 3.5: the infinite cost
    becomes a finite penalty (larger than any e_z) per violated pair, minimised greedily in
    the search order and then by iterated conditional modes. Returns (labels, energy)."""
    nz, npl = e_z.shape
    penalty = 2.0 * float(e_z.max()) + 1.0
    order = np.argsort(-(e_z.max(axis=1)), kind="stable")
    label = np.full(nz, -1)

    def local(z: int) -> np.ndarray:
        cost = e_z[z].copy()
        for zj, C in neighbours[z]:
            lj = label[zj]
            if lj >= 0:
                ok = np.array([(lab in C and lj in C) for lab in range(npl)])
                cost += penalty * ~ok
        return cost

    for z in order:
        label[z] = int(np.argmin(local(int(z))))
    for _ in range(sweeps):
        changed = False
        for z in order:
            best = int(np.argmin(local(int(z))))
            if best != label[z]:
                label[z], changed = best, True
        if not changed:
            break
    energy = float(e_z[np.arange(nz), label].sum())
    for z in range(nz):
        for zj, C in neighbours[z]:
            if zj > z and not (label[z] in C and label[zj] in C):
                energy += penalty
    return label, energy


def _greedy_search(e_z: np.ndarray, neighbours, budget: int):
    """Depth-first search over zone labellings, zones by decreasing evidence, labels by
    increasing e_z; branches violating eq. 3.5 (infinite cost) are cut; the best complete
    labelling within ``budget`` nodes is returned (the first one is the greedy one)."""
    nz, npl = e_z.shape
    order = np.argsort(-(e_z.max(axis=1)), kind="stable")
    label = np.full(nz, -1)
    best: list = [None, np.inf]
    nodes = [0]
    lower = np.concatenate([np.cumsum(e_z.min(axis=1)[order][::-1])[::-1], [0.0]])

    def feasible(z: int, lab: int) -> bool:
        for zj, C in neighbours[z]:
            lj = label[zj]
            if lj >= 0 and not (lab in C and lj in C):
                return False
        return True

    def visit(i: int, cost: float) -> None:
        if nodes[0] >= budget or cost + lower[i] >= best[1]:
            return
        if i == nz:
            best[0], best[1] = label.copy(), cost
            return
        z = int(order[i])
        for lab in np.argsort(e_z[z], kind="stable"):
            nodes[0] += 1
            if feasible(z, int(lab)):
                label[z] = lab
                visit(i + 1, cost + float(e_z[z, lab]))
                label[z] = -1
            if nodes[0] >= budget:
                return

    import sys

    old = sys.getrecursionlimit()
    sys.setrecursionlimit(max(old, nz + 100))
    try:
        visit(0, 0.0)
    finally:
        sys.setrecursionlimit(old)
    return best[0], best[1]
