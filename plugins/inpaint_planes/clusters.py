"""Camera clusters for large scenes (thesis 3.5): k-means on camera position and viewing
direction, weighted two thirds / one third."""

from __future__ import annotations

import numpy as np

import mvframe


def camera_features(cameras: list[mvframe.Camera]) -> np.ndarray:
    """(N, 6) features: centres scaled to unit spread times 2/3, directions times 1/3."""
    c = np.array([cam.center for cam in cameras])
    d = np.array([cam.forward for cam in cameras])
    spread = np.linalg.norm(c - c.mean(0), axis=1).mean() or 1.0
    return np.hstack([(2 / 3) * (c - c.mean(0)) / spread, (1 / 3) * d])


def kmeans(x: np.ndarray, k: int, seed: int = 0, iterations: int = 50) -> np.ndarray:
    """Lloyd's k-means with k-means++ seeding; labels (N,)."""
    n = len(x)
    k = max(1, min(k, n))
    rng = np.random.default_rng(seed)
    centres = [x[rng.integers(n)]]
    for _ in range(1, k):
        d2 = np.min(((x[:, None] - np.array(centres)[None]) ** 2).sum(-1), axis=1)
        p = d2 / d2.sum() if d2.sum() > 0 else None
        centres.append(x[rng.choice(n, p=p)])
    C = np.array(centres)
    labels = np.zeros(n, int)
    for _ in range(iterations):
        new = ((x[:, None] - C[None]) ** 2).sum(-1).argmin(axis=1)
        if _ and np.array_equal(new, labels):
            break
        labels = new
        for j in range(k):
            if (labels == j).any():
                C[j] = x[labels == j].mean(axis=0)
    return labels


def camera_clusters(cameras: list[mvframe.Camera], cluster_size: int,
                    seed: int = 0) -> list[list[int]]:
    """Indices of the cameras of each cluster, at most ``cluster_size`` each (N_C of 3.5),
    ordered by decreasing size; one cluster when the scene is small enough.

    k-means with ceil(N / N_C) clusters, as the thesis; a cluster it leaves larger than
    N_C (a clump of cameras: a capture that lingers) is split again the same way, since a
    cluster's views are what the editor holds at once; cameras k-means cannot split (they
    coincide) are cut in their order."""
    feats = camera_features(cameras)

    def split(idx: np.ndarray) -> list[list[int]]:
        if len(idx) <= cluster_size:
            return [[int(i) for i in idx]]
        labels = kmeans(feats[idx], int(np.ceil(len(idx) / cluster_size)), seed)
        parts = [idx[labels == j] for j in np.unique(labels)]
        if len(parts) == 1:
            return [[int(i) for i in idx[a:a + cluster_size]]
                    for a in range(0, len(idx), cluster_size)]
        return [g for p in parts for g in split(p)]

    return sorted(split(np.arange(len(cameras))), key=len, reverse=True)
