"""Registers the inpaint_planes editor and benchmark with mvframe."""

from __future__ import annotations

from mvframe import hookimpl


@hookimpl
def mvframe_editors():
    return []


@hookimpl
def mvframe_benchmarks():
    return []
