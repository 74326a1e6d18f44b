"""The plugin manager: loads the entry-point group ``mvframe.plugins`` and collects what
each plugin contributes, by kind. A plugin that fails to import or register is recorded
as broken (``mvframe plugins`` shows it) and skipped; it never breaks the rest."""

from __future__ import annotations

import importlib.metadata as md
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pluggy

from . import hookspecs
from .components import (
    Benchmark,
    BufferGenerator,
    Component,
    DatasetAdapter,
    Editor,
    Exporter,
    Reconstructor,
    Renderer,
    Synthesizer,
    Trainer,
)
from .errors import InputError, UnknownComponentError

ENTRY_POINT_GROUP = "mvframe.plugins"

#: kind -> (hook name, base class)
KINDS: dict[str, tuple[str, type[Component]]] = {
    "editor": ("mvframe_editors", Editor),
    "renderer": ("mvframe_renderers", Renderer),
    "buffer": ("mvframe_buffer_generators", BufferGenerator),
    "adapter": ("mvframe_dataset_adapters", DatasetAdapter),
    "exporter": ("mvframe_exporters", Exporter),
    "trainer": ("mvframe_trainers", Trainer),
    "benchmark": ("mvframe_benchmarks", Benchmark),
    "synthesizer": ("mvframe_synthesizers", Synthesizer),
    "reconstructor": ("mvframe_reconstructors", Reconstructor),
}


@dataclass
class Entry:
    """One contributed component (or a broken plugin, with ``error`` set)."""

    name: str
    kind: str
    plugin: str
    version: str
    status: str = "ok"
    cls: type[Any] | None = None
    summary: str = ""
    error: str = ""

    def as_json(self) -> dict[str, Any]:
        d = {"name": self.name, "kind": self.kind, "plugin": self.plugin,
             "version": self.version, "status": self.status, "summary": self.summary}
        if self.error:
            d["error"] = self.error
        return d


@dataclass
class PluginManager:
    """Everything installed, by kind. ``PluginManager.load()`` reads the entry points;
    ``register(module, name)`` adds a plugin object directly (tests, embedding)."""

    pm: pluggy.PluginManager = field(default_factory=lambda: _new_pm())
    entries: list[Entry] = field(default_factory=list)
    broken: list[Entry] = field(default_factory=list)
    _versions: dict[str, str] = field(default_factory=dict)
    _collected: bool = False

    @classmethod
    def load(cls, entry_points: bool = True) -> PluginManager:
        self = cls()
        if entry_points:
            for ep in sorted(md.entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name):
                version = ep.dist.version if ep.dist is not None else "?"
                dist = ep.dist.name if ep.dist is not None else ep.name
                label = ep.name if dist == "mvframe" else f"{dist}:{ep.name}"
                try:
                    obj = ep.load()
                except Exception as exc:  # noqa: BLE001 - a broken plugin must not break us
                    self._broken(label, version, f"import failed: {_short(exc)}")
                    continue
                self.register(obj, label, version)
        return self

    def register(self, plugin: object, name: str, version: str = "?") -> None:
        try:
            self.pm.register(plugin, name=name)
        except Exception as exc:  # noqa: BLE001
            self._broken(name, version, f"registration failed: {_short(exc)}")
            return
        self._versions[name] = version
        self._collected = False

    def _broken(self, name: str, version: str, error: str) -> None:
        self.broken.append(Entry(name=name, kind="plugin", plugin=name, version=version,
                                 status="broken", error=error))

    def _collect(self) -> None:
        if self._collected:
            return
        self.entries = []
        seen: dict[tuple[str, str], Entry] = {}
        failed: set[str] = {b.plugin for b in self.broken}
        for kind, (hook, base) in KINDS.items():
            caller = getattr(self.pm.hook, hook)
            for impl in caller.get_hookimpls():  # registration order: the first one wins
                pname = impl.plugin_name
                version = self._versions.get(pname, "?")
                try:
                    classes = list(impl.function() or [])
                except Exception as exc:  # noqa: BLE001
                    if pname not in failed:
                        failed.add(pname)
                        self._broken(pname, version, f"{hook} failed: {_short(exc)}")
                    continue
                for c in classes:
                    problem = _check_component(c, base)
                    cname = getattr(c, "name", repr(c))
                    if problem:
                        self.entries.append(Entry(str(cname), kind, pname, version, "broken",
                                                  error=problem))
                        continue
                    key = (kind, c.name)
                    if key in seen:
                        self.entries.append(Entry(c.name, kind, pname, version, "conflict",
                                                  cls=c, error=f"{kind} {c.name!r} is already "
                                                  f"provided by {seen[key].plugin}"))
                        continue
                    e = Entry(c.name, kind, pname, version, "ok", cls=c, summary=c.summary)
                    seen[key] = e
                    self.entries.append(e)
        self._collected = True

    # -- queries ------------------------------------------------------------------------
    def all(self) -> list[Entry]:
        self._collect()
        return self.entries + self.broken

    def available(self, kind: str) -> list[Entry]:
        self._collect()
        return [e for e in self.entries if e.kind == kind and e.status == "ok"]

    def names(self, kind: str) -> list[str]:
        return sorted(e.name for e in self.available(kind))

    def entry(self, kind: str, name: str) -> Entry:
        for e in self.available(kind):
            if e.name == name:
                return e
        names = ", ".join(self.names(kind)) or "none installed"
        raise UnknownComponentError(f"unknown {kind} {name!r} (available: {names})")

    def get(self, kind: str, name: str) -> Any:
        """An instance of the named component of a kind; the error lists what exists."""
        e = self.entry(kind, name)
        assert e.cls is not None
        return e.cls()

    def detect_dataset(self, path: Path) -> str:
        """The adapter name for ``path``: a plugin's ``mvframe_detect_dataset`` answer, else
        the most confident adapter's ``detect``."""
        try:
            name = self.pm.hook.mvframe_detect_dataset(path=path)
        except Exception:  # noqa: BLE001 - a broken detector does not decide
            name = None
        if name:
            return name
        best, best_score = None, 0.0
        # available() lists only "ok" entries, which always carry their class
        adapters = [(e.name, e.cls) for e in self.available("adapter") if e.cls is not None]
        for aname, acls in adapters:
            try:
                score = float(acls().detect(path))
            except Exception:  # noqa: BLE001
                score = 0.0
            if score > best_score:
                best, best_score = aname, score
        if best is None:
            looked = "; ".join(f"{aname}: {acls.looks_for or acls.summary}"
                               for aname, acls in adapters) or "no adapter installed"
            raise InputError(f"{path}: no adapter recognises this (looked for {looked}); "
                             "pass --format to choose one")
        return best


def _new_pm() -> pluggy.PluginManager:
    pm = pluggy.PluginManager(hookspecs.PROJECT)
    pm.add_hookspecs(hookspecs)
    return pm


def _check_component(c: Any, base: type[Component]) -> str:
    if not isinstance(c, type) or not issubclass(c, base):
        return f"{c!r} is not a subclass of {base.__name__}"
    if not isinstance(getattr(c, "name", None), str) or not c.name:
        return f"{c.__name__} has no name"
    abstract = getattr(c, "__abstractmethods__", None)
    if abstract:
        return f"{c.__name__} does not implement {', '.join(sorted(abstract))}"
    return ""


def _short(exc: BaseException) -> str:
    tb = traceback.extract_tb(exc.__traceback__)
    where = f" ({Path(tb[-1].filename).name}:{tb[-1].lineno})" if tb else ""
    return f"{type(exc).__name__}: {exc}{where}"
