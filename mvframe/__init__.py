"""mvframe: edit and render multi-view photo captures.

This module is the public API that plugins import; nothing else of ``mvframe`` is theirs
to rely on.
"""

from __future__ import annotations

from .core import geo, geometry, imageio, metrics, units
from .core.benchmarks import machine_info, measure
from .core.buffers import Buffer, BufferCache
from .core.camera import Camera
from .core.components import (
    Benchmark,
    BufferGenerator,
    DatasetAdapter,
    Editor,
    Exporter,
    NoParams,
    Params,
    Reconstructor,
    Renderer,
    Synthesizer,
    Trainer,
)
from .core.context import RunContext
from .core.errors import (
    ImageReadError,
    InputError,
    MvframeError,
    RequirementError,
    SceneFormatError,
    UnknownComponentError,
)
from .core.hookspecs import hookimpl
from .core.proxy import Hits, Proxy
from .core.scene import EditRecord, Lighting, Scene, Sun, View, safe_file_name

__version__ = "0.1.0"

__all__ = [
    "Benchmark", "Buffer", "BufferCache", "BufferGenerator", "Camera", "DatasetAdapter",
    "EditRecord", "Editor", "Exporter", "Hits", "ImageReadError", "InputError", "Lighting",
    "MvframeError", "NoParams", "Params", "Proxy", "Reconstructor", "Renderer",
    "RequirementError", "RunContext",
    "Scene", "SceneFormatError", "Sun", "Synthesizer", "Trainer", "UnknownComponentError",
    "View", "geo", "geometry", "hookimpl", "imageio", "machine_info", "measure", "metrics",
    "safe_file_name", "units",
    "__version__",
]
