"""The ``inpaint`` editor: remove what is selected from every view consistently, by
inpainting in shared rectified planes (thesis chapter 3), cluster by cluster (3.5)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydantic import Field, model_validator

import mvframe

from . import clusters, draws, poisson, resampling, selection, shading
from .assignment import Line3D, assign_view, lines_and_bends
from .extents import ViewData, find_regions, group_regions, set_extents
from .planes import ALPHA_M, Plane, estimate_planes
from .proxyfill import Cleaning, fill_holes, kept_faces, submesh
from .rectified import MAX_SIZE, GroupResult, Settings, inpaint_group
from .rectify import RectifiedGrid, apply_homography, footprint, rays_to_plane
from .reproject import (
    COLOUR_TOL,
    Source,
    at_gain,
    cleaned_depth,
    consensus_fill,
    exposure_gains,
    reproject_fill,
    view_exposures,
    visible,
    with_gain,
)


class InpaintParams(mvframe.Params):
    select_box: tuple[float, float, float, float, float, float] | None = Field(
        None, description="remove what is seen inside this box X0,Y0,Z0,X1,Y1,Z1 (proxy "
        "frame; the box counts as solid, so an object the proxy lacks is removed too)")
    select_mesh: str | None = Field(None, description="remove the proxy surface inside or "
                                    "near this mesh file")
    mask_view: str | None = Field(None, description="view the --mask was drawn in")
    mask: str | None = Field(None, description="mask image drawn in --mask-view (non-zero = "
                             "remove), lifted to 3D and reprojected into every view")
    layer: str = Field("remove", description="mask layer to remove when no selection is "
                       "given (and where the selection is recorded)")
    dilate: int = Field(3, ge=0, le=64, description="grow the masks by this many pixels")
    cluster_size: int = Field(40, ge=2, description="views per camera cluster (3.5)")
    max_planes: int = Field(6, ge=1, le=40, description="planes kept after clustering (few "
                            "planes keep the zones of 3.3.2 few)")
    plane_draws: int = Field(4, ge=1, le=32, description="times the plane stage (3.3.1) "
                             "is drawn; the draw whose planes carry the pixels around the "
                             "selection most consistently into the other views is kept "
                             "(beyond the thesis, docs/inpaint.md; 1: one draw, as the thesis)")
    levels: int = Field(0, ge=0, le=8, description="cascaded resolution levels (3.4.1.2): "
                        "each target pixel is filled at the level its footprint needs "
                        "(0: as many as a group's footprints span, at most 8; 1: one "
                        "resolution per rectified image, capped by --max-size)")
    texture: bool = Field(True, description="each cascade level synthesises from its own "
                          "PatchMatch pyramid (line-aware start, eq. 3.12; beyond the "
                          "thesis, docs/inpaint.md); --no-texture: each level from the "
                          "coarser level's fill, resampled, as 3.4.1.2 (smoother where much "
                          "is synthesised)")
    max_size: int = Field(MAX_SIZE, ge=32, le=4096, description="largest side of a rectified "
                          "image in pixels")
    overlays: bool = Field(True, description="write the output scene's inpaint_overlays "
                           "folder: each edited view with the reprojected pixels magenta "
                           "and the synthesised blue (Fig. 3.12)")
    patch_size: int = Field(7, ge=3, le=15, description="PatchMatch patch size (odd)")
    gamma: float = Field(10.0, ge=0, description="weight of the proxy distance in eq. 3.8")
    shadows: shading.Shadows = Field(
        "auto", description="the removed objects' cast shadows and the sky they hid from "
        "their surroundings: 'keep' leaves them, as chapter 3 does; 'contact' fills, with "
        "the selection, the ground beside them darker than any shadow around it (the black "
        "band under a car); 'remove' does that, fills their cast shadow and undoes the rest "
        "in every view through the proxy (needs the sun direction in the scene's "
        "lighting); 'auto': 'remove' where the scene's lighting has a sun, 'contact' "
        "otherwise (docs/inpaint.md)")
    cleaning: Cleaning = Field(
        "vote", description="how the proxy is cleaned of the removed objects (3.4.3.3): "
        "'visible' removes a vertex seen in a target and never outside one, as the thesis; "
        "'vote' removes it when it is seen in targets more often than outside them, which "
        "also drops an object's vertices that an MVS proxy fattens past its masks or leaves "
        "unhidden where it lacks an occluder (docs/inpaint.md)")
    consensus_fill: bool = Field(True, description="where the cleaned proxy has no surface "
                                 "behind the selection, reproject through the assigned plane, "
                                 "and lend wherever the nearest views agree on the point, "
                                 "with their mean colour (beyond the thesis, "
                                 "docs/inpaint.md); --no-consensus-fill: only through the "
                                 "cleaned proxy, as 3.4.4")
    exposure_match: bool = Field(True, description="bring what another view lends to the "
                                 "edited view's exposure and white balance, measured on the "
                                 "surface both see around the selection, and sample the "
                                 "rectified planes at the views' common exposure (beyond the "
                                 "thesis, docs/inpaint.md); --no-exposure-match: as they are")
    seed: int | None = Field(None, description="random seed (default: the run's --seed)")

    @model_validator(mode="after")
    def _one_selection(self) -> InpaintParams:
        given = [self.select_box is not None, self.select_mesh is not None,
                 self.mask is not None or self.mask_view is not None]
        if sum(given) > 1:
            raise ValueError("give at most one of --select-box, --select-mesh, --mask")
        if (self.mask is None) != (self.mask_view is None):
            raise ValueError("--mask and --mask-view go together")
        if self.patch_size % 2 == 0:
            raise ValueError("--patch-size must be odd")
        return self


class Inpaint(mvframe.Editor):
    """Remove objects from every view consistently by inpainting in rectified planes
    (thesis chapter 3). Writes the inpainted images, the inpainted proxy and the mask
    layers ``inpainted``, ``inpainted_reprojected`` and ``inpainted_synthesised`` (and
    ``shadow_removed`` with ``--shadows remove``), and the :data:`OVERLAYS` folder: each
    edited view with those layers shown as in Fig. 3.12 (:func:`overlay`; not with
    ``--no-overlays``)."""

    name = "inpaint"
    summary = "multi-view object removal in rectified planes (thesis ch. 3)"
    requires = ("proxy",)
    Params = InpaintParams
    demo_params = {"layer": "removable", "dilate": 3}

    def check(self, scene: mvframe.Scene, params: InpaintParams) -> None:
        if params.shadows == "remove" and scene.lighting.sun is None:
            raise mvframe.InputError("inpaint --shadows remove: the scene's lighting has no "
                                     "sun direction (scene.json lighting.sun)")
        if params.mask_view is not None:
            scene.view(params.mask_view)
            if not Path(params.mask).is_file():
                raise mvframe.InputError(f"--mask {params.mask}: file not found")
        if params.select_mesh is not None and not Path(params.select_mesh).is_file():
            raise mvframe.InputError(f"--select-mesh {params.select_mesh}: file not found")
        no_selection = params.select_box is None and params.select_mesh is None and \
            params.mask is None
        if no_selection and not any(params.layer in v.mask_paths for v in scene.views):
            raise mvframe.InputError(
                f"inpaint: nothing selected: the scene has no {params.layer!r} mask layer; "
                "give --select-box, --select-mesh or --mask-view/--mask")

    def apply(self, scene: mvframe.Scene, params: InpaintParams,
              ctx: mvframe.RunContext) -> mvframe.Scene:
        t0 = time.perf_counter()
        if params.seed is None:  # the run's seed, as every other random draw of the run
            params = params.model_copy(update={"seed": ctx.seed})
        if params.shadows == "auto":
            params = params.model_copy(update={
                "shadows": "remove" if scene.lighting.sun is not None else "contact"})
        masks = self._masks(scene, params, ctx)
        if not any(masks.count(vid) for vid in masks):
            raise mvframe.InputError("inpaint: the selection covers no pixel in any view")
        full = [vid for vid in masks if masks.count(vid) == np.prod(masks.shape(vid))]
        if full and len(full) == len(scene):
            raise mvframe.InputError("inpaint: the selection covers every pixel of every "
                                     "view: nothing is left to fill it from")
        out = ctx.derive(scene, self.name)
        units = mvframe.units.scene_units(scene)
        ctx.logger.info("inpaint: %.4g metres a unit (%s)", units.metres_per_unit, units.source)
        settings = self._settings(units, params)
        near = settings.alpha
        chosen, scores = self._planes(scene, masks, params, units, near, ctx)
        planes, lines, same = chosen.planes, chosen.lines, chosen.same
        keep = kept_faces(scene, masks, ctx, rule=params.cleaning)
        cleaned, removed = submesh(scene.proxy, keep), submesh(scene.proxy, ~keep)
        shaded = self._shading(scene, out, params, masks, cleaned, removed, units, ctx)
        contact = self._contact(scene, out, params, masks, planes, cleaned, removed, shaded,
                                units, ctx)
        cast = self._cast(scene, out, params, masks, planes, cleaned, removed, shaded,
                          units, ctx)
        for vid, dark in (*shaded.fill.items(), *contact.items(), *cast.items()):
            # too dark to brighten, or the objects' contact or cast shadow: filled with
            # the rest
            masks[vid] = dark if masks.get(vid) is None else masks[vid] | dark
        cams = [v.camera for v in scene.views]
        order = clusters.camera_clusters(cams, params.cluster_size, params.seed)
        done: list[GroupResult] = []
        overlays = ctx.scratch("inpaint-overlays") if params.overlays else None
        stats = {"seed": params.seed, "shadows": params.shadows,
                 "metres_per_unit": units.metres_per_unit,
                 "units_from": units.source,
                 "planes": len(planes), "lines": len(lines), "clusters": len(order),
                 "plane_draw_scores": None if scores is None else  # inf: nothing scored
                 [float(x) if np.isfinite(x) else None for x in scores],
                 "groups": 0, "reprojected_pixels": 0, "plane_pixels": 0,
                 "membrane_pixels": 0, "shadow_views": len(shaded.vids),
                 "contact_pixels": sum(contact.count(v) for v in contact),
                 "cast_pixels": sum(cast.count(v) for v in cast),
                 "sun_sky_ratio": shaded.k.tolist() if shaded.k is not None else None,
                 "shadow_fill": shaded.trusted}
        worker = ctx.worker()
        for members in order:
            vids = [scene.views[i].id for i in members]
            prepared = ctx.map(_prepare_view, [
                _ViewTask(scene, vid, masks.get(vid), planes, lines, same, settings.alpha,
                          cleaned, worker, out.view(vid) if vid in shaded.vids else None)
                for vid in vids], label="inpaint views")
            views = {vid: vd for vid, (vd, _) in zip(vids, prepared, strict=True)}
            cleaned_depths = {vid: d for vid, (_, d) in zip(vids, prepared, strict=True)}
            sources = {vid: Source(vid, vd.camera, cleaned_depths[vid],
                                   vd.target if vd.target.any() else None,
                                   vd.image_reader())
                       for vid, vd in views.items()}
            if params.exposure_match:
                # the rectified planes sample every view at the cluster's common exposure
                # and the write-back brings their fill to the edited view's
                exposures = view_exposures(list(sources.values()))
                for vid, vd in views.items():
                    vd.exposure = exposures[vid]
                lo, hi = (float(f(list(exposures.values()))) for f in (np.min, np.max))
                was = stats.get("exposure_range") or [lo, hi]
                stats["exposure_range"] = [round(min(lo, was[0]), 3), round(max(hi, was[1]), 3)]
                ctx.logger.info("inpaint: views' exposures %.2f-%.2f of the cluster's", lo, hi)
            regions = [r for vid in vids
                       for r in find_regions(vid, views, planes, alpha=settings.alpha)]
            cell = 4 * max(1e-6, min((np.nanmin(r.footprint) for r in regions),
                                     default=1e-3))
            groups = group_regions(regions, cell)
            set_extents(groups, planes,
                        centres=np.array([views[v].camera.center for v in vids]))
            results = [inpaint_group(g, planes, views, settings) for g in groups]
            stats["groups"] += len(groups)
            todo = [vid for vid in vids if views[vid].target.any()]
            lending = results + done
            # tasks built and results written a window at a time (ctx.imap): only a
            # window's results are held before writing
            tasks = (_write_back_task(vid, views[vid], planes, lending, sources,
                                      params.consensus_fill, params.exposure_match)
                     for vid in todo)
            if _parallel_numba_ok(ctx):
                written = ctx.imap(_write_back, tasks, "inpaint write-back", total=len(todo))
            else:
                written = _one_by_one(_write_back, tasks, ctx, "inpaint write-back", len(todo))
            for vid, res in zip(todo, written, strict=True):
                out.set_image(vid, res.image)
                out.set_mask(vid, "inpainted", res.filled)
                out.set_mask(vid, "inpainted_synthesised", res.synthesised)
                reprojected = res.filled & ~res.synthesised
                out.set_mask(vid, "inpainted_reprojected", reprojected)
                if overlays is not None:
                    name = f"{mvframe.safe_file_name(vid)}.jpg"
                    mvframe.imageio.write_image(overlays / name, overlay(
                        res.image, reprojected, res.synthesised), "srgb8")
                for k, n in res.counts.items():
                    stats[k] = stats.get(k, 0) + n
            done += results
        proxy = fill_holes(cleaned, planes, done)
        out.set_proxy(proxy)
        if overlays is not None:
            out.add_file(OVERLAYS, overlays)
        stats["seconds"] = round(time.perf_counter() - t0, 2)
        out.metadata.setdefault("inpaint", {}).update(stats)
        return out

    # -- stages --------------------------------------------------------------------------
    def _masks(self, scene, params: InpaintParams, ctx) -> selection.ViewMasks:
        if params.select_box is not None:
            m = selection.box_masks(scene, params.select_box, ctx)
        elif params.select_mesh is not None:
            m = selection.mesh_masks(scene, Path(params.select_mesh), ctx)
        elif params.mask is not None:
            drawn = mvframe.imageio.read_mask(params.mask, what="--mask")
            m = selection.lifted_masks(scene, params.mask_view, drawn, ctx)
        else:
            return selection.layer_masks(scene, params.layer, params.dilate)
        for vid in m:
            m[vid] = selection.dilate(m[vid], params.dilate)
        return m

    def _shading(self, scene, out, params: InpaintParams, masks, cleaned, removed, units,
                 ctx) -> _Shaded:
        """Undo the removed objects' cast shadows and sky occlusion in every view
        (shading.py): the corrected images go to ``out`` (the later stages read them
        there), with a ``shadow_removed`` mask layer of what changed; the masks are not
        touched (the pixels to add to them are returned)."""
        sun = scene.lighting.sun
        if params.shadows != "remove" or sun is None or not len(removed.faces):
            return _Shaded(set(), None, None)
        d = np.asarray(sun.direction, float)
        offset = units(shading.OFFSET_M)
        samples = shading.sample_views(scene, cleaned)
        bounce = shading.bounce_ratio(scene, samples)
        k, measured = shading.sun_sky_ratio(scene, masks, cleaned, d, offset, bounce,
                                            samples, seed=params.seed)
        del samples
        fill = shading.fill_trusted(k, measured)
        ctx.logger.info("inpaint: sun-to-sky ratio %s%s, surfaces-to-sky %.3f%s",
                        np.round(k, 2).tolist(), "" if measured else " (not measured)",
                        bounce, "" if fill else ": the proxy's sun shadows do not explain "
                        "the images; pixels are brightened, none filled by the model")
        light = shading.Correction(sun=d, k=k, cleaned=cleaned,
                                   removed=removed, offset=offset,
                                   reach=units(shading.AO_REACH_M), bounce=bounce, fill=fill)
        done = _Shaded(set(), k, fill)
        vids = [v.id for v in scene.views]
        res = ctx.imap(shading.shade_view, (
            shading.ShadeTask(scene.view(v), masks.get(v), light, params.seed) for v in vids),
            "inpaint shadows", total=len(vids))
        for vid, r in zip(vids, res, strict=True):
            if r is not None:
                out.set_image(vid, r[0])
                out.set_mask(vid, "shadow_removed", r[1])
                done.vids.add(vid)
                if r[2].any():
                    done.fill[vid] = r[2]
        return done

    def _contact(self, scene, out, params: InpaintParams, masks, planes: list[Plane],
                 cleaned, removed, shaded: _Shaded, units, ctx) -> selection.ViewMasks:
        """Each view's contact shadow of the removed objects (shading.contact_shadow), on
        the images as the shading stage left them: pixels to add to the targets."""
        ground = next((p for p in planes if p.is_ground), None)
        if params.shadows == "keep" or ground is None or not len(removed.faces):
            return selection.ViewMasks()
        fp = shading.footprint(removed, ground, units(shading.CONTACT_HEIGHT_M))
        if not len(fp):
            return selection.ViewMasks()
        vids = [v.id for v in scene.views if v.id in masks]
        return _map_masks(ctx, shading.contact_shadow, vids, lambda v: shading.ContactTask(
            out.view(v) if v in shaded.vids else scene.view(v), masks[v], ground, cleaned,
            fp, units(shading.CONTACT_REACH_M), units(shading.CONTACT_NEAR_M)),
            "inpaint contact shadows")

    def _cast(self, scene, out, params: InpaintParams, masks, planes: list[Plane],
              cleaned, removed, shaded: _Shaded, units, ctx) -> selection.ViewMasks:
        """With ``--shadows remove``, each view's share of the removed objects' cast shadow
        that their proxy misses (shading.cast_shadow), on the images as the shading stage
        left them: pixels to add to the targets, in every view (a view may show the
        shadow and not the object)."""
        ground = next((p for p in planes if p.is_ground), None)
        sun = scene.lighting.sun
        if params.shadows != "remove" or sun is None or ground is None \
                or not len(removed.faces):
            return selection.ViewMasks()
        d = np.asarray(sun.direction, float)  # a unit vector (the scene's Sun checks it)
        return _map_masks(ctx, shading.cast_shadow, [v.id for v in scene.views],
                          lambda v: shading.CastTask(
            out.view(v) if v in shaded.vids else scene.view(v), masks.get(v), ground,
            cleaned, removed.vertices, d, units(shading.CAST_MARGIN_M),
            units(shading.CAST_HEIGHT_M), units(shading.CAST_RING_M), units(shading.CAST_CELL_M),
            units(shading.CONTACT_NEAR_M), units(shading.OFFSET_M)), "inpaint cast shadows")

    def _planes(self, scene: mvframe.Scene, masks: dict[str, np.ndarray],
                params: InpaintParams, units: mvframe.units.Units, near: float,
                ctx: mvframe.RunContext) -> tuple[draws.Draw, np.ndarray | None]:
        """The plane stage (3.3.1) drawn ``plane_draws`` times (seeds ``seed * plane_draws
        + i``, so the runs of different seeds share no draw) and the draw whose planes
        carry the source pixels around the selection most consistently between the views
        (:func:`draws.photo_consistency`), with every draw's score (None for one draw)."""
        found = []
        for i in range(params.plane_draws):
            planes = estimate_planes(scene, max_planes=params.max_planes,
                                     seed=params.seed * params.plane_draws + i, units=units)
            if planes:
                found.append(draws.Draw(planes, *lines_and_bends(planes, near=near)))
        if not found:
            raise mvframe.InputError("inpaint: no plane found in the proxy (the method needs "
                                     "man-made planar structure)")
        if len(found) == 1:
            return found[0], None
        scores = draws.photo_consistency(scene, masks, found, near, ctx)
        best = int(np.argmin(scores))
        ctx.logger.info("inpaint: plane draw %d of %d kept (photo-consistency %s)", best + 1,
                        len(found), ", ".join(f"{x:.4f}" for x in scores))
        return found[best], scores

    def _settings(self, units: mvframe.units.Units, params: InpaintParams) -> Settings:
        return Settings(levels=params.levels, max_size=params.max_size, gamma=params.gamma,
                        patch_size=params.patch_size, seed=params.seed,
                        texture=params.texture,
                        metres_per_unit=units.metres_per_unit, alpha=units(ALPHA_M))


