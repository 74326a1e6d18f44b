"""Image metrics shared by every benchmark (the definitions of docs/benchmarks.md).

All compare linear images after the documented tone mapping (linear -> sRGB, clipped to
[0, 1], :func:`mvframe.core.imageio.tonemap`), optionally inside a bool (H, W) region.
"""

from __future__ import annotations

import numpy as np

from .imageio import tonemap


def _prep(a, b, mask):
    a = tonemap(a).astype(np.float64)
    b = tonemap(b).astype(np.float64)
    if a.shape != b.shape:
        raise ValueError(f"images differ in shape: {a.shape} vs {b.shape}")
    if mask is None:
        mask = np.ones(a.shape[:2], dtype=bool)
    return a, b, np.asarray(mask, dtype=bool)


def l1(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Mean absolute difference over the region's pixels and channels."""
    a, b, m = _prep(a, b, mask)
    return float(np.abs(a - b)[m].mean()) if m.any() else float("nan")


def l2(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Mean squared difference over the region's pixels and channels."""
    a, b, m = _prep(a, b, mask)
    return float(((a - b) ** 2)[m].mean()) if m.any() else float("nan")


def psnr(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None) -> float:
    """10 log10(1 / l2), peak 1; inf for identical images."""
    e = l2(a, b, mask)
    if not np.isfinite(e):
        return float("nan")
    return float("inf") if e == 0 else float(10 * np.log10(1.0 / e))


def ssim(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Mean SSIM (Gaussian window, sigma 1.5, as Wang et al. 2004) over the region."""
    from skimage.metrics import structural_similarity

    a, b, m = _prep(a, b, mask)
    _, smap = structural_similarity(a, b, channel_axis=2, data_range=1.0, gaussian_weights=True,
                                    sigma=1.5, use_sample_covariance=False, full=True)
    smap = smap.mean(axis=2)
    return float(smap[m].mean()) if m.any() else float("nan")


def image_metrics(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None) -> dict:
    """``psnr``, ``ssim``, ``l1``, ``l2`` of ``a`` against the reference ``b``."""
    return {"psnr": psnr(a, b, mask), "ssim": ssim(a, b, mask), "l1": l1(a, b, mask),
            "l2": l2(a, b, mask)}
