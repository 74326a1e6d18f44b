"""Structure from motion with pycolmap 4.2.1 on the CPU (SIFT features, exhaustive or
sequential matching, incremental mapping) and the robust similarity transform (RANSAC +
Umeyama on camera centres) that aligns an SfM model with a scene's own frame."""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mvframe import Camera, InputError, geometry

IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp")


@dataclass
class SfmResult:
    """A registered SfM model: cameras by image name (COLMAP units), its points and the
    pycolmap reconstruction (for writing it as a COLMAP model)."""

    cameras: dict[str, Camera]
    points: np.ndarray  # (P, 3) float64
    colors: np.ndarray  # (P, 3) uint8 sRGB
    total: int
    reconstruction: object

    @property
    def registered(self) -> int:
        return len(self.cameras)


def image_names(folder: Path) -> list[str]:
    """Image files directly in ``folder``, sorted by name."""
    return sorted(p.name for p in Path(folder).iterdir()
                  if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS)


def _no_registration_message(registered: int, total: int) -> str:
    return (f"structure from motion registered {registered} of {total} views: the images "
            "share too few features (or were all taken from one point). Try: photos that "
            "overlap by 60-80% and move the camera between shots (not only turn it), "
            "--quality high (more features), --matcher exhaustive, or give poses "
            "(import a COLMAP/transforms.json capture and use --poses keep)")


def run_sfm(image_dir: Path, names: list[str], workdir: Path, *, threads: int,
            max_features: int, max_image_size: int, matcher: str = "auto",
            intrinsics: Camera | None = None, seed: int = 0) -> SfmResult:
    """Run SfM over ``names`` in ``image_dir``; returns the model with the most images.

    ``intrinsics``: a known pinhole camera shared by every image (PINHOLE model, kept fixed
    during bundle adjustment), else one SIMPLE_RADIAL camera per image size is estimated.
    Raises :class:`InputError` when fewer than two views register.
    """
    import pycolmap

    workdir.mkdir(parents=True, exist_ok=True)
    db = workdir / "database.db"
    reader = pycolmap.ImageReaderOptions()
    if intrinsics is not None:
        reader.camera_model = "PINHOLE"
        reader.camera_params = (f"{intrinsics.fx},{intrinsics.fy},{intrinsics.cx},"
                                f"{intrinsics.cy}")
    else:
        reader.camera_model = "SIMPLE_RADIAL"
    ext = pycolmap.FeatureExtractionOptions()
    ext.num_threads = threads
    ext.use_gpu = False
    ext.max_image_size = max_image_size
    ext.sift.max_num_features = max_features
    from mvframe import imageio

    sizes = {imageio.image_size(Path(image_dir) / n) for n in names}
    mode = pycolmap.CameraMode.SINGLE if len(sizes) == 1 else pycolmap.CameraMode.PER_IMAGE
    pycolmap.extract_features(db, image_dir, image_names=names,
                              camera_mode=mode, reader_options=reader,
                              extraction_options=ext, device=pycolmap.Device.cpu)
    mopt = pycolmap.FeatureMatchingOptions()
    mopt.num_threads = threads
    mopt.use_gpu = False
    kind = matcher if matcher != "auto" else ("exhaustive" if len(names) <= 60 else "sequential")
    if kind == "exhaustive":
        pycolmap.match_exhaustive(db, matching_options=mopt, device=pycolmap.Device.cpu)
    else:
        pair = pycolmap.SequentialPairingOptions()
        pair.overlap = 12
        pair.num_threads = threads
        pycolmap.match_sequential(db, matching_options=mopt, pairing_options=pair,
                                  device=pycolmap.Device.cpu)
    opts = pycolmap.IncrementalPipelineOptions()
    opts.num_threads = threads
    opts.min_model_size = 2
    opts.random_seed = seed
    if intrinsics is not None:
        opts.ba_refine_focal_length = False
        opts.ba_refine_principal_point = False
        opts.ba_refine_extra_params = False
    out = workdir / "sparse"
    out.mkdir(exist_ok=True)
    models = pycolmap.incremental_mapping(db, image_dir, out, options=opts)
    if not models:
        raise InputError(_no_registration_message(0, len(names)))
    rec = max(models.values(), key=lambda r: r.num_reg_images())
    cams: dict[str, Camera] = {}
    for image in rec.images.values():
        if not image.has_pose:
            continue
        cam = image.camera
        m = image.cam_from_world().matrix()
        R, t = m[:, :3], m[:, 3]
        p = np.asarray(cam.params, dtype=np.float64)
        if cam.model_name in ("PINHOLE",):
            fx, fy, cx, cy = p[:4]
        else:  # SIMPLE_PINHOLE / SIMPLE_RADIAL / RADIAL: f, cx, cy, ...
            fx = fy = p[0]
            cx, cy = p[1], p[2]
        cams[image.name] = Camera(id=Path(image.name).stem, width=cam.width, height=cam.height,
                                  fx=fx, fy=fy, cx=cx, cy=cy, R=geometry.nearest_rotation(R), t=t)
    if len(cams) < 2:
        raise InputError(_no_registration_message(len(cams), len(names)))
    pts = [p for p in rec.points3D.values()]
    xyz = np.array([p.xyz for p in pts]).reshape(-1, 3)
    rgb = np.array([p.color for p in pts], dtype=np.uint8).reshape(-1, 3)
    return SfmResult(cameras=cams, points=xyz, colors=rgb, total=len(names),
                     reconstruction=rec)



