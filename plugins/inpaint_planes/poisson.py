"""Poisson (gradient-domain) blending, Pérez et al. 2003 (thesis 3.4.2 and 3.4.4).

Two uses:

- :func:`poisson_blend` writes content into a region of an image (inpainted pixels back
  into an input view, 3.4.4): inside the region the result's gradients match the guidance
  image's, on the region's outer boundary it equals the original image (Dirichlet); at the
  image border the condition is natural (Neumann). Only the region's pixels are unknowns,
  on the region's bounding box.
- :func:`poisson_blend_seams` removes the seams of a labelled composite (a rectified plane
  whose pixels come from different input images, 3.4.2): within a label the gradients are
  the composite's, across a seam they are the average of the two sources' gradients when
  the per-label sources are given (else zero); a small screening weight ``lam`` (1e-6)
  keeps the result near the composite's colours (the problem is otherwise defined up to a
  constant): seam corrections decay over about ``1 / sqrt(lam)`` pixels, so lam must be
  small against 1 / size^2 for the offsets to spread over whole label regions.
  ``band`` limits the unknowns to the pixels within ``band`` pixels of a seam (the rest is
  held fixed), for large planes.

Both minimise, over the unknown pixels f and per channel,

    sum_{4-neighbour edges (p, q) with an unknown end} (f_q - f_p - g_pq)^2
        + lam * sum_{unknown p} (f_p - d_p)^2

with known pixels at their given values: a sparse SPD system solved directly (SuperLU)
up to ``direct_max`` unknowns, else by conjugate gradients from the given image.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage, sparse
from scipy.sparse import linalg as splinalg

DIRECT_MAX = 300_000


def _as_image(image: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(image, dtype=np.float64)
    if a.ndim == 2:
        a = a[..., None]
    if a.ndim != 3:
        raise ValueError(f"{name} must be (H, W, C) or (H, W), got shape {a.shape}")
    return a


def _solve_grid(values: np.ndarray, unknown: np.ndarray, gx: np.ndarray, gy: np.ndarray,
                ex: np.ndarray, ey: np.ndarray, lam: float, data: np.ndarray,
                direct_max: int = DIRECT_MAX) -> np.ndarray:
    """Solve the least-squares gradient problem on a grid crop.

    values (h, w, C) known values (and the CG start); unknown (h, w) bool; gx (h, w-1, C)
    the guidance f[:, i+1] - f[:, i], gy (h-1, w, C) f[j+1] - f[j]; ex (h, w-1), ey (h-1, w)
    bool active edges; lam >= 0 the screening weight towards data (h, w, C).
    Returns (h, w, C) with the unknowns solved."""
    h, w, nc = values.shape
    n = int(unknown.sum())
    out = values.copy()
    if n == 0:
        return out
    idx = np.full((h, w), -1, dtype=np.int64)
    idx[unknown] = np.arange(n)
    flat_idx = idx.ravel()
    flat_val = values.reshape(-1, nc)
    grid = np.arange(h * w).reshape(h, w)
    p = np.concatenate([grid[:, :-1][ex], grid[:-1, :][ey]])
    q = np.concatenate([grid[:, 1:][ex], grid[1:, :][ey]])
    g = np.concatenate([gx[ex], gy[ey]]) if p.size else np.zeros((0, nc))
    ip, iq = flat_idx[p], flat_idx[q]
    up, uq = ip >= 0, iq >= 0
    keep = up | uq
    ip, iq, up, uq, g, p, q = ip[keep], iq[keep], up[keep], uq[keep], g[keep], p[keep], q[keep]
    diag = np.zeros(n)
    b = np.zeros((n, nc))
    np.add.at(diag, ip[up], 1.0)
    np.add.at(diag, iq[uq], 1.0)
    # Row p: f_p - f_q = -g; row q: f_q - f_p = g (known ends go to the right-hand side).
    np.add.at(b, ip[up], -g[up])
    np.add.at(b, iq[uq], g[uq])
    pk = up & ~uq
    np.add.at(b, ip[pk], flat_val[q[pk]])
    qk = uq & ~up
    np.add.at(b, iq[qk], flat_val[p[qk]])
    both = up & uq
    rows = np.concatenate([np.arange(n), ip[both], iq[both]])
    cols = np.concatenate([np.arange(n), iq[both], ip[both]])
    vals = np.concatenate([diag + lam, -np.ones(both.sum()), -np.ones(both.sum())])
    if lam > 0:
        b += lam * data.reshape(-1, nc)[unknown.ravel()]
    A = sparse.csc_matrix((vals, (rows, cols)), shape=(n, n))
    if n <= direct_max:
        x = splinalg.splu(A, permc_spec="MMD_AT_PLUS_A",
                          options={"SymmetricMode": True}).solve(b)
    else:
        x0 = values.reshape(-1, nc)[unknown.ravel()]
        m = sparse.diags(1.0 / np.maximum(diag + lam, 1e-12))
        x = np.empty((n, nc))
        for c in range(nc):
            x[:, c], _ = splinalg.cg(A, b[:, c], x0=x0[:, c], rtol=1e-6, maxiter=5000, M=m)
    out.reshape(-1, nc)[unknown.ravel()] = x
    return out


def _bbox(mask: np.ndarray, pad: int) -> tuple[slice, slice]:
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    h, w = mask.shape
    return (slice(max(rows[0] - pad, 0), min(rows[-1] + pad + 1, h)),
            slice(max(cols[0] - pad, 0), min(cols[-1] + pad + 1, w)))


def poisson_blend(image: np.ndarray, region: np.ndarray, guidance: np.ndarray, *,
                  lam: float = 1e-6, agree: float | None = None,
                  direct_max: int = DIRECT_MAX) -> np.ndarray:
    """Blend ``guidance`` into ``image`` over ``region`` (seamless cloning).

    image (H, W, C) the original (its pixels around the region are the Dirichlet boundary),
    region (H, W) bool the pixels to replace, guidance (H, W, C) the content whose gradients
    the result keeps inside the region (e.g. the inpainted view; only its values on the
    region and its outer 1-pixel ring are read, so NaN elsewhere is allowed). lam: a tiny
    pull towards the guidance that keeps a region with no boundary (e.g. the whole image)
    well posed. agree: a boundary pixel whose image value differs from the guidance's there
    by more than this (mean over the channels) is no boundary condition (its edges into
    the region are dropped, a natural condition there): only the boundary that agrees with
    the content pulls it (None: all of it). Returns (H, W, C) float32: ``image`` outside
    the region."""
    img = _as_image(image, "image")
    gui = _as_image(guidance, "guidance")
    region = np.asarray(region, dtype=bool)
    if region.shape != img.shape[:2] or gui.shape != img.shape:
        raise ValueError(f"image {img.shape}, region {region.shape} and guidance {gui.shape}"
                         " must agree")
    if lam < 0:
        raise ValueError(f"lam must be >= 0, got {lam}")
    out = img.astype(np.float32)
    if not region.any():
        return out
    ring = ndimage.binary_dilation(region) & ~region
    if not np.isfinite(gui[region | ring]).all():
        raise ValueError("guidance must be finite on the region and its 1-pixel ring")
    if not np.isfinite(img[ring]).all():
        raise ValueError("image must be finite on the 1-pixel ring around the region")
    sy, sx = _bbox(region, 1)
    un = region[sy, sx]
    vals = np.where(un[..., None], gui[sy, sx], img[sy, sx])
    vals = np.nan_to_num(vals)
    gc = np.nan_to_num(gui[sy, sx])
    gx = gc[:, 1:] - gc[:, :-1]
    gy = gc[1:] - gc[:-1]
    ex = un[:, 1:] | un[:, :-1]
    ey = un[1:] | un[:-1]
    if agree is not None:
        off = ~un & (np.abs(np.nan_to_num(img[sy, sx]) - gc).mean(-1) > agree)
        ex &= ~((off[:, 1:] & un[:, :-1]) | (off[:, :-1] & un[:, 1:]))
        ey &= ~((off[1:] & un[:-1]) | (off[:-1] & un[1:]))
    res = _solve_grid(vals, un, gx, gy, ex, ey, lam, gc, direct_max)
    crop = out[sy, sx]
    crop[un] = res[un]
    return out


def seam_mask(labels: np.ndarray) -> np.ndarray:
    """Pixels (h, w) bool with a 4-neighbour of another label (both labels >= 0)."""
    labels = np.asarray(labels)
    if labels.ndim != 2:
        raise ValueError(f"labels must be (h, w), got {labels.shape}")
    m = np.zeros(labels.shape, dtype=bool)
    dx = (labels[:, 1:] != labels[:, :-1]) & (labels[:, 1:] >= 0) & (labels[:, :-1] >= 0)
    dy = (labels[1:] != labels[:-1]) & (labels[1:] >= 0) & (labels[:-1] >= 0)
    m[:, 1:] |= dx
    m[:, :-1] |= dx
    m[1:] |= dy
    m[:-1] |= dy
    return m


def poisson_blend_seams(image: np.ndarray, labels: np.ndarray,
                        sources: np.ndarray | None = None, *, lam: float = 1e-6,
                        band: int | None = None, fixed: np.ndarray | None = None,
                        direct_max: int = DIRECT_MAX) -> tuple[np.ndarray, dict]:
    """Remove the seams of a labelled composite in the gradient domain.

    image (h, w, C) the composite (each pixel from the source of its label); labels (h, w)
    int (-1: no source, left untouched and not coupled); sources (L, h, w, C) or None: the
    colour of each source at every pixel (NaN where it has none) for the guidance across
    seams (the average of the two sources' gradients; zero where either is missing or
    without sources); lam > 0 the screening weight; band: only pixels within ``band`` of a
    seam are unknowns (None: every labelled pixel); fixed (h, w) bool pixels held at their
    composite value. Returns (blended (h, w, C) float32, info with ``n_unknowns``,
    ``seam_pixels``)."""
    img = _as_image(image, "image")
    labels = np.asarray(labels)
    if labels.shape != img.shape[:2] or not np.issubdtype(labels.dtype, np.integer):
        raise ValueError(f"labels must be integer {img.shape[:2]}, got {labels.dtype} "
                         f"{labels.shape}")
    if not lam > 0:
        raise ValueError(f"lam must be > 0, got {lam}")
    on = labels >= 0
    if not np.isfinite(img[on]).all():
        raise ValueError("image must be finite where labels >= 0")
    if sources is not None:
        sources = np.asarray(sources, dtype=np.float64)
        if sources.ndim == 3:
            sources = sources[..., None]
        if sources.shape[1:] != img.shape or labels.max(initial=-1) >= sources.shape[0]:
            raise ValueError(f"sources must be (L, h, w, C) with (h, w, C) = {img.shape} and "
                             f"L > max label, got {sources.shape}")
    seams = seam_mask(labels)
    info = {"seam_pixels": int(seams.sum()), "n_unknowns": 0}
    out = img.astype(np.float32)
    if not seams.any():
        return out, info
    unknown = on.copy()
    if band is not None:
        if band < 1:
            raise ValueError(f"band must be >= 1, got {band}")
        unknown &= ndimage.binary_dilation(seams, iterations=int(band))
    if fixed is not None:
        fixed = np.asarray(fixed, dtype=bool)
        if fixed.shape != labels.shape:
            raise ValueError(f"fixed must be {labels.shape}, got {fixed.shape}")
        unknown &= ~fixed
    if not unknown.any():
        return out, info
    sy, sx = _bbox(unknown, 1)
    lab = labels[sy, sx]
    un = unknown[sy, sx]
    ok = lab >= 0
    vals = np.nan_to_num(img[sy, sx])
    gx = vals[:, 1:] - vals[:, :-1]
    gy = vals[1:] - vals[:-1]
    ex = ok[:, 1:] & ok[:, :-1]
    ey = ok[1:] & ok[:-1]
    cx = ex & (lab[:, 1:] != lab[:, :-1])
    cy = ey & (lab[1:] != lab[:-1])
    for g, c, axis in ((gx, cx, 1), (gy, cy, 0)):
        g[c] = 0.0
        if sources is None or not c.any():
            continue
        jj, ii = np.nonzero(c)
        j2, i2 = (jj, ii + 1) if axis == 1 else (jj + 1, ii)
        la, lb = lab[jj, ii], lab[j2, i2]
        src = sources[:, sy, sx]
        ga = src[la, j2, i2] - src[la, jj, ii]
        gb = src[lb, j2, i2] - src[lb, jj, ii]
        avg = 0.5 * (ga + gb)
        g[c] = np.where(np.isfinite(avg), avg, 0.0)
    res = _solve_grid(vals, un, gx, gy, ex, ey, lam, vals, direct_max)
    crop = out[sy, sx]
    crop[un] = res[un]
    info["n_unknowns"] = int(un.sum())
    return out, info


def blend_into(image: np.ndarray, content: np.ndarray, region: np.ndarray,
               **kwargs) -> np.ndarray:
    """Write ``content`` (H, W, C) into ``image`` (H, W, C) over ``region`` (H, W) bool with
    Poisson blending (:func:`poisson_blend` with the content as guidance)."""
    return poisson_blend(image, region, content, **kwargs)


def blend_seams(image: np.ndarray, labels: np.ndarray, sources: np.ndarray | None = None,
                **kwargs) -> np.ndarray:
    """:func:`poisson_blend_seams` returning only the blended image (h, w, C)."""
    return poisson_blend_seams(image, labels, sources, **kwargs)[0]
