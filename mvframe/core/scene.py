"""The Scene: views (camera, image, mask layers), proxy, lighting and edit history, living
in a folder with a versioned ``scene.json``.

Images and masks are never held by the scene: a :class:`View` knows where its files are
and decodes them on request, so a 300-view scene streams. A scene loaded from disk is
read-only; :meth:`Scene.derive` makes an editable copy that writes every new file into its
own staging folder, which is how editors return a new scene without touching their input.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated, Any, Final, Literal

import numpy as np
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, model_validator

from . import imageio
from .camera import Camera, Vector3
from .errors import ImageReadError, InputError, SceneFormatError
from .paths import check_relative, file_digest, resolve_inside, tree_digest

SCENE_FORMAT: Final = "mvframe.scene"
SCENE_VERSION = 1
SCENE_FILE = "scene.json"

RelPath = Annotated[str, AfterValidator(check_relative)]


# -- the scene.json schema ----------------------------------------------------------------------
class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", arbitrary_types_allowed=True)


class ImageRecord(_Strict):
    path: RelPath
    encoding: imageio.Encoding = "srgb8"


class ViewRecord(_Strict):
    id: str = Field(min_length=1)
    camera: Camera
    image: ImageRecord
    masks: dict[str, RelPath] = Field(default_factory=dict)
    metadata: dict[str, Any] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _ids(self) -> ViewRecord:
        if self.camera.id != self.id:
            raise ValueError(f"camera.id {self.camera.id!r} differs from the view id {self.id!r}")
        return self


class ProxyRecord(_Strict):
    mesh: RelPath
    attributes: RelPath | None = None


class Sun(_Strict):
    """The sun: ``direction`` a unit vector from the scene towards the sun (world frame)."""

    direction: Vector3
    color: tuple[float, float, float] | None = None

    @model_validator(mode="after")
    def _unit(self) -> Sun:
        n = float(np.linalg.norm(self.direction))
        if not 0.999 < n < 1.001:
            raise ValueError(f"sun direction must be a unit vector (norm {n:.4f})")
        return self


class Lighting(_Strict):
    sun: Sun | None = None
    sky: dict[str, Any] | None = None
    indoor_lights: list[dict[str, Any]] = Field(default_factory=list)


class EditRecord(_Strict):
    """One step of a scene's history."""

    editor: str
    plugin: str
    plugin_version: str
    params: dict[str, Any]
    input_digest: str
    time: str
    seconds: float | None = None


class SceneModel(_Strict):
    """What ``scene.json`` holds (validated on load and on save)."""

    format: Literal["mvframe.scene"] = SCENE_FORMAT
    version: int = SCENE_VERSION
    name: str = ""
    up: Vector3 | None = None
    metric_scale: float | None = Field(default=None, gt=0,
                                       description="metres per scene unit, when known")
    views: list[ViewRecord]
    proxy: ProxyRecord | None = None
    lighting: Lighting = Field(default_factory=Lighting)
    files: dict[str, RelPath] = Field(default_factory=dict,
                                      description="named extra files or folders (e.g. gt)")
    metadata: dict[str, Any] = Field(default_factory=dict)
    history: list[EditRecord] = Field(default_factory=list)

    @model_validator(mode="after")
    def _checks(self) -> SceneModel:
        if self.version > SCENE_VERSION:
            raise ValueError(f"scene version {self.version} is newer than this mvframe "
                             f"understands ({SCENE_VERSION})")
        ids = [v.id for v in self.views]
        dup = sorted({i for i in ids if ids.count(i) > 1})
        if dup:
            raise ValueError(f"duplicate view ids: {', '.join(dup)}")
        if not self.views:
            raise ValueError("a scene needs at least one view")
        return self


def format_validation_error(source: str, err: ValidationError) -> str:
    """One line naming each failing field of a pydantic error, as ``views.3.camera.fx``."""
    parts = []
    for e in err.errors()[:5]:
        loc = ".".join(str(x) for x in e["loc"]) or "(top level)"
        parts.append(f"{loc}: {e['msg']}")
    more = f" (and {err.error_count() - 5} more)" if err.error_count() > 5 else ""
    return f"{source}: invalid scene: " + "; ".join(parts) + more


