"""Source-image labelling of rectified plane pixels (thesis 3.4.2, eq. 3.8-3.11).

Each pixel p of a rectified plane can be sampled from several input images l; its data cost
is ``D_p(l) = A_p(l) + gamma * D_M(l)`` (eq. 3.8/3.10): A_p the inverse EWA footprint area
(:func:`mvframe_inpaint_planes.resampling.ewa_sample`), D_M the distance between the plane
point and the proxy point seen in image l. The label of every pixel is first its per-pixel
minimum; pixels whose minimum label is not homogeneous over a ``window`` x ``window``
(10 x 10) neighbourhood are then relabelled by minimising the MRF energy of eq. 3.9,

    E = sum_p D_p(l_p) + sum_{p,q 4-neighbours} V_pq(l_p, l_q),
    V_pq = 0 if l_p == l_q else smoothness * sum_c |I^{l_p}_c(p) - I^{l_q}_c(q)|  (eq. 3.11),

with alpha-expansion (Boykov et al. 2001) and graph cuts (PyMaxflow), the homogeneous
pixels held fixed as boundary conditions. Eq. 3.11 is not a metric over labels, so an
expansion move can contain non-submodular pairs; those are truncated (Rother et al. 2005)
to build the cut, and a move is accepted only when it lowers the exact energy, so the
energy never increases. ``smoothness="photomontage"`` uses instead the metric
``|I^a(p) - I^b(p)| + |I^a(q) - I^b(q)|`` (Agarwala et al. 2004), for which every move is
exact.
"""

from __future__ import annotations

import logging
from typing import Any

import maxflow
import numba
import numpy as np
from scipy import ndimage

log = logging.getLogger(__name__)

GAMMA = 10.0
WINDOW = 10


def data_costs(inverse_area: np.ndarray, plane_distance: np.ndarray, gamma: float = GAMMA,
               valid: np.ndarray | None = None) -> np.ndarray:
    """Eq. 3.8: D (L, h, w) = A_p + gamma * D_M, inf where not finite or not ``valid``.

    inverse_area (L, h, w) A_p per candidate image, plane_distance (L, h, w) D_M in scene
    units (metres: gamma = 10 as the thesis), valid (L, h, w) bool or None (e.g. finite
    EWA values)."""
    a = np.asarray(inverse_area, dtype=np.float64)
    d = np.asarray(plane_distance, dtype=np.float64)
    if a.ndim != 3 or d.shape != a.shape:
        raise ValueError(f"inverse_area and plane_distance must be equal (L, h, w), got "
                         f"{a.shape} and {d.shape}")
    if not np.isfinite(gamma) or gamma < 0:
        raise ValueError(f"gamma must be finite and >= 0, got {gamma}")
    with np.errstate(invalid="ignore"):
        cost = a + gamma * np.abs(d)
    ok = np.isfinite(cost)
    if valid is not None:
        valid = np.asarray(valid, dtype=bool)
        if valid.shape != a.shape:
            raise ValueError(f"valid must be {a.shape}, got {valid.shape}")
        ok &= valid
    return np.where(ok, cost, np.inf)


