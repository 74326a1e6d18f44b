"""Registers the dataset adapters, exporters and scene synthesizers with mvframe."""

from __future__ import annotations

from mvframe import hookimpl


@hookimpl
def mvframe_dataset_adapters():
    from .formats import ADAPTERS

    return list(ADAPTERS)


@hookimpl
def mvframe_exporters():
    from .formats import EXPORTERS

    return list(EXPORTERS)


@hookimpl
def mvframe_synthesizers():
    from .synth import SYNTHESIZERS

    return list(SYNTHESIZERS)


@hookimpl
def mvframe_reconstructors():
    from .reconstruct import RECONSTRUCTORS

    return list(RECONSTRUCTORS)


@hookimpl
def mvframe_benchmarks():
    from .formats.bench import ImportBenchmark
    from .reconstruct import BENCHMARKS as reconstruct_benchmarks

    return [ImportBenchmark, *reconstruct_benchmarks]