# -- runtime objects --------------------------------------------------------------------------
@dataclass(frozen=True)
class View:
    """One photo of a scene: its camera, where its image and masks are, its metadata."""

    id: str
    camera: Camera
    image_path: Path
    encoding: imageio.Encoding = "srgb8"
    mask_paths: Mapping[str, Path] = field(default_factory=dict)
    metadata: Mapping[str, Any] = field(default_factory=dict)

    @property
    def size(self) -> tuple[int, int]:
        return self.camera.size

    def image(self) -> np.ndarray:
        """Decode the image: float32 linear RGB (H, W, 3). Not cached."""
        img = imageio.read_image(self.image_path, self.encoding, what=f"view {self.id!r}")
        if img.shape[:2] != (self.camera.height, self.camera.width):
            raise InputError(
                f"{self.image_path} (view {self.id!r}): image is {img.shape[1]}x{img.shape[0]}"
                f" but its camera says {self.camera.width}x{self.camera.height}"
            )
        return img

    @property
    def mask_layers(self) -> tuple[str, ...]:
        return tuple(self.mask_paths)

    def mask(self, layer: str) -> np.ndarray | None:
        """The bool (H, W) mask of a layer, or None when this view has no such layer."""
        p = self.mask_paths.get(layer)
        if p is None:
            return None
        m = imageio.read_mask(p, what=f"view {self.id!r}, mask layer {layer!r}")
        if m.shape != (self.camera.height, self.camera.width):
            raise InputError(f"{p} (view {self.id!r}, mask {layer!r}): size {m.shape[::-1]} "
                             f"differs from the camera's {self.camera.size}")
        return m


