"""Registers the sun_relight editor, renderer, buffer generators, trainer and benchmark with
mvframe."""

from __future__ import annotations

from mvframe import hookimpl


@hookimpl
def mvframe_editors():
    from .editor import Relight

    return [Relight]


@hookimpl
def mvframe_renderers():
    from .render import RelightRenderer

    return [RelightRenderer]


@hookimpl
def mvframe_buffer_generators():
    from .buffers import BUFFER_GENERATORS

    return list(BUFFER_GENERATORS)


@hookimpl
def mvframe_trainers():
    from .train import TRAINERS

    return list(TRAINERS)


@hookimpl
def mvframe_benchmarks():
    from .bench import RelightBenchmark, SunBenchmark

    return [RelightBenchmark, SunBenchmark]
