"""Planes of the scene for rectified inpainting (thesis 3.3.1): RANSAC plane detection on
proxy points, hierarchical clustering with the distance of eq. 3.1, the ground plane from
the median camera up, the main direction, and the oriented plane bases of eq. 3.2-3.3."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

import mvframe


@dataclass
class Plane:
    """A plane ``n . X = d`` (unit normal ``n``) with its oriented basis and support.

    ``u, v`` (eq. 3.2) span the plane, ``n = u x v``; ``origin`` is the projection of the
    support centroid; ``points`` (N, 3) are its inlier points (kept for extents and tests).
    """

    normal: np.ndarray
    d: float
    points: np.ndarray
    u: np.ndarray = field(default_factory=lambda: np.zeros(3))
    v: np.ndarray = field(default_factory=lambda: np.zeros(3))
    origin: np.ndarray = field(default_factory=lambda: np.zeros(3))
    is_ground: bool = False
    #: the support's triangulated hull, for the basis and support it was built from
    _hull: tuple | None = field(default=None, init=False, repr=False, compare=False)

    @property
    def support(self) -> int:
        return len(self.points)

    def distance(self, X: np.ndarray) -> np.ndarray:
        """Signed distances of points (..., 3) to the plane."""
        return X @ self.normal - self.d

    def intersect_rays(self, origin: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """Ray parameter s of the intersection of rays ``origin + s * dir`` (dir (..., 3))
        with the plane; inf for rays parallel to it or hitting it behind the origin."""
        den = directions @ self.normal
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (self.d - origin @ self.normal) / den
        return np.where((np.abs(den) > 1e-9) & (s > 0), s, np.inf)

    def within_support(self, X: np.ndarray) -> np.ndarray:
        """(...) bool: points (..., 3) (on the plane) where it may extend without proxy
        evidence: all of the ground (it runs on under the cameras up to the horizon), the
        convex hull of the inlier points of any other plane (so that the sky beyond a
        facade's top is not taken for it)."""
        X = np.asarray(X, np.float64)
        if self.is_ground:
            return np.ones(X.shape[:-1], bool)
        from scipy.spatial import ConvexHull, Delaunay, QhullError

        if len(self.points) < 3:
            return np.zeros(X.shape[:-1], bool)
        key = (self.origin.tobytes(), self.u.tobytes(), self.v.tobytes(), id(self.points))
        if self._hull is None or self._hull[0] != key:  # built once per basis and support
            ab = self.to_plane_coords(self.points)
            try:
                self._hull = (key, Delaunay(ab[ConvexHull(ab).vertices]))
            except QhullError:  # collinear support
                self._hull = (key, None)
        hull = self._hull[1]
        if hull is None:
            return np.zeros(X.shape[:-1], bool)
        q = self.to_plane_coords(X).reshape(-1, 2)
        return (hull.find_simplex(q) >= 0).reshape(X.shape[:-1])

    def to_plane_coords(self, X: np.ndarray) -> np.ndarray:
        """(..., 3) world points to (..., 2) plane coordinates along (u, v) from origin."""
        r = X - self.origin
        return np.stack([r @ self.u, r @ self.v], axis=-1)

    def from_plane_coords(self, ab: np.ndarray) -> np.ndarray:
        """(..., 2) plane coordinates to (..., 3) world points."""
        return self.origin + ab[..., :1] * self.u + ab[..., 1:2] * self.v


def sample_surface(proxy: mvframe.Proxy, count: int, rng: np.random.Generator) -> np.ndarray:
    """Area-weighted random points (count, 3) on the proxy surface."""
    tri = proxy.vertices[proxy.faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if area.sum() <= 0:
        return proxy.vertices.copy()
    f = rng.choice(len(tri), size=count, p=area / area.sum())
    a, b = rng.random(count), rng.random(count)
    flip = a + b > 1
    a[flip], b[flip] = 1 - a[flip], 1 - b[flip]
    t = tri[f]
    pts = t[:, 0] + a[:, None] * (t[:, 1] - t[:, 0]) + b[:, None] * (t[:, 2] - t[:, 0])
    return pts


def fit_plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane (unit normal, d) through points (N, 3), N >= 3."""
    c = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    n = vt[2]
    return n, float(n @ c)


def ransac_planes(points: np.ndarray, threshold: float, min_support: int,
                  max_planes: int = 30, hypotheses: int = 256, rounds: int = 4,
                  preview: int = 3000, rng: np.random.Generator | None = None
                  ) -> list[tuple[np.ndarray, float, np.ndarray]]:
    """Sequential RANSAC: repeatedly the plane with the most inliers within ``threshold``,
    refitted by least squares, its inliers removed, until fewer than ``min_support``.

    Hypotheses are scored in vectorised batches on a random preview of ``preview`` of the
    remaining points (preemptive scoring); only the winner is counted on all of them.
    Returns ``[(normal, d, inlier_index)]``.
    """
    rng = rng or np.random.default_rng(0)
    remaining = np.arange(len(points))
    out = []
    while len(remaining) >= max(3, min_support) and len(out) < max_planes:
        P = points[remaining]
        Q = P[rng.choice(len(P), preview, replace=False)] if len(P) > preview else P
        Q = Q.astype(np.float32)
        best_count, best = 0, None
        for _ in range(rounds):
            tri = P[rng.integers(0, len(P), size=(hypotheses, 3))]
            n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            ln = np.linalg.norm(n, axis=1)
            ok = ln > 1e-12
            if not ok.any():
                continue
            n = n[ok] / ln[ok, None]
            d = np.einsum("ij,ij->i", n, tri[ok, 0])
            counts = (np.abs(Q @ n.T.astype(np.float32) - d.astype(np.float32))
                      < threshold).sum(axis=0)
            i = int(np.argmax(counts))
            if counts[i] > best_count:
                best_count, best = int(counts[i]), (n[i], d[i])
        if best is None or best_count * len(P) / len(Q) < min_support:
            break
        n, d = best
        for _ in range(2):  # refit on inliers, re-collect
            inl = np.abs(P @ n - d) < threshold
            if inl.sum() < 3:
                break
            n, d = fit_plane(P[inl])
        inl = np.abs(P @ n - d) < threshold
        if inl.sum() < min_support:
            break
        out.append((n, d, remaining[inl]))
        remaining = remaining[~inl]
    return out


def plane_distance(n1, d1, n2, d2, alpha: float) -> float:
    """Eq. 3.1: (1 - n1.n2) + chi(|d1 - d2|).

    The thesis writes chi_E for E = {x < alpha}; read as a barrier, chi is 0 while the
    offsets differ by less than ``alpha`` (30 cm outdoors, 10 cm indoors) and infinite
    beyond, so planes at different offsets are never merged. Normals are oriented
    consistently beforehand (see :func:`orient_normals`).
    """
    return float((1.0 - n1 @ n2) + (0.0 if abs(d1 - d2) < alpha else np.inf))


def orient_normals(planes: list[tuple[np.ndarray, float, np.ndarray]], viewpoint: np.ndarray):
    """Flip each plane so that ``viewpoint`` (e.g. the camera centroid) is on its positive
    side; consistent orientation makes eq. 3.1 meaningful."""
    out = []
    for n, d, idx in planes:
        if n @ viewpoint - d < 0:
            n, d = -n, -d
        out.append((n, d, idx))
    return out


def cluster_planes(planes, points: np.ndarray, alpha: float,
                   max_angle_degrees: float = 10.0) -> list[tuple[np.ndarray, float, np.ndarray]]:
    """Hierarchical (complete-linkage) clustering of planes with the distance of eq. 3.1,
    cut where normals differ by more than ``max_angle_degrees``; each cluster takes the
    plane of its best-supported member and the support of all; clusters whose planes are
    still within the cut of each other are then merged."""
    if len(planes) <= 1:
        return list(planes)
    from scipy.cluster.hierarchy import fcluster, linkage
    from scipy.spatial.distance import squareform

    k = len(planes)
    D = np.zeros((k, k))
    for i in range(k):
        for j in range(i + 1, k):
            D[i, j] = D[j, i] = plane_distance(planes[i][0], planes[i][1], planes[j][0],
                                               planes[j][1], alpha)
    cut = 1.0 - np.cos(np.radians(max_angle_degrees))
    D = np.minimum(D, 1e6)
    labels = fcluster(linkage(squareform(D, checks=False), "complete"), t=cut,
                      criterion="distance")
    out = []
    for lab in np.unique(labels):
        members = [planes[i] for i in np.flatnonzero(labels == lab)]
        idx = np.concatenate([m[2] for m in members])
        # the cluster keeps the plane of its best-supported member (refitting on the union
        # would put e.g. a road and its 15 cm kerb on a plane matching neither)
        n, d, _ = max(members, key=lambda m: len(m[2]))
        out.append((n, d, idx))
    # Complete linkage splits a run of planes at close offsets (facades at setbacks 20 cm
    # apart: the run's ends are more than alpha apart) into clusters whose own planes are
    # within eq. 3.1 of each other (street16: three facade clusters 7 and 28 cm apart, whose
    # near-coincident ground lines then cut the zones of 3.3.2 into slivers). Merge those,
    # closest first, each keeping the plane of its better-supported side.
    while len(out) > 1:
        best = None
        for i in range(len(out)):
            for j in range(i + 1, len(out)):
                dist = plane_distance(out[i][0], out[i][1], out[j][0], out[j][1], alpha)
                if dist <= cut and (best is None or dist < best[0]):
                    best = (dist, i, j)
        if best is None:
            break
        _, i, j = best
        keep = out[i] if len(out[i][2]) >= len(out[j][2]) else out[j]
        out[i] = (keep[0], keep[1], np.concatenate([out[i][2], out[j][2]]))
        del out[j]
    out.sort(key=lambda p: -len(p[2]))
    return out


#: a plane is the ground candidate when its normal is within 60 degrees of up
GROUND_MIN_COS = 0.5


def ground_index(planes: list[Plane], up: np.ndarray) -> int | None:
    """3.3.1's ground: the plane whose normal has the highest dot product with ``up``
    (unit), None where no normal lies within 60 degrees of it (:data:`GROUND_MIN_COS`)."""
    if not planes:
        return None
    g = int(np.argmax([p.normal @ up for p in planes]))
    return g if planes[g].normal @ up > GROUND_MIN_COS else None


def orient_bases(planes: list[Plane], up: np.ndarray,
                 vertical_tolerance_degrees: float = 20.0) -> np.ndarray:
    """Mark the ground, compute the main direction and set each plane's basis (eq. 3.2).

    Ground: :func:`ground_index` (none where no normal is near ``up``). Main
    direction m_d: the intersection of the ground with the best-supported near-vertical
    plane (ground normal x wall normal); without a wall, any horizontal direction.
    Returns m_d (3,).
    """
    up = up / np.linalg.norm(up)
    if not planes:
        return np.cross(up, [1.0, 0, 0] if abs(up[0]) < 0.9 else [0, 1.0, 0])
    g = ground_index(planes, up)
    ground_n = up if g is None else planes[g].normal
    for i, p in enumerate(planes):
        p.is_ground = i == g
    sin_tol = np.sin(np.radians(vertical_tolerance_degrees))
    walls = [p for p in planes if abs(p.normal @ up) < sin_tol]
    if walls:
        wall = max(walls, key=lambda p: p.support)
        md = np.cross(ground_n, wall.normal)
    else:
        md = np.cross(up, [1.0, 0, 0] if abs(up[0]) < 0.9 else [0, 1.0, 0])
    md = md / np.linalg.norm(md)
    for p in planes:
        n = p.normal
        u = md - (n @ md) * n  # eq. 3.2
        if np.linalg.norm(u) < 0.2:  # m_d nearly normal to the plane: use the ground normal
            u = ground_n - (n @ ground_n) * n
            if np.linalg.norm(u) < 1e-6:
                u = np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 1.0, 0])
        u = u / np.linalg.norm(u)
        v = np.cross(n, u)
        p.u, p.v = u, v / np.linalg.norm(v)
        c = p.points.mean(axis=0)
        p.origin = c - p.distance(c) * n
    return md


#: eq. 3.1's alpha outdoors (the thesis' value), metres
ALPHA_M = 0.30
#: RANSAC inlier threshold, metres (doubled where no plane is found, see estimate_planes)
RANSAC_THRESHOLD_M = 0.02


def estimate_planes(scene: mvframe.Scene, *, samples: int = 40000, threshold: float | None = None,
                    alpha: float | None = None, min_support_fraction: float = 0.01,
                    max_planes: int = 12, seed: int = 0,
                    units: mvframe.units.Units | None = None) -> list[Plane]:
    """The scene's planes, ready for rectification (thesis 3.3.1).

    Lengths are in metres through ``units`` (default :func:`mvframe.units.scene_units`):
    ``threshold`` = :data:`RANSAC_THRESHOLD_M` and ``alpha`` = :data:`ALPHA_M` unless
    given in scene units. Where
    no plane holds ``min_support_fraction`` of the points within the threshold, it is
    doubled, up to alpha / 2: a real capture's proxy is noisier than a synthetic one's
    (on lund none held 1 % within 2 or 4 cm; within 8 cm the road and both facades did).
    """
    if not scene.has_proxy:
        raise mvframe.RequirementError("planes need a proxy: run `mvframe reconstruct` first")
    rng = np.random.default_rng(seed)
    pts = sample_surface(scene.proxy, samples, rng)
    if threshold is None or alpha is None:
        u = units or mvframe.units.scene_units(scene)
        threshold = u(RANSAC_THRESHOLD_M) if threshold is None else threshold
        alpha = u(ALPHA_M) if alpha is None else alpha
    min_support = max(10, int(min_support_fraction * len(pts)))
    while True:
        raw = ransac_planes(pts, threshold, min_support, max_planes=max_planes * 3, rng=rng)
        if raw or 2 * threshold > alpha / 2:
            break
        threshold *= 2
    centre = np.mean([c.center for c in scene.cameras], axis=0)
    raw = orient_normals(raw, centre)
    merged = cluster_planes(raw, pts, alpha)[:max_planes]
    planes = [Plane(normal=n, d=d, points=pts[idx]) for n, d, idx in merged]
    up = scene.up / np.linalg.norm(scene.up)
    g = ground_index(planes, up)
    if g is not None:
        refine_ground(planes[g], up)
    elif planes:
        # planar structure but no ground in it (where nothing is planar, the editor says so)
        planes.append(unseen_ground(pts, up, threshold, scene))
    orient_bases(planes, scene.up)
    return planes


def refine_ground(plane: Plane, up: np.ndarray) -> None:
    """The ground RANSAC found, refitted to its support by :func:`fit_ground` (in place;
    before the bases are set).

    RANSAC keeps the hypothesis with the most samples within its 2 cm threshold, one of
    many of near-equal count on a reconstructed road, whose samples scatter over several
    centimetres and over the kerbs' levels: on street16_rec4 the grounds of twelve draws
    lay at heights from -8.1 to +4.4 cm (the true road at 0, the pavement at 12 cm);
    refitted, within -4.6 to -1.3 cm, and the inpainted proxy's depth error in the removed
    region fell from 0.204 to 0.128 m (docs/benchmarks.md, issue 6, session 18; the leans
    did not improve: 0.24-1.28 degrees against 0.18-1.51). The unseen ground
    (:func:`unseen_ground`) is not refitted: it was fitted already, or has no support to
    refit (street31_rec's, refitted to its samples within the threshold, leant up to 1
    degree and cost 0.2 dB)."""
    fitted = fit_ground(plane.points, up)
    if fitted is not None:
        plane.normal, plane.d = fitted


#: the share of the proxy's surface samples taken to lie below the unseen ground's level
GROUND_PERCENTILE = 0.5
#: the most the ground fitted to the surface under the cameras may lean from their up
GROUND_FIT_MAX_DEG = 15.0


def unseen_ground(points: np.ndarray, up: np.ndarray, threshold: float,
                  scene: mvframe.Scene) -> Plane:
    """The ground plane where RANSAC found none.

    Where the cameras see surface at the bottom of their views
    (:func:`mvframe.units.seen_ground`), the ground is the plane fitted to that surface
    (:func:`fit_ground`): the cameras stand on it. On lund, whose road is too rough for
    RANSAC's threshold, it leans 3.3 degrees from the cameras' median up and passes
    0.016 units (16 cm) below the bottom of the car's selection box, where the plane
    normal to that up lay 0.10 units above it (the cameras descend half a unit along
    the 11.5 units of the street, measured along their median up).

    Elsewhere (or where that fit leans more than :data:`GROUND_FIT_MAX_DEG`): normal the
    median camera up, at the proxy's lowest surface (the :data:`GROUND_PERCENTILE` th
    percentile of the samples' heights), where the facades meet the ground. MVS leaves a
    road without texture unreconstructed (street31_rec: RANSAC's planes were four facades,
    and not a third of the views sees surface below), and without a ground plane the
    cars' footprints went to the facades' planes and were filled with facade. The lowest
    surface is not trusted where it lies further below the seen surface than the cameras
    stand above that (far geometry and noise: lund's lay 38 m below its cameras).

    Its support is the samples within the RANSAC threshold of it, else the cameras' feet."""
    cams = np.array([cam.center for cam in scene.cameras])
    ground = mvframe.units.seen_ground(scene)
    fitted = None if ground is None else fit_ground(ground.points, up)
    if fitted is not None:
        normal, level = fitted
    else:
        normal = up.astype(np.float64)
        level = float(np.percentile(points @ up, GROUND_PERCENTILE))
        if ground is not None:  # not trusted further below the seen surface than that
            seen = float(np.median(cams @ up)) - ground.height
            level = seen if seen - level > ground.height else level
    near = points[np.abs(points @ normal - level) < threshold]
    if len(near) < 3:
        near = cams - ((cams @ normal) - level)[:, None] * normal
    return Plane(normal=normal, d=level, points=near)


def fit_ground(points: np.ndarray, up: np.ndarray, iterations: int = 20
               ) -> tuple[np.ndarray, float] | None:
    """The plane (unit normal towards ``up``, d) through the bulk of ``points``:
    iteratively reweighted least squares for the sum of absolute distances, from the
    plane along ``up`` at the points' median height; points beyond three robust
    deviations (1.4826 x the median absolute distance) count for nothing. Deterministic,
    unlike a RANSAC draw. None when the plane leans more than :data:`GROUND_FIT_MAX_DEG`
    from ``up`` (the points are not a ground) or fewer than 3 points are given."""
    if len(points) < 3:
        return None
    P = np.asarray(points, np.float64)
    n, d = up.astype(np.float64), float(np.median(P @ up))
    for _ in range(iterations):
        r = np.abs(P @ n - d)
        s = 1.4826 * float(np.median(r)) + 1e-12
        w = np.where(r < 3 * s, 1.0 / np.maximum(r, s), 0.0)
        if np.count_nonzero(w) < 3:
            break
        c = w @ P / w.sum()
        Q = P - c
        _, vectors = np.linalg.eigh((Q * w[:, None]).T @ Q)
        n = vectors[:, 0] if vectors[:, 0] @ up >= 0 else -vectors[:, 0]
        d = float(n @ c)
    if np.degrees(np.arccos(np.clip(n @ up, -1.0, 1.0))) > GROUND_FIT_MAX_DEG:
        return None
    return n, d


def image_basis(plane: Plane, camera: mvframe.Camera, uv: np.ndarray) -> tuple[np.ndarray,
                                                                                np.ndarray]:
    """Eq. 3.3: image-space basis vectors u_i, v_i (..., 2) at pixels uv (..., 2):
    C(P(x, y) + u) - (x, y) with P the plane point seen at (x, y) and C the projection."""
    o, d = camera.rays(uv)
    s = plane.intersect_rays(o, d)
    P = o + d * np.where(np.isfinite(s), s, np.nan)[..., None]
    ui = camera.project(P + plane.u)[0] - uv
    vi = camera.project(P + plane.v)[0] - uv
    return ui, vi
