"""mvframe's built-in plugin: the reference renderer ``ulr``, the proxy depth and normal
buffers, the example scene and the core benchmarks. Registered through the entry-point
group ``mvframe.plugins`` exactly like any third-party plugin."""

from __future__ import annotations

from .core.hookspecs import hookimpl


@hookimpl
def mvframe_renderers():
    from .core.ulr import ULR

    return [ULR]


@hookimpl
def mvframe_buffer_generators():
    from .core.ulr import DepthBuffer, NormalBuffer

    return [DepthBuffer, NormalBuffer]


@hookimpl
def mvframe_synthesizers():
    from .core.example import ExampleRoom

    return [ExampleRoom]


@hookimpl
def mvframe_benchmarks():
    from .core.benchmarks import RaycastBenchmark, StreamBenchmark, ULRBenchmark

    return [RaycastBenchmark, ULRBenchmark, StreamBenchmark]