#: the write-back's blend is pulled only by the boundary pixels within this of the fill
#: (sRGB, mean over the channels; None: by all of them, as 3.4.4). 3.4.4 blends "to
#: compensate for view-dependent color differences"; a boundary pixel further off than
#: the colours of one surface seen from two views (the vote's tolerance) is not the fill's
#: surface at all (the removed object's shadow or outline past its mask) and pulled every
#: fill towards it: on court32_rec, 2.5 dB (docs/benchmarks.md, session 14)
BLEND_AGREE: float | None = COLOUR_TOL


def _map_masks(ctx: mvframe.RunContext, fn, vids: list[str], task, label: str
               ) -> selection.ViewMasks:
    """``fn(task(vid))`` for each view through the executor (:meth:`RunContext.imap`),
    the results that are not None kept as :class:`selection.ViewMasks`: only a window's
    tasks (each with its view's mask) and full-size results are held at once."""
    out = selection.ViewMasks()
    res = ctx.imap(fn, (task(v) for v in vids), label, total=len(vids))
    for vid, r in zip(vids, res, strict=True):
        if r is not None:
            out[vid] = r
    return out


def _one_by_one(fn, items, ctx: mvframe.RunContext, label: str, total: int):
    """``fn`` on each item in this process, one at a time, with its progress line (where
    :func:`_parallel_numba_ok` refuses the executor)."""
    tracker = ctx.progress.track(label, total)
    for item in items:
        yield fn(item)
        tracker.advance()


