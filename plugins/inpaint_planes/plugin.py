"""Registers the inpaint_planes editor and benchmark with mvframe."""

from __future__ import annotations

from mvframe import hookimpl


@hookimpl
def mvframe_editors():
    from .editor import Inpaint

    return [Inpaint]


@hookimpl
def mvframe_benchmarks():
    from .bench import InpaintBenchmark

    return [InpaintBenchmark]