def _edges(shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """All 4-neighbour pairs (p, q) of a grid as flat indices, horizontal then vertical."""
    h, w = shape
    idx = np.arange(h * w).reshape(h, w)
    p = np.concatenate([idx[:, :-1].ravel(), idx[:-1, :].ravel()])
    q = np.concatenate([idx[:, 1:].ravel(), idx[1:, :].ravel()])
    return p, q


class _Energy:
    """The energy of eq. 3.9 on flat arrays: costs (L, N), colours (L, N, C)."""

    def __init__(self, costs: np.ndarray, colours: np.ndarray, weight: float, mode: str):
        self.costs = costs
        self.colours = colours
        self.weight = weight
        self.mode = mode

    def unary(self, labels: np.ndarray, pix: np.ndarray) -> np.ndarray:
        return self.costs[labels, pix]

    def pair(self, lp: np.ndarray, lq: np.ndarray, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        """V_pq for arrays of labels and pixels (E,) -> (E,)."""
        out = np.empty(len(p), np.float64)
        _pair_kernel(self.colours, np.asarray(lp, np.int64), np.asarray(lq, np.int64),
                     np.asarray(p, np.int64), np.asarray(q, np.int64), self.weight,
                     self.mode == "thesis", out)
        return out

    def total(self, labels: np.ndarray, p: np.ndarray, q: np.ndarray) -> float:
        """Energy of a flat labelling (N,) (-1 = none) over all pixels and the given edges."""
        on = labels >= 0
        pix = np.flatnonzero(on)
        e = float(self.unary(labels[pix], pix).sum())
        both = on[p] & on[q]
        pe, qe = p[both], q[both]
        return e + float(self.pair(labels[pe], labels[qe], pe, qe).sum())


@numba.njit(cache=True, nogil=True)
def _pair_kernel(col, lp, lq, p, q, weight, thesis, out):
    """V_pq of eq. 3.11 (``thesis``) or of Agarwala et al.'s photomontage, one edge at a
    time: the numpy form (fancy indexing of (L, N, C) colours) took a third of the
    labelling's time on a 16-view street."""
    nc = col.shape[2]
    for e in range(len(p)):
        a, b = lp[e], lq[e]
        if a == b:
            out[e] = 0.0
            continue
        v = 0.0
        if thesis:
            for c in range(nc):
                v += abs(col[a, p[e], c] - col[b, q[e], c])
        else:
            for c in range(nc):
                v += abs(col[a, p[e], c] - col[b, p[e], c])
            w = 0.0
            for c in range(nc):
                w += abs(col[a, q[e], c] - col[b, q[e], c])
            v += w
        out[e] = weight * v


def _expand(energy: _Energy, labels: np.ndarray, free: np.ndarray, alpha: int,
            p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, int]:
    """One alpha-expansion move on the free pixels: returns the proposed labelling (N,)
    and the number of truncated (non-submodular) pairs."""
    n = labels.size
    feasible = np.isfinite(energy.costs[alpha])
    var = free & feasible & (labels != alpha) & (labels >= 0)
    vidx = np.flatnonzero(var)
    if vidx.size == 0:
        return labels, 0
    node = np.full(n, -1, dtype=np.int64)
    node[vidx] = np.arange(vidx.size)
    cur = labels[vidx]
    u0 = energy.unary(cur, vidx).astype(np.float64)
    u1 = energy.costs[alpha, vidx].astype(np.float64)
    on = labels >= 0
    keep = on[p] & on[q] & (var[p] | var[q])
    p, q = p[keep], q[keep]
    lp, lq = labels[p], labels[q]
    a_arr = np.full(p.shape, alpha)
    # Both endpoints variable: A = V(lp, lq), B = V(lp, a), C = V(a, lq), D = V(a, a) = 0.
    both = var[p] & var[q]
    pb, qb = p[both], q[both]
    A = energy.pair(lp[both], lq[both], pb, qb)
    B = energy.pair(lp[both], a_arr[both], pb, qb)
    C = energy.pair(a_arr[both], lq[both], pb, qb)
    truncated = int((B + C < A).sum())
    A = np.minimum(A, B + C)
    np.add.at(u1, node[pb], C - A)
    np.add.at(u1, node[qb], -C)
    cap = B + C - A  # >= 0 after truncation; cut when p keeps (source) and q switches (sink)
    # One endpoint variable, the other fixed for this move.
    for vs, fs in ((var[p] & ~var[q], False), (var[q] & ~var[p], True)):
        pv = q[vs] if fs else p[vs]
        pf = p[vs] if fs else q[vs]
        lv = labels[pv]
        lf = labels[pf]
        av = np.full(pv.shape, alpha)
        if fs:  # the variable one is q: V(lf at p, lv at q)
            k0 = energy.pair(lf, lv, pf, pv)
            k1 = energy.pair(lf, av, pf, pv)
        else:
            k0 = energy.pair(lv, lf, pv, pf)
            k1 = energy.pair(av, lf, pv, pf)
        np.add.at(u0, node[pv], k0)
        np.add.at(u1, node[pv], k1)
    m = np.minimum(u0, u1)
    u0 -= m
    u1 -= m
    g = maxflow.Graph[float](vidx.size, max(int(both.sum()), 1))
    nodes = g.add_nodes(vidx.size)
    if pb.size:
        g.add_edges(nodes[node[pb]], nodes[node[qb]], cap, np.zeros_like(cap))
    # x = 1 (sink segment) switches to alpha: pays u1 via the source edge, u0 via the sink.
    g.add_grid_tedges(nodes, u1, u0)
    g.maxflow()
    switch = g.get_grid_segments(nodes)
    out = labels.copy()
    out[vidx[switch]] = alpha
    return out, truncated


def select_sources(costs: np.ndarray, colours: np.ndarray, *, window: int = WINDOW,
                   smoothness: float = 1.0, mode: str = "thesis", max_cycles: int = 5,
                   ) -> tuple[np.ndarray, dict[str, Any]]:
    """Label each rectified pixel with the input image to sample it from.

    costs (L, h, w) data costs D of eq. 3.8 (inf where image l does not see the pixel; see
    :func:`data_costs`); colours (L, h, w, C) the EWA-sampled colour of each candidate
    (ignored where the cost is inf). window: the homogeneity neighbourhood (10); smoothness:
    the weight of V (eq. 3.11 has 1); mode "thesis" (eq. 3.11) or "photomontage" (see the
    module docstring); max_cycles: alpha-expansion sweeps over the labels.

    Returns labels (h, w) int64 (-1 where no candidate sees the pixel) and info: per-pixel
    minimum ``energy_initial`` and final ``energy_final`` (eq. 3.9 over the whole plane),
    ``n_mrf`` and ``fraction_mrf`` (pixels in the MRF), ``cycles``, ``moves_accepted``,
    ``truncated`` (non-submodular pairs met)."""
    costs = np.asarray(costs, dtype=np.float64)
    colours = np.asarray(colours, dtype=np.float64)
    if costs.ndim != 3 or costs.shape[0] < 1:
        raise ValueError(f"costs must be (L, h, w) with L >= 1, got {costs.shape}")
    if colours.ndim != 4 or colours.shape[:3] != costs.shape:
        raise ValueError(f"colours must be {costs.shape} + (C,), got {colours.shape}")
    if np.isnan(costs).any() or (costs < 0).any():
        raise ValueError("costs must be >= 0 (inf for an image that does not see a pixel)")
    if mode not in ("thesis", "photomontage"):
        raise ValueError(f"mode must be 'thesis' or 'photomontage', got {mode!r}")
    if window < 1 or smoothness < 0 or max_cycles < 0:
        raise ValueError("window must be >= 1, smoothness >= 0, max_cycles >= 0")
    n_labels, h, w = costs.shape
    valid = np.isfinite(costs)
    seen = valid.any(axis=0)
    lab0 = np.where(seen, np.argmin(costs, axis=0), -1).astype(np.int64)
    # Homogeneity of the per-pixel minimum over the window, ignoring unseen pixels.
    lo = ndimage.minimum_filter(np.where(seen, lab0, n_labels), size=window, mode="nearest")
    hi = ndimage.maximum_filter(lab0, size=window, mode="nearest")
    free2d = seen & (lo != hi) & (valid.sum(axis=0) > 1)

    flat_costs = costs.reshape(n_labels, -1)
    flat_cols = np.nan_to_num(colours.reshape(n_labels, h * w, -1))
    energy = _Energy(flat_costs, flat_cols, float(smoothness), mode)
    p_all, q_all = _edges((h, w))
    labels = lab0.ravel().copy()
    free = free2d.ravel()
    e0 = energy.total(labels, p_all, q_all)
    info: dict[str, Any] = {"energy_initial": e0, "n_mrf": int(free.sum()),
                            "fraction_mrf": float(free.sum()) / max(int(seen.sum()), 1),
                            "cycles": 0, "moves_accepted": 0, "truncated": 0}
    if free.any():
        # Only edges touching a free pixel change the energy.
        touch = free[p_all] | free[q_all]
        p, q = p_all[touch], q_all[touch]
        present = np.unique(np.concatenate([lab0[free2d], np.flatnonzero(
            valid.reshape(n_labels, -1)[:, free].any(axis=1))]))
        best = _local_energy(energy, labels, free, p, q)
        for cycle in range(max_cycles):
            improved = False
            for alpha in present:
                prop, trunc = _expand(energy, labels, free, int(alpha), p, q)
                info["truncated"] += trunc
                if prop is labels:
                    continue
                e = _local_energy(energy, prop, free, p, q)
                if e < best - 1e-9 * max(1.0, abs(best)):
                    labels, best = prop, e
                    improved = True
                    info["moves_accepted"] += 1
            info["cycles"] = cycle + 1
            if not improved:
                break
    info["energy_final"] = energy.total(labels, p_all, q_all)
    log.debug("source labelling: %d MRF pixels (%.1f%%), energy %.4g -> %.4g",
              info["n_mrf"], 100 * info["fraction_mrf"], e0, info["energy_final"])
    return labels.reshape(h, w), info


def label_sources(costs: np.ndarray, colours: np.ndarray, **kwargs) -> np.ndarray:
    """:func:`select_sources` returning only the labels (h, w) (the info is logged)."""
    labels, info = select_sources(costs, colours, **kwargs)
    log.info("source labelling: %d MRF pixels (%.1f%%), energy %.4g -> %.4g", info["n_mrf"],
             100 * info["fraction_mrf"], info["energy_initial"], info["energy_final"])
    return labels


def _local_energy(energy: _Energy, labels: np.ndarray, free: np.ndarray, p: np.ndarray,
                  q: np.ndarray) -> float:
    """The part of eq. 3.9 that the free pixels can change: their data terms and the
    pairwise terms of the edges (p, q) touching them."""
    pix = np.flatnonzero(free)
    e = float(energy.unary(labels[pix], pix).sum())
    both = (labels[p] >= 0) & (labels[q] >= 0)
    pe, qe = p[both], q[both]
    return e + float(energy.pair(labels[pe], labels[qe], pe, qe).sum())


def label_switches(labels: np.ndarray) -> int:
    """Number of 4-neighbour pairs of seen pixels (labels (h, w), -1 = none) with different
    labels: the seam length."""
    labels = np.asarray(labels)
    if labels.ndim != 2:
        raise ValueError(f"labels must be (h, w), got {labels.shape}")
    a, b = labels[:, :-1], labels[:, 1:]
    c, d = labels[:-1, :], labels[1:, :]
    return int(((a != b) & (a >= 0) & (b >= 0)).sum() + ((c != d) & (c >= 0) & (d >= 0)).sum())


def composite(colours: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """The labelled image: colours (L, h, w, C), labels (h, w) -> (h, w, C), NaN where
    labels is -1."""
    colours = np.asarray(colours)
    labels = np.asarray(labels)
    if colours.ndim != 4 or labels.shape != colours.shape[1:3]:
        raise ValueError(f"colours (L, h, w, C) and labels (h, w) disagree: {colours.shape}, "
                         f"{labels.shape}")
    if labels.max(initial=-1) >= colours.shape[0]:
        raise ValueError("labels refer to more images than colours has")
    jj, ii = np.indices(labels.shape)
    out = colours[np.maximum(labels, 0), jj, ii].astype(np.float32)
    out[labels < 0] = np.nan
    return out