def _parallel_numba_ok(ctx: mvframe.RunContext) -> bool:
    """Whether the write-back's numba kernels may run in several threads at once: not with
    numba's fallback ``workqueue`` threading layer (no OpenMP or TBB on the machine), which
    aborts the process on concurrent parallel launches; processes and Ray workers each
    have their own."""
    if getattr(ctx.executor, "kind", "") != "threads":
        return True
    import numba

    try:
        return numba.threading_layer() != "workqueue"
    except ValueError:  # no parallel kernel has run yet in this process
        return True


@dataclass(frozen=True)
class _Shaded:
    """The views whose images the shading stage corrected, its sun-to-sky ratio, whether
    it trusted its model to fill (None: the stage did not run), and per view the pixels too
    dark to correct, to be filled with the selection."""

    vids: set[str]
    k: np.ndarray | None
    trusted: bool | None
    fill: selection.ViewMasks = field(default_factory=selection.ViewMasks)


@dataclass(frozen=True)
class _ViewTask:
    """One view of a camera cluster to prepare, for the executor."""

    scene: mvframe.Scene
    vid: str
    mask: np.ndarray | None
    planes: list[Plane]
    lines: list[Line3D]
    same: np.ndarray
    tol: float
    cleaned: mvframe.Proxy
    ctx: mvframe.RunContext
    image_view: mvframe.View | None = None  # where the image is, if not the scene's


