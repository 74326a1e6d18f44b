# Hook specifications only declare signatures; pluggy never runs their bodies.
# mypy: disable-error-code="empty-body"
"""Every hook of mvframe, in one place (pluggy project ``mvframe``).

A plugin is a module (or object) found through the entry-point group ``mvframe.plugins``
that implements some of these with ``@mvframe.hookimpl``. Built-in components register
exactly like third-party ones.
"""

from __future__ import annotations

from pathlib import Path

import pluggy

PROJECT = "mvframe"
hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)


@hookspec
def mvframe_editors() -> list[type]:
    """Return the :class:`~mvframe.core.components.Editor` classes the plugin provides."""


@hookspec
def mvframe_renderers() -> list[type]:
    """Return the :class:`~mvframe.core.components.Renderer` classes the plugin provides."""


@hookspec
def mvframe_buffer_generators() -> list[type]:
    """Return the :class:`~mvframe.core.components.BufferGenerator` classes provided."""


@hookspec
def mvframe_dataset_adapters() -> list[type]:
    """Return the :class:`~mvframe.core.components.DatasetAdapter` classes provided."""


@hookspec
def mvframe_exporters() -> list[type]:
    """Return the :class:`~mvframe.core.components.Exporter` classes provided."""


@hookspec
def mvframe_trainers() -> list[type]:
    """Return the :class:`~mvframe.core.components.Trainer` classes provided."""


@hookspec
def mvframe_benchmarks() -> list[type]:
    """Return the :class:`~mvframe.core.components.Benchmark` classes provided."""


@hookspec
def mvframe_synthesizers() -> list[type]:
    """Return the :class:`~mvframe.core.components.Synthesizer` classes provided
    (``mvframe synth NAME``)."""


@hookspec
def mvframe_reconstructors() -> list[type]:
    """Return the :class:`~mvframe.core.components.Reconstructor` classes provided
    (``mvframe reconstruct --method NAME``)."""


@hookspec(firstresult=True)
def mvframe_detect_dataset(path: Path) -> str | None:
    """Return the name of the adapter that reads ``path``, or None to pass.

    The first non-None answer wins. Adapters need not implement this: when no plugin
    answers, the core asks every adapter's ``detect`` and picks the most confident.
    """
