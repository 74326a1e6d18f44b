"""The kinds of component a plugin contributes: editors, renderers, buffer generators,
dataset adapters, exporters, trainers and benchmarks.

Each is a class with a ``name`` (unique within its kind) and, where it takes options, a
pydantic ``Params`` model that also makes its command-line options and ``--help``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict

if TYPE_CHECKING:
    from .camera import Camera
    from .context import RunContext
    from .scene import Scene, View


class Params(BaseModel):
    """Base of every component's parameters: unknown fields are refused; a field's help
    text is its ``description`` or the docstring under it."""

    model_config = ConfigDict(extra="forbid", use_attribute_docstrings=True)


class NoParams(Params):
    pass


class Component(ABC):
    """What every component has: a name, a one-line summary and its Params."""

    name: ClassVar[str]
    summary: ClassVar[str] = ""
    Params: ClassVar[type[Params]] = NoParams


class Editor(Component):
    """``Scene -> Scene``. Never modifies its input: ``apply`` returns ``ctx.derive(scene)``
    (or a scene derived from it) with its changes. The chain runner checks ``requires``
    before ``apply`` and appends the :class:`~mvframe.core.scene.EditRecord`.

    ``requires`` names what the input must have: ``"proxy"``, ``"lighting.sun"``,
    ``"mask:LAYER"`` (at least one view with that mask layer).
    """

    requires: ClassVar[tuple[str, ...]] = ()
    #: Parameters for ``mvframe demo`` (None: the demo leaves this editor out).
    demo_params: ClassVar[dict[str, Any] | None] = None

    def check(self, scene: Scene, params: Params) -> None:
        """Raise :class:`~mvframe.core.errors.InputError` when ``params`` do not fit
        ``scene`` (called before any work; the default checks nothing)."""

    @abstractmethod
    def apply(self, scene: Scene, params: Params, ctx: RunContext) -> Scene: ...


class Renderer(Component):
    """``(Scene, Camera) -> image`` for new viewpoints.

    ``render`` returns float32 linear RGB (H, W, 3) and a dict of auxiliary buffers (e.g.
    ``coverage``). ``exclude`` lists view ids not to use (leave-one-out evaluation).
    """

    requires: ClassVar[tuple[str, ...]] = ()

    @abstractmethod
    def render(self, scene: Scene, camera: Camera, params: Params, ctx: RunContext,
               exclude: tuple[str, ...] = ()) -> tuple[np.ndarray, dict[str, np.ndarray]]: ...


class BufferGenerator(Component):
    """Computes one kind of image-space buffer for one view.

    ``channels`` names the channels of the (H, W, C) float32 result. ``depends_on`` says
    which parts of the scene the result depends on (``camera``, ``proxy``, ``image``,
    ``masks``, ``lighting``); the cache key is built from exactly those. Bump ``version``
    when the computation changes.
    """

    channels: ClassVar[tuple[str, ...]]
    depends_on: ClassVar[tuple[str, ...]] = ("camera", "proxy")
    version: ClassVar[str] = "1"

    @abstractmethod
    def compute(self, scene: Scene, view: View, params: Params,
                ctx: RunContext) -> np.ndarray: ...


class DatasetAdapter(Component):
    """Reads a foreign capture format into a :class:`Scene`.

    ``detect`` looks at content (not folder names only) and returns a confidence in [0, 1]
    (0: not this format). ``load`` builds an editable scene staged in ``staging`` whose
    views may reference the original image files (they are copied when the scene is
    saved); it decodes no image beyond headers unless it must (undistortion, RAW).
    """

    extensions: ClassVar[tuple[str, ...]] = ()
    looks_for: ClassVar[str] = ""

    @abstractmethod
    def detect(self, path: Path) -> float: ...

    @abstractmethod
    def load(self, path: Path, params: Params, staging: Path, ctx: RunContext) -> Scene: ...


class Exporter(Component):
    """Writes a :class:`Scene` in a foreign format into an (empty, temporary) folder."""

    @abstractmethod
    def export(self, scene: Scene, out: Path, params: Params, ctx: RunContext) -> None: ...


class Trainer(Component):
    """Trains a plugin's network: resumable and checkpointed. ``train`` returns a summary."""

    @abstractmethod
    def train(self, params: Params, ctx: RunContext) -> dict[str, Any]: ...


class Benchmark(Component):
    """Measures a method against its baselines. ``run`` returns the benchmark's JSON object
    without ``machine`` (the runner adds it): ``{"benchmark", "scene", "ours", "results":
    {method: {metric: value}}}`` with the metric keys of docs/benchmarks.md."""

    needs_scene: ClassVar[bool] = True

    @abstractmethod
    def run(self, scene_path: Path | None, params: Params, ctx: RunContext) -> dict[str, Any]: ...


class Synthesizer(Component):
    """Generates a ground-truth scene (``mvframe synth NAME``): renders into ``out`` (an
    empty temporary folder, renamed into place by the caller) a scene folder that
    :meth:`Scene.load` reads, plus its ground truth under ``gt/``."""

    @abstractmethod
    def generate(self, params: Params, out: Path, ctx: RunContext) -> None: ...


class Reconstructor(Component):
    """Builds a scene's proxy from its images (``mvframe reconstruct``): structure from
    motion when there are no poses, multi-view stereo, depth fusion into a mesh.

    ``reconstruct`` receives a scene folder or an image folder and returns a new scene
    staged in ``staging`` (the caller writes it to ``--out`` atomically)."""

    @abstractmethod
    def reconstruct(self, path: Path, params: Params, staging: Path,
                    ctx: RunContext) -> Scene: ...