def _prepare_view(t: _ViewTask) -> tuple[ViewData, np.ndarray]:
    """A view's proxy depth, target and plane labels (3.3.2), and its depth on the cleaned
    proxy (3.4.3.3), which the write-back reprojects through."""
    v = t.scene.view(t.vid)
    depth = t.ctx.buffers().get("depth", t.scene, v).data[..., 0]
    target = t.mask if t.mask is not None else np.zeros(depth.shape, bool)
    # source pixels vote for the closest plane within tol = alpha (planes merged by
    # eq. 3.1 gather surfaces up to alpha apart, e.g. facades with different setbacks)
    plane = assign_view(t.planes, t.lines, v.camera, depth, target, t.tol, same=t.same).plane
    return (ViewData(v.camera, depth, target, plane, view=t.image_view or v),
            cleaned_depth(t.cleaned, v.camera))


@dataclass(frozen=True)
class _WriteBack:
    """One view's write-back (3.4.4), for the executor: the rectified results of every
    group so far and the cluster's views as sources."""

    vid: str
    view: ViewData
    planes: list[Plane]
    results: list[GroupResult]
    sources: dict[str, Source]
    consensus: bool = True  # --consensus-fill (the editor's default)
    exposure: bool = True  # --exposure-match (the editor's default)


@dataclass(frozen=True)
class _Written:
    image: np.ndarray  # linear RGB
    filled: np.ndarray
    synthesised: np.ndarray
    counts: dict[str, int]


