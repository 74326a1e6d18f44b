"""Buffers: named image-space arrays for one view, and their on-disk cache.

A :class:`~mvframe.core.components.BufferGenerator` computes one kind for a view; the cache
keys each result by the generator (name, version), its parameters and the digest of the
scene content it declares it depends on, so a result is reused exactly when it would be
recomputed identically. The cache lives in the run context's cache folder, never inside a
scene folder (inputs are never modified).
"""

from __future__ import annotations

import hashlib
import json
import os
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .paths import file_digest

if TYPE_CHECKING:
    from .components import BufferGenerator, Params
    from .context import RunContext
    from .scene import Scene, View


@dataclass(frozen=True)
class Buffer:
    """``data`` (H, W, C) float32 with ``channels`` naming the C channels; ``key`` is the
    cache key of what produced it."""

    name: str
    view_id: str
    data: np.ndarray
    channels: tuple[str, ...]
    key: str

    def channel(self, name: str) -> np.ndarray:
        """One channel as (H, W)."""
        return self.data[..., self.channels.index(name)]


def dependency_digest(scene: Scene, view: View, depends_on: tuple[str, ...]) -> dict[str, Any]:
    """What a buffer of ``view`` depending on ``depends_on`` is a function of."""
    d: dict[str, Any] = {}
    for dep in depends_on:
        if dep == "camera":
            d["camera"] = view.camera.model_dump(mode="json")
        elif dep == "proxy":
            d["proxy"] = scene.proxy_digest()
        elif dep == "image":
            d["image"] = file_digest(view.image_path)
        elif dep == "masks":
            d["masks"] = {k: file_digest(p) for k, p in sorted(view.mask_paths.items())}
        elif dep == "lighting":
            d["lighting"] = scene.lighting.model_dump(mode="json")
        elif dep == "scene":
            d["scene"] = scene.digest()
        else:
            raise ValueError(f"unknown buffer dependency {dep!r}")
    return d


class BufferCache:
    """Get-or-compute of buffers, stored as ``.npy`` under ``folder/GENERATOR/``."""

    def __init__(self, folder: Path, ctx: RunContext):
        self.folder = Path(folder)
        self.ctx = ctx
        self.hits = 0
        self.misses = 0

    def key(self, gen: BufferGenerator, scene: Scene, view: View, params: Params) -> str:
        blob = json.dumps({
            "generator": gen.name, "version": gen.version,
            "params": params.model_dump(mode="json"),
            "depends": dependency_digest(scene, view, gen.depends_on),
        }, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()

    def get(self, gen: BufferGenerator | type[BufferGenerator] | str, scene: Scene, view: View,
            params: Params | dict | None = None) -> Buffer:
        """The buffer of ``view`` from ``gen`` (a generator, its class, or its registered
        name such as ``"depth"``): from the cache when present, else computed, checked for
        shape and stored."""
        if isinstance(gen, str):
            if self.ctx.plugins is None:
                from .plugins import PluginManager

                self.ctx.plugins = PluginManager.load()
            g: BufferGenerator = self.ctx.plugins.get("buffer", gen)
        elif isinstance(gen, type):
            g = gen()
        else:
            g = gen
        if not isinstance(params, g.Params):
            params = g.Params.model_validate(params or {})
        key = self.key(g, scene, view, params)
        path = self.folder / g.name / key[:2] / f"{key}.npy"
        if path.is_file():
            try:
                data = np.load(path, allow_pickle=False)
                self.hits += 1
                return Buffer(g.name, view.id, data, tuple(g.channels), key)
            except (OSError, ValueError):
                pass  # a damaged entry is recomputed
        data = np.asarray(g.compute(scene, view, params, self.ctx), dtype=np.float32)
        if data.ndim == 2:
            data = data[..., None]
        h, w = view.camera.height, view.camera.width
        if data.shape != (h, w, len(g.channels)):
            raise ValueError(f"buffer generator {g.name!r} returned {data.shape}, expected "
                             f"{(h, w, len(g.channels))}")
        self.misses += 1
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f".{path.name}.{os.getpid()}-{uuid.uuid4().hex[:6]}.npy")
            np.save(tmp, data)
            os.replace(tmp, path)
        except OSError as exc:
            self.ctx.logger.warning("buffer cache not written (%s)", exc)
        return Buffer(g.name, view.id, data, tuple(g.channels), key)