class Scene:
    """A multi-view scene. See the module docstring for the read-only / derive rule."""

    def __init__(self, views: list[View], *, name: str = "", up=None,
                 metric_scale: float | None = None, proxy_mesh: Path | None = None,
                 proxy_attributes: Path | None = None, lighting: Lighting | None = None,
                 files: Mapping[str, Path] | None = None,
                 metadata: Mapping[str, Any] | None = None,
                 history: list[EditRecord] | None = None, root: Path | None = None,
                 staging: Path | None = None):
        if not views:
            raise InputError("a scene needs at least one view")
        self._views = list(views)
        self._index = {v.id: i for i, v in enumerate(self._views)}
        if len(self._index) != len(self._views):
            raise InputError("duplicate view ids in scene")
        self.name = name
        self._up = None if up is None else np.asarray(up, dtype=np.float64)
        self.metric_scale = metric_scale
        self.proxy_mesh = proxy_mesh
        self.proxy_attributes = proxy_attributes
        self.lighting = lighting or Lighting()
        self.files = dict(files or {})
        self.metadata: dict[str, Any] = dict(metadata or {})
        self.history: list[EditRecord] = list(history or [])
        self.root = root
        self.staging = staging
        self._proxy = None
        self._proxy_obj_set = False

    # -- loading -----------------------------------------------------------------------------
    @classmethod
    def load(cls, folder: str | Path) -> Scene:
        """Load and validate ``folder/scene.json``; decodes no image."""
        folder = Path(folder)
        sj = folder / SCENE_FILE
        if not folder.is_dir():
            raise InputError(f"{folder}: scene folder not found")
        if not sj.is_file():
            raise SceneFormatError(f"{folder}: not an mvframe scene (no {SCENE_FILE})")
        try:
            data = json.loads(sj.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise SceneFormatError(f"{sj}: not valid JSON ({exc})") from None
        try:
            model = SceneModel.model_validate(data)
        except ValidationError as err:
            raise SceneFormatError(format_validation_error(str(sj), err)) from None
        return cls.from_model(model, folder)

    @classmethod
    def from_model(cls, model: SceneModel, root: Path) -> Scene:
        """Build a scene from a validated model whose paths are relative to ``root``."""
        root = Path(root)

        def res(rel: str, what: str) -> Path:
            return resolve_inside(root, rel, what)

        views = []
        for i, v in enumerate(model.views):
            views.append(View(
                id=v.id, camera=v.camera,
                image_path=res(v.image.path, f"views.{i}.image.path"),
                encoding=v.image.encoding,
                mask_paths={k: res(p, f"views.{i}.masks.{k}") for k, p in v.masks.items()},
                metadata=dict(v.metadata),
            ))
        missing = [(v.id, v.image_path) for v in views if not v.image_path.is_file()]
        missing += [(v.id, p) for v in views for p in v.mask_paths.values() if not p.is_file()]
        if missing:
            vid, p = missing[0]
            more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
            raise ImageReadError(f"{p} (view {vid!r}): file not found{more}")
        pm = pa = None
        if model.proxy is not None:
            pm = res(model.proxy.mesh, "proxy.mesh")
            if model.proxy.attributes:
                pa = res(model.proxy.attributes, "proxy.attributes")
        return cls(views, name=model.name, up=model.up, metric_scale=model.metric_scale,
                   proxy_mesh=pm, proxy_attributes=pa, lighting=model.lighting,
                   files={k: res(p, f"files.{k}") for k, p in model.files.items()},
                   metadata=model.metadata, history=model.history, root=root)

    # -- views ---------------------------------------------------------------------------------
    @property
    def views(self) -> tuple[View, ...]:
        return tuple(self._views)

    def __len__(self) -> int:
        return len(self._views)

    def __iter__(self) -> Iterator[View]:
        return iter(tuple(self._views))

    @property
    def view_ids(self) -> tuple[str, ...]:
        return tuple(v.id for v in self._views)

    def view(self, view_id: str) -> View:
        """The view with this id; the error lists the ids that exist."""
        i = self._index.get(view_id)
        if i is None:
            ids = ", ".join(self.view_ids[:10]) + (" ..." if len(self) > 10 else "")
            raise InputError(f"no view {view_id!r} in scene (views: {ids})")
        return self._views[i]

    @property
    def cameras(self) -> tuple[Camera, ...]:
        return tuple(v.camera for v in self._views)

    # -- geometry and lighting --------------------------------------------------------------
    @property
    def up(self) -> np.ndarray:
        """World up: as recorded, else the normalised median camera up (thesis 3.3.1)."""
        if self._up is not None:
            return self._up
        ups = np.array([c.up for c in self.cameras])
        m = np.median(ups, axis=0)
        n = np.linalg.norm(m)
        return m / n if n > 0 else np.array([0.0, 0.0, 1.0])

    @property
    def has_proxy(self) -> bool:
        return self._proxy is not None or self.proxy_mesh is not None

    @property
    def proxy(self):
        """The :class:`~mvframe.core.proxy.Proxy`, loaded on first use; None without one."""
        if self._proxy is None and self.proxy_mesh is not None:
            from .proxy import Proxy

            self._proxy = Proxy.load(self.proxy_mesh, self.proxy_attributes)
        return self._proxy

    def extent(self) -> float:
        """Scene scale: the proxy's bounding-box diagonal, else that of the camera centres
        (at least the mean distance to their centroid)."""
        if self.has_proxy:
            return self.proxy.extent()
        c = np.array([cam.center for cam in self.cameras])
        diag = float(np.linalg.norm(c.max(0) - c.min(0)))
        return max(diag, float(np.linalg.norm(c - c.mean(0), axis=1).mean()), 1e-9)

    # -- editing (derived scenes only) ----------------------------------------------------------
    def derive(self, staging: str | Path) -> Scene:
        """An editable copy whose new files go to ``staging``; this scene is untouched."""
        staging = Path(staging)
        staging.mkdir(parents=True, exist_ok=True)
        s = Scene(self._views, name=self.name, up=self._up, metric_scale=self.metric_scale,
                  proxy_mesh=self.proxy_mesh, proxy_attributes=self.proxy_attributes,
                  lighting=self.lighting.model_copy(deep=True), files=self.files,
                  metadata=json.loads(json.dumps(self.metadata)), history=self.history,
                  root=None, staging=staging)
        s._proxy = self._proxy
        return s

    def _writable(self) -> Path:
        if self.staging is None:
            raise RuntimeError("this scene is read-only; call derive() to edit a copy")
        return self.staging

    def _replace_view(self, view_id: str, **changes) -> View:
        i = self._index.get(view_id)
        if i is None:
            self.view(view_id)  # raises with the list of ids
        assert i is not None
        v = replace(self._views[i], **changes)
        self._views[i] = v
        return v

    def _unique(self, rel: str) -> Path:
        p = self._writable() / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        k = 1
        while p.exists():
            p = p.with_name(f"{p.stem.split('~')[0]}~{k}{p.suffix}")
            k += 1
        return p

    def set_image(self, view_id: str, image: np.ndarray,
                  encoding: imageio.Encoding | None = None) -> None:
        """Write a new image for a view (float32 linear RGB, camera-sized) to staging."""
        v = self.view(view_id)
        if image.shape[:2] != (v.camera.height, v.camera.width):
            raise ValueError(f"set_image({view_id!r}): shape {image.shape} does not match the "
                             f"camera {v.camera.size}")
        enc = encoding or v.encoding
        p = self._unique(f"images/{safe_file_name(view_id)}{imageio.extension_for(enc)}")
        imageio.write_image(p, image, enc)
        self._replace_view(view_id, image_path=p, encoding=enc)

    def set_image_file(self, view_id: str, path: Path,
                       encoding: imageio.Encoding | None = None) -> None:
        """Point a view at an existing image file (copied into the scene when saved)."""
        self.view(view_id)
        self._writable()
        self._replace_view(view_id, image_path=Path(path),
                           encoding=encoding or imageio.default_encoding(path))

    def set_mask(self, view_id: str, layer: str, mask: np.ndarray | None) -> None:
        """Write (or with None, drop) a view's mask layer."""
        v = self.view(view_id)
        masks = dict(v.mask_paths)
        if mask is None:
            masks.pop(layer, None)
        else:
            if mask.shape != (v.camera.height, v.camera.width):
                raise ValueError(f"set_mask({view_id!r}, {layer!r}): shape {mask.shape} does "
                                 f"not match the camera {v.camera.size}")
            p = self._unique(f"masks/{safe_file_name(layer)}/{safe_file_name(view_id)}.png")
            imageio.write_mask(p, mask)
            masks[layer] = p
        self._replace_view(view_id, mask_paths=masks)

    def set_camera(self, view_id: str, camera: Camera) -> None:
        self._writable()
        if camera.id != view_id:
            camera = camera.model_copy(update={"id": view_id})
        self._replace_view(view_id, camera=camera)

    def set_view_metadata(self, view_id: str, **values: Any) -> None:
        self._writable()
        md = dict(self.view(view_id).metadata)
        md.update(values)
        self._replace_view(view_id, metadata=md)

    def set_proxy(self, proxy) -> None:
        """Replace the proxy (written to staging now; None removes it)."""
        st = self._writable()
        if proxy is None:
            self._proxy, self.proxy_mesh, self.proxy_attributes = None, None, None
            return
        mesh = self._unique("proxy/mesh.ply")
        attrs = mesh.with_suffix(".npz") if proxy.has_attributes else None
        proxy.save(mesh, attrs)
        del st
        self._proxy, self.proxy_mesh, self.proxy_attributes = proxy, mesh, attrs

    def set_up(self, up) -> None:
        self._writable()
        u = np.asarray(up, dtype=np.float64)
        self._up = u / np.linalg.norm(u)

    def add_file(self, name: str, path: Path) -> None:
        """Attach a named file or folder (e.g. ``gt``) that travels with the scene."""
        self._writable()
        self.files[name] = Path(path)

    def add_history(self, record: EditRecord) -> None:
        self._writable()
        self.history.append(record)

    # -- identity -------------------------------------------------------------------------
    def digest(self) -> str:
        """sha256 of the scene's content: cameras, metadata and the bytes of every file."""
        h = hashlib.sha256()
        h.update(json.dumps(self._describe(), sort_keys=True, default=str).encode())
        for v in self._views:
            h.update(file_digest(v.image_path).encode())
            for k in sorted(v.mask_paths):
                h.update(k.encode() + file_digest(v.mask_paths[k]).encode())
        for p in (self.proxy_mesh, self.proxy_attributes):
            if p is not None:
                h.update(file_digest(p).encode())
        for k in sorted(self.files):
            h.update(k.encode() + tree_digest(self.files[k]).encode())
        return h.hexdigest()

    def proxy_digest(self) -> str:
        """sha256 of the proxy files ('' without a proxy): what proxy buffers depend on."""
        h = hashlib.sha256()
        for p in (self.proxy_mesh, self.proxy_attributes):
            if p is not None:
                h.update(file_digest(p).encode())
        return h.hexdigest() if self.proxy_mesh else ""

    def _describe(self) -> dict[str, Any]:
        return {
            "name": self.name, "up": None if self._up is None else self._up.tolist(),
            "metric_scale": self.metric_scale,
            "cameras": [v.camera.model_dump(mode="json") for v in self._views],
            "encodings": [v.encoding for v in self._views],
            "lighting": self.lighting.model_dump(mode="json"), "metadata": self.metadata,
            "history": [r.model_dump(mode="json") for r in self.history],
        }

    # -- saving ---------------------------------------------------------------------------------
    def save(self, folder: str | Path, *, overwrite: bool = False) -> None:
        """Write the scene to ``folder`` atomically (whole or not at all)."""
        from .paths import atomic_directory

        with atomic_directory(folder, overwrite=overwrite) as tmp:
            self.write_into(tmp)

    def write_into(self, folder: Path, move_from: Path | None = None) -> None:
        """Write the scene's files and ``scene.json`` into an existing empty folder.

        Files under ``move_from`` (a staging area about to be deleted) are moved instead of
        copied. Paths are laid out as ``images/``, ``masks/LAYER/``, ``proxy/``.
        """
        folder = Path(folder)
        used: set[str] = set()

        def place(src: Path, rel: str) -> str:
            rel = rel.replace("\\", "/")
            stem, dot, ext = rel.rpartition(".")
            if not dot:
                stem, ext = rel, ""
            k = 1
            while rel in used:
                rel = f"{stem}~{k}{'.' if ext else ''}{ext}"
                k += 1
            used.add(rel)
            dst = folder / rel
            dst.parent.mkdir(parents=True, exist_ok=True)
            if not src.exists():
                raise InputError(f"{src}: file referenced by the scene is missing")
            if move_from is not None and _inside(src, move_from):
                shutil.move(str(src), dst)
            elif src.is_dir():
                shutil.copytree(src, dst)
            else:
                shutil.copy2(src, dst)
            return rel

        views = []
        for v in self._views:
            img = place(v.image_path, f"images/{safe_file_name(v.id)}{v.image_path.suffix.lower()}")
            masks = {k: place(p, f"masks/{safe_file_name(k)}/{safe_file_name(v.id)}.png")
                     for k, p in v.mask_paths.items()}
            views.append(ViewRecord(id=v.id, camera=v.camera,
                                    image=ImageRecord(path=img, encoding=v.encoding),
                                    masks=masks, metadata=dict(v.metadata)))
        proxy = None
        if self.proxy_mesh is not None:
            mesh = place(self.proxy_mesh, f"proxy/mesh{self.proxy_mesh.suffix.lower()}")
            attrs = (place(self.proxy_attributes, "proxy/attributes.npz")
                     if self.proxy_attributes is not None else None)
            proxy = ProxyRecord(mesh=mesh, attributes=attrs)
        files = {k: place(p, safe_file_name(k) + (p.suffix if p.is_file() else ""))
                 for k, p in self.files.items()}
        model = SceneModel(name=self.name, up=self._up, metric_scale=self.metric_scale,
                           views=views, proxy=proxy, lighting=self.lighting, files=files,
                           metadata=self.metadata, history=self.history)
        (folder / SCENE_FILE).write_text(model.model_dump_json(indent=1))

    # -- constructors -----------------------------------------------------------------------
    @classmethod
    def new(cls, staging: str | Path, cameras: list[Camera], images: list[Path],
            encodings: Sequence[imageio.Encoding] | None = None, **kw) -> Scene:
        """A new editable scene from cameras and image files (adapters build scenes so)."""
        encs = encodings or [imageio.default_encoding(p) for p in images]
        views = [View(id=c.id, camera=c, image_path=Path(p), encoding=e)
                 for c, p, e in zip(cameras, images, encs, strict=True)]
        staging = Path(staging)
        staging.mkdir(parents=True, exist_ok=True)
        return cls(views, staging=staging, **kw)

    def __repr__(self) -> str:
        where = self.root or self.staging
        return f"Scene({len(self)} views, proxy={self.has_proxy}, at {where})"


def edit_record(editor: str, plugin: str, version: str, params: dict[str, Any],
                input_digest: str, seconds: float | None = None) -> EditRecord:
    """An :class:`EditRecord` stamped with the current UTC time."""
    return EditRecord(editor=editor, plugin=plugin, plugin_version=version, params=params,
                      input_digest=input_digest,
                      time=datetime.now(UTC).isoformat(timespec="seconds"), seconds=seconds)


def safe_file_name(name: str) -> str:
    """A file-name-safe version of a view id or layer name (what every file named after
    one uses)."""
    out = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in name)
    return out.strip(".") or "_"


def _inside(p: Path, root: Path) -> bool:
    p, root = p.resolve(), root.resolve()
    return p == root or root in p.parents