def _inside(grid: RectifiedGrid, coords: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """Whether grid coordinates (N, 2) fall inside the grid (N,), grown by ``margin``
    pixels on every side; NaN does not."""
    return ((coords[:, 0] >= -margin) & (coords[:, 0] < grid.width + margin)
            & (coords[:, 1] >= -margin) & (coords[:, 1] < grid.height + margin))


def _write_back_task(vid: str, vd: ViewData, planes: list[Plane], results: list[GroupResult],
                     sources: dict[str, Source], consensus: bool, exposure: bool
                     ) -> _WriteBack:
    """The view's write-back task with only what :func:`_write_back` can use of
    ``results`` and ``sources``, so that what a task carries to a process or a Ray worker
    grows with the groups the view sees, not with every cluster done: the results some
    level of which a target pixel of the view on its plane falls in, and the other views
    that see some target pixel's cleaned-proxy point. Whatever is left out would have lent
    no pixel (the same output)."""
    cam = vd.camera
    rows, cols = np.nonzero(vd.target)
    uv = np.stack([cols + 0.5, rows + 0.5], -1)
    label = vd.plane[rows, cols]
    kept = []
    for res in results:
        if not res.levels[0].sampled.any():
            continue
        on = label == res.plane
        if not on.any():
            continue
        # a pixel's margin, so that rounding (another order of the same products than
        # the write-back's) cannot leave out a group the write-back would read
        if any(_inside(lv.grid, apply_homography(lv.grid.homography_from(cam), uv[on]),
                       1.0).any() for lv in res.levels):
            kept.append(res)
    return _WriteBack(vid, vd, planes, kept, _lenders(vid, vd, sources), consensus, exposure)


def _lenders(vid: str, vd: ViewData, sources: dict[str, Source]) -> dict[str, Source]:
    """The view's own source and the other views that see some target pixel's
    cleaned-proxy point: the only ones that can lend through the proxy, and the ones the
    sources' consensus draws on (so the write-back gives the same from these as from all)."""
    rows, cols = np.nonzero(vd.target)
    d = sources[vid].depth[rows, cols]
    has = np.isfinite(d) & (d > 0)
    X = vd.camera.unproject(np.stack([cols[has] + 0.5, rows[has] + 0.5], -1), d[has])
    return {k: src for k, src in sources.items()
            if k == vid or (len(X) and len(visible(src, X)[0]))}


def _write_back(t: _WriteBack) -> _Written:
    """Fill the view's target pixels (3.4.4): first from the other views that see their
    cleaned-proxy point (reproject.py; with ``exposure`` each brought to the view's exposure,
    :func:`reproject.exposure_gains`), and with ``consensus`` from the nearest that agree
    on the pixel's point on the cleaned proxy or its plane (:func:`reproject.consensus_fill`;
    where they agree, their mean colour replaces the proxy's), then the rest from the
    rectified results (with ``exposure`` brought from the cluster's common exposure to the
    view's, ``ViewData.exposure``); Poisson blend with the surroundings, record which were
    synthesised and count the pixels of each kind (reprojected, plane, membrane)."""
    vid, vd, planes, results, sources = t.vid, t.view, t.planes, t.results, t.sources
    cam = vd.camera
    image = vd.srgb()
    filled = np.zeros(vd.target.shape, bool)
    synth = np.zeros(vd.target.shape, bool)
    new = image.copy()
    rows, cols = np.nonzero(vd.target)
    uv = np.stack([cols + 0.5, rows + 0.5], -1)
    others = [s for k, s in _lenders(vid, vd, sources).items() if k != vid]
    if t.exposure:
        gains = exposure_gains(cam, vd.target, sources[vid].depth, image, others)
        others = [with_gain(s, gains[s.id]) for s in others]
    vals, ok = reproject_fill(cam, vd.target, sources[vid].depth, others)
    if t.consensus:
        found, sok = consensus_fill(cam, vd.target, [
            sources[vid].depth[rows, cols], _plane_depth(cam, planes, vd.plane[rows, cols], uv)],
            others)
        vals[sok] = found[sok]
        ok |= sok
    new[rows[ok], cols[ok]] = vals[ok]
    filled[rows[ok], cols[ok]] = True
    reproj = filled.copy()
    n_reproj = int(ok.sum())
    # the groups made from this view's own target regions first: groups of the same
    # plane overlap (3.4.1.1 groups regions that overlap by 20 %, and a far view's
    # E_t spans metres of ground), and another view's group, sized for that view, may
    # cover these pixels at a fraction of the resolution they need (lund: a whole
    # 84 000-pixel stretch of road read from 50 x 14 pixels of another group's grid)
    for res in sorted(results, key=lambda r: vid not in r.views):
        if not res.levels[0].sampled.any():
            # nothing of the plane was seen around the target: PatchMatch had no
            # source and its "synthesis" is empty; the membrane fill below does better
            continue
        on = (vd.plane[rows, cols] == res.plane) & ~filled[rows, cols]
        if not on.any():
            continue
        plane = planes[res.plane]
        fp = np.nan_to_num(footprint(cam, plane, uv[on]), nan=np.inf)
        # each pixel reads the coarsest level that is still as fine as its footprint
        # (3.4.1.2), the finest where none is; a pixel that level does not know tries
        # the next coarser one
        sizes = np.array([lv.grid.pixel_size for lv in res.levels])
        lev = np.maximum(np.searchsorted(sizes, fp, side="right") - 1, 0)
        idx_on = np.flatnonzero(on)
        for li, level in enumerate(res.levels):
            pos = np.flatnonzero(lev == li)
            if li + 1 < len(res.levels):
                lev[pos] = li + 1  # what this level leaves goes to the next
            sel = idx_on[pos]
            if not len(sel):
                continue
            g = level.grid
            coords, jac = resampling.homography_points(g.homography_from(cam), uv[sel],
                                                       front=False)
            inside = _inside(g, coords)
            ci = np.clip(coords[:, 0].astype(int), 0, g.width - 1)
            cr = np.clip(coords[:, 1].astype(int), 0, g.height - 1)
            known = inside & (level.sampled[cr, ci] | level.synthesised[cr, ci])
            if not known.any():
                continue
            have = level.sampled | level.synthesised
            vals, _ = resampling.ewa_sample(level.image, coords[known, None],
                                            jac[known, None], mask=have)
            vals = vals[:, 0]
            retry = ~np.isfinite(vals).all(-1)
            if retry.any():  # at the edge of the known area: renormalise what is there
                again, _ = resampling.ewa_sample(
                    level.image, coords[known][retry, None], jac[known][retry, None],
                    mask=have, min_coverage=0.2)
                vals[retry] = again[:, 0]
            if vd.exposure is not None:  # the plane's exposure to the view's (--exposure-match)
                vals = at_gain(vals, 1.0 / vd.exposure)
            okv = np.isfinite(vals).all(-1)
            s = sel[known][okv]
            lev[pos[known][okv]] = -1  # done
            new[rows[s], cols[s]] = vals[okv]
            filled[rows[s], cols[s]] = True
            synth[rows[s], cols[s]] = level.synthesised[cr[known][okv], ci[known][okv]]
    planar = filled & ~reproj
    rest = vd.target & ~filled
    if planar.any():
        # the reprojected pixels are the background itself: they join the boundary the
        # synthesised ones are blended into; the target pixels nothing filled still hold
        # the removed object, and must not (they bled its red into the box room's fill)
        base = image.copy()
        base[reproj] = new[reproj]
        guide = _extend(new, planar)
        base[rest] = guide[rest]
        new = poisson.blend_into(base, guide, planar, agree=BLEND_AGREE)
    membrane = 0
    if rest.any():
        # pixels no rectified image covers (slivers at plane boundaries): membrane fill
        # from their surroundings, recorded as synthesised
        new = poisson.poisson_blend(new, rest, np.zeros_like(new))
        filled |= rest
        synth |= rest
        membrane = int(rest.sum())
    plane_px = int(vd.target.sum()) - n_reproj - membrane
    return _Written(mvframe.imageio.srgb_to_linear(np.clip(new, 0, 1)), filled,
                    synth & filled, {"reprojected_pixels": n_reproj,
                                     "plane_pixels": plane_px, "membrane_pixels": membrane})


def _plane_depth(cam: mvframe.Camera, planes: list[Plane], labels: np.ndarray,
                 uv: np.ndarray) -> np.ndarray:
    """Camera depth (N,) of pixels uv (N, 2) on the plane each is assigned (``labels``
    (N,), -1 for none), NaN where it has none or the ray misses it."""
    z = np.full(len(uv), np.nan)
    for i, plane in enumerate(planes):
        on = np.flatnonzero(labels == i)
        if len(on):
            z[on] = cam.project(rays_to_plane(cam, plane, uv[on]))[1]
    return np.where(z > 0, z, np.nan)


#: the output scene's folder of overlays, one ``<view id>.jpg`` per edited view (the id as
#: :func:`mvframe.safe_file_name` writes it)
OVERLAYS = "inpaint_overlays"


def overlay(image: np.ndarray, reprojected: np.ndarray, synthesised: np.ndarray,
            opacity: float = 0.5) -> np.ndarray:
    """The result as Fig. 3.12's third row (linear RGB in and out): pixels filled by
    reprojection from other views tinted magenta, pixels synthesised by inpainting blue,
    each at ``opacity`` over the displayed (sRGB) colour."""
    shown = mvframe.imageio.linear_to_srgb(np.clip(image, 0.0, 1.0))
    for where, colour in ((reprojected, (1.0, 0.0, 1.0)), (synthesised, (0.0, 0.0, 1.0))):
        shown[where] = (1 - opacity) * shown[where] + opacity * np.asarray(colour)
    return mvframe.imageio.srgb_to_linear(shown).astype(np.float32)


def _extend(content: np.ndarray, region: np.ndarray) -> np.ndarray:
    """``content`` with every pixel outside ``region`` set to its nearest region pixel's.

    The guidance of the write-back's Poisson blend: seamless cloning keeps the guidance's
    gradients on every edge of the region, those to its outer ring included. Were the ring
    the original image (as in the composited view), the jump between the fill and its
    surroundings would be one of those gradients, and the blend would give back the
    composite unchanged; with the fill extended, the ring's gradients are zero and the
    fill is pulled to its surroundings' colours (3.4.4: "to compensate for view-dependent
    color differences").
    """
    from scipy import ndimage

    _, (iy, ix) = ndimage.distance_transform_edt(~region, return_indices=True)
    return content[iy, ix]