def write_colmap_project(result: SfmResult, image_dir: Path, folder: Path) -> Path:
    """Write the model as a COLMAP project (``sparse/0`` text) whose images are
    ``image_dir``; returns the project folder (readable by the ``colmap`` adapter)."""
    model = folder / "sparse" / "0"
    model.mkdir(parents=True, exist_ok=True)
    result.reconstruction.write_text(model)
    img = folder / "images"
    if not img.exists():
        img.symlink_to(Path(image_dir).resolve(), target_is_directory=True)
    return folder


# -- similarity alignment --------------------------------------------------------------------------
def umeyama(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares similarity ``dst ~ s R src + T`` of point sets (N, 3) (Umeyama 1991).
    Returns ``(s, R (3, 3), T (3,))``."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    a, b = src - mu_s, dst - mu_d
    cov = b.T @ a / len(src)
    u, d, vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        S[2, 2] = -1
    R = u @ S @ vt
    var = (a**2).sum() / len(src)
    s = float(np.trace(np.diag(d) @ S) / var) if var > 0 else 1.0
    return s, R, mu_d - s * R @ mu_s


def robust_similarity(src: np.ndarray, dst: np.ndarray, threshold: float,
                      iterations: int = 500, seed: int = 0,
                      src_axes: np.ndarray | None = None, dst_axes: np.ndarray | None = None):
    """RANSAC over minimal 3-point samples + Umeyama refit on the inliers.

    ``src``/``dst`` (N, 3) corresponding camera centres, ``threshold`` the inlier distance
    in ``dst`` units. Returns ``(s, R, T, inliers (N,) bool)``.

    Centres alone leave the rotation about their line free when they are nearly collinear
    (a walk down a street): given each camera's axes, ``src_axes``/``dst_axes`` (N, K, 3)
    unit vectors (e.g. forward and down), the final refit also matches, per inlier, the
    points ``centre + L * axis`` (``L`` the centres' extent, ``L / s`` on the source side).
    """
    n = len(src)
    if n < 3:
        raise InputError(f"aligning SfM to the scene needs at least 3 registered views, got {n}")
    rng = np.random.default_rng(seed)
    best = np.zeros(n, bool)
    for _ in range(iterations):
        idx = rng.choice(n, 3, replace=False)
        if np.linalg.matrix_rank(src[idx] - src[idx].mean(0), tol=1e-9) < 1:
            continue
        s, R, T = umeyama(src[idx], dst[idx])
        err = np.linalg.norm((s * src @ R.T + T) - dst, axis=1)
        inl = err < threshold
        if inl.sum() > best.sum():
            best = inl
    if best.sum() < 3:
        best = np.ones(n, bool)
    s, R, T = umeyama(src[best], dst[best])
    if src_axes is not None and dst_axes is not None:
        L = max(float(np.linalg.norm(dst[best].max(0) - dst[best].min(0))), threshold)
        a = np.concatenate([src[best]] + [src[best] + (L / s) * src_axes[best, k]
                                           for k in range(src_axes.shape[1])])
        b = np.concatenate([dst[best]] + [dst[best] + L * dst_axes[best, k]
                                           for k in range(dst_axes.shape[1])])
        s, R, T = umeyama(a, b)
    err = np.linalg.norm((s * src @ R.T + T) - dst, axis=1)
    return s, R, T, err < threshold


def transform_camera(cam: Camera, s: float, R: np.ndarray, T: np.ndarray) -> Camera:
    """The camera after the world moves by ``X' = s R X + T``."""
    Rn = cam.R @ R.T
    tn = s * cam.t - Rn @ T
    return cam.with_pose(geometry.nearest_rotation(Rn), tn)


def stage_images(views, folder: Path) -> dict[str, str]:
    """Give every view an 8-bit image file in ``folder`` that COLMAP can read (a link to the
    original when it is sRGB JPEG/PNG, else an sRGB PNG); returns ``{file name: view id}``."""
    from mvframe import imageio

    folder.mkdir(parents=True, exist_ok=True)
    names: dict[str, str] = {}
    for k, v in enumerate(views):
        suffix = v.image_path.suffix.lower()
        if v.encoding == "srgb8" and suffix in (".jpg", ".jpeg", ".png"):
            name = f"{k:05d}{suffix}"
            try:
                (folder / name).symlink_to(v.image_path.resolve())
            except OSError:
                shutil.copy2(v.image_path, folder / name)
        else:
            name = f"{k:05d}.png"
            imageio.write_image(folder / name, v.image(), "srgb8")
        names[name] = v.id
    return names
