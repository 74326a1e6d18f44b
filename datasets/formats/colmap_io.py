"""Reading and writing COLMAP sparse models (text and binary) with numpy and struct.

A model is three files: ``cameras``, ``images``, ``points3D`` (``.txt`` or ``.bin``), as
COLMAP's ``model_converter`` writes them. Parsing errors raise
:class:`mvframe.InputError` naming the file and the entry (line or record) at fault.
Rotations are stored as COLMAP does: quaternion ``(qw, qx, qy, qz)`` of the world-to-camera
rotation, translation ``t`` world to camera (OpenCV axes, as mvframe).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mvframe import InputError

# COLMAP camera models: id -> (name, number of parameters), as in colmap/sensor/models.h.
CAMERA_MODELS: dict[int, tuple[str, int]] = {
    0: ("SIMPLE_PINHOLE", 3), 1: ("PINHOLE", 4), 2: ("SIMPLE_RADIAL", 4), 3: ("RADIAL", 5),
    4: ("OPENCV", 8), 5: ("OPENCV_FISHEYE", 8), 6: ("FULL_OPENCV", 12), 7: ("FOV", 5),
    8: ("SIMPLE_RADIAL_FISHEYE", 4), 9: ("RADIAL_FISHEYE", 5), 10: ("THIN_PRISM_FISHEYE", 12),
    11: ("RAD_TAN_THIN_PRISM_FISHEYE", 16), 12: ("SIMPLE_DIVISION", 4), 13: ("DIVISION", 5),
    14: ("SIMPLE_FISHEYE", 3), 15: ("FISHEYE", 4), 16: ("EUCM", 6), 17: ("EQUIRECTANGULAR", 2),
}
MODEL_IDS: dict[str, int] = {name: i for i, (name, _) in CAMERA_MODELS.items()}
NUM_PARAMS: dict[str, int] = {name: n for name, n in CAMERA_MODELS.values()}


@dataclass
class ColmapCamera:
    id: int
    model: str
    width: int
    height: int
    params: np.ndarray  # (NUM_PARAMS[model],) float64


@dataclass
class ColmapImage:
    id: int
    qvec: np.ndarray  # (4,) w, x, y, z
    tvec: np.ndarray  # (3,)
    camera_id: int
    name: str
    xys: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # (N, 2) pixels
    point3d_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # (N,)

    @property
    def R(self) -> np.ndarray:
        return qvec_to_rotation(self.qvec)


@dataclass
class ColmapPoints:
    """Points of a model: ``ids`` (P,), ``xyz`` (P, 3), ``rgb`` (P, 3) uint8, ``error`` (P,)."""

    ids: np.ndarray
    xyz: np.ndarray
    rgb: np.ndarray
    error: np.ndarray

    @classmethod
    def empty(cls) -> ColmapPoints:
        return cls(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3), np.uint8),
                   np.zeros(0))


@dataclass
class ColmapModel:
    cameras: dict[int, ColmapCamera]
    images: dict[int, ColmapImage]
    points: ColmapPoints
    folder: Path
    binary: bool


# -- rotations ------------------------------------------------------------------------------
def qvec_to_rotation(q: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) (normalised here) to a rotation matrix (3, 3)."""
    q = np.asarray(q, dtype=np.float64)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def rotation_to_qvec(R: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) to a unit quaternion (w, x, y, z) with w >= 0."""
    R = np.asarray(R, dtype=np.float64)
    # Eigenvector of the symmetric 4x4 matrix K (Bar-Itzhack 2000), robust for any R.
    Rxx, Ryx, Rzx, Rxy, Ryy, Rzy, Rxz, Ryz, Rzz = R.ravel()
    K = np.array([
        [Rxx - Ryy - Rzz, 0, 0, 0],
        [Ryx + Rxy, Ryy - Rxx - Rzz, 0, 0],
        [Rzx + Rxz, Rzy + Ryz, Rzz - Rxx - Ryy, 0],
        [Ryz - Rzy, Rzx - Rxz, Rxy - Ryx, Rxx + Ryy + Rzz],
    ]) / 3.0
    vals, vecs = np.linalg.eigh(K)
    q = vecs[[3, 0, 1, 2], np.argmax(vals)]
    return -q if q[0] < 0 else q


# -- finding a model ------------------------------------------------------------------------
def model_files(folder: Path) -> tuple[Path, Path, Path, bool] | None:
    """``(cameras, images, points3D, binary)`` of a model folder, or None if it has none.

    Binary files win when both kinds are present (COLMAP's own preference).
    """
    for ext, binary in ((".bin", True), (".txt", False)):
        c, i, p = (folder / f"{n}{ext}" for n in ("cameras", "images", "points3D"))
        if c.is_file() and i.is_file():
            return c, i, p, binary
    return None


def find_model_folder(path: Path) -> Path | None:
    """The model folder of ``path``: the folder itself, ``sparse/0``, ``sparse`` or ``0``."""
    for cand in (path, path / "sparse" / "0", path / "sparse", path / "0",
                 path / "colmap" / "sparse" / "0"):
        if cand.is_dir() and model_files(cand) is not None:
            return cand
    return None


# -- text -------------------------------------------------------------------------------------
def _data_lines(path: Path):
    """(line number, stripped line) of every non-comment, non-empty line."""
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None
    for k, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if s and not s.startswith("#"):
            yield k, s


def _check_camera(path: Path, where: str, cam_id: int, model: str, w: int, h: int,
                  params: np.ndarray) -> ColmapCamera:
    if model not in NUM_PARAMS:
        raise InputError(f"{path}: {where}: camera {cam_id} has unknown model {model!r} "
                         f"(known: {', '.join(NUM_PARAMS)})")
    if len(params) != NUM_PARAMS[model]:
        raise InputError(f"{path}: {where}: camera {cam_id} ({model}) has {len(params)} "
                         f"parameters, the model takes {NUM_PARAMS[model]}")
    if w <= 0 or h <= 0 or not np.all(np.isfinite(params)):
        raise InputError(f"{path}: {where}: camera {cam_id} has an invalid size or a "
                         "non-finite parameter")
    return ColmapCamera(cam_id, model, w, h, params)


def read_cameras_text(path: Path) -> dict[int, ColmapCamera]:
    cams = {}
    for k, s in _data_lines(path):
        parts = s.split()
        try:
            cam_id, model, w, h = int(parts[0]), parts[1], int(parts[2]), int(parts[3])
            params = np.array([float(x) for x in parts[4:]])
        except (IndexError, ValueError):
            raise InputError(f"{path}: line {k}: not a camera line (CAMERA_ID MODEL WIDTH "
                             f"HEIGHT PARAMS[]): {s[:80]!r}") from None
        cams[cam_id] = _check_camera(path, f"line {k}", cam_id, model, w, h, params)
    return cams


def read_images_text(path: Path) -> dict[int, ColmapImage]:
    images = {}
    lines = _raw_lines(path)
    k = 0
    n = len(lines)
    while k < n:
        lineno, s = k + 1, lines[k].strip()
        k += 1
        if not s or s.startswith("#"):
            continue
        parts = s.split(maxsplit=9)
        try:
            image_id = int(parts[0])
            q = np.array([float(x) for x in parts[1:5]])
            t = np.array([float(x) for x in parts[5:8]])
            cam_id = int(parts[8])
            name = parts[9]
        except (IndexError, ValueError):
            raise InputError(f"{path}: line {lineno}: not an image line (IMAGE_ID QW QX QY QZ "
                             f"TX TY TZ CAMERA_ID NAME): {s[:80]!r}") from None
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(t))) or np.linalg.norm(q) == 0:
            raise InputError(f"{path}: line {lineno}: image {image_id} ({name}) has a "
                             "non-finite or zero pose")
        pts = lines[k] if k < n else ""
        k += 1
        xys, ids = np.zeros((0, 2)), np.zeros(0, np.int64)
        if pts.strip():
            try:
                vals = np.array(pts.split(), dtype=np.float64)
            except ValueError:
                raise InputError(f"{path}: line {k}: image {image_id} ({name}): POINTS2D "
                                 "line is not numbers") from None
            if len(vals) % 3:
                raise InputError(f"{path}: line {k}: image {image_id} ({name}): POINTS2D "
                                 f"has {len(vals)} numbers, not a multiple of 3")
            vals = vals.reshape(-1, 3)
            xys, ids = vals[:, :2].copy(), vals[:, 2].astype(np.int64)
        images[image_id] = ColmapImage(image_id, q, t, cam_id, name.strip(), xys, ids)
    return images


def _raw_lines(path: Path) -> list[str]:
    try:
        return path.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None


def read_points_text(path: Path) -> ColmapPoints:
    if not path.is_file():
        return ColmapPoints.empty()
    rows = []
    for k, s in _data_lines(path):
        parts = s.split()
        try:
            rows.append((int(parts[0]), float(parts[1]), float(parts[2]), float(parts[3]),
                         int(parts[4]), int(parts[5]), int(parts[6]), float(parts[7])))
        except (IndexError, ValueError):
            raise InputError(f"{path}: line {k}: not a point line (POINT3D_ID X Y Z R G B "
                             f"ERROR TRACK[]): {s[:80]!r}") from None
    if not rows:
        return ColmapPoints.empty()
    a = np.array(rows, dtype=np.float64)
    return ColmapPoints(a[:, 0].astype(np.int64), a[:, 1:4], a[:, 4:7].astype(np.uint8),
                        a[:, 7])


# -- binary ----------------------------------------------------------------------------------
class _Reader:
    """Sequential little-endian reads from a buffer; running out names the entry."""

    def __init__(self, path: Path):
        self.path = path
        try:
            self.buf = path.read_bytes()
        except OSError as exc:
            raise InputError(f"{path}: cannot read ({exc.strerror})") from None
        self.pos = 0
        self.entry = "the header"

    def take(self, n: int) -> memoryview:
        if self.pos + n > len(self.buf):
            raise InputError(f"{self.path}: file is truncated in {self.entry} (needs "
                             f"{self.pos + n} bytes, has {len(self.buf)})")
        v = memoryview(self.buf)[self.pos:self.pos + n]
        self.pos += n
        return v

    def unpack(self, fmt: str):
        return struct.unpack("<" + fmt, self.take(struct.calcsize("<" + fmt)))

    def array(self, dtype, count: int) -> np.ndarray:
        dt = np.dtype(dtype)
        return np.frombuffer(self.take(dt.itemsize * count), dtype=dt, count=count)

    def cstring(self) -> str:
        end = self.buf.find(b"\0", self.pos)
        if end < 0:
            raise InputError(f"{self.path}: file is truncated in {self.entry} (unterminated "
                             "name)")
        s = self.buf[self.pos:end].decode("utf-8", errors="replace")
        self.pos = end + 1
        return s

    def count(self, what: str, item_min_bytes: int) -> int:
        (n,) = self.unpack("Q")
        if n * item_min_bytes > len(self.buf) - self.pos:
            raise InputError(f"{self.path}: file is truncated or corrupt: it declares {n} "
                             f"{what} but holds only {len(self.buf)} bytes")
        return n


def read_cameras_binary(path: Path) -> dict[int, ColmapCamera]:
    r = _Reader(path)
    n = r.count("cameras", 24)
    cams = {}
    for k in range(n):
        r.entry = f"camera record {k + 1} of {n}"
        cam_id, model_id, w, h = r.unpack("iiQQ")
        if model_id not in CAMERA_MODELS:
            raise InputError(f"{path}: {r.entry}: camera {cam_id} has unknown model id "
                             f"{model_id}")
        model, npar = CAMERA_MODELS[model_id]
        params = r.array("<f8", npar).astype(np.float64)
        cams[cam_id] = _check_camera(path, r.entry, cam_id, model, int(w), int(h), params)
    return cams


_POINT2D = np.dtype([("x", "<f8"), ("y", "<f8"), ("id", "<i8")])


def read_images_binary(path: Path) -> dict[int, ColmapImage]:
    r = _Reader(path)
    n = r.count("images", 64 + 9)
    images = {}
    for k in range(n):
        r.entry = f"image record {k + 1} of {n}"
        image_id, qw, qx, qy, qz, tx, ty, tz, cam_id = r.unpack("i7di")
        r.entry += f" (image id {image_id})"
        name = r.cstring()
        r.entry = f"image record {k + 1} of {n} (image id {image_id}, {name})"
        (npts,) = r.unpack("Q")
        pts = r.array(_POINT2D, npts)
        q, t = np.array([qw, qx, qy, qz]), np.array([tx, ty, tz])
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(t))) or np.linalg.norm(q) == 0:
            raise InputError(f"{path}: {r.entry}: non-finite or zero pose")
        xys = np.stack([pts["x"], pts["y"]], axis=1).astype(np.float64)
        images[image_id] = ColmapImage(image_id, q, t, cam_id, name, xys,
                                       pts["id"].astype(np.int64))
    return images


def read_points_binary(path: Path) -> ColmapPoints:
    if not path.is_file():
        return ColmapPoints.empty()
    r = _Reader(path)
    n = r.count("points", 43 + 8)
    ids = np.empty(n, np.int64)
    xyz = np.empty((n, 3))
    rgb = np.empty((n, 3), np.uint8)
    err = np.empty(n)
    for k in range(n):
        r.entry = f"point record {k + 1} of {n}"
        pid, x, y, z, cr, cg, cb, e, tl = r.unpack("Q3d3BdQ")
        r.take(8 * tl)  # the track (image id, point2D index) pairs: images hold them too
        ids[k], xyz[k], rgb[k], err[k] = pid, (x, y, z), (cr, cg, cb), e
    return ColmapPoints(ids, xyz, rgb, err)


# -- whole models ---------------------------------------------------------------------------
def read_model(folder: Path) -> ColmapModel:
    """Read the model in ``folder``; checks that every image names an existing camera."""
    files = model_files(folder)
    if files is None:
        raise InputError(f"{folder}: no COLMAP model (cameras.txt/images.txt or "
                         "cameras.bin/images.bin)")
    cpath, ipath, ppath, binary = files
    if binary:
        cams, images, points = (read_cameras_binary(cpath), read_images_binary(ipath),
                                read_points_binary(ppath))
    else:
        cams, images, points = (read_cameras_text(cpath), read_images_text(ipath),
                                read_points_text(ppath))
    for im in images.values():
        if im.camera_id not in cams:
            have = ", ".join(str(c) for c in sorted(cams)) or "none"
            raise InputError(f"{ipath}: image {im.id} ({im.name}) names camera id "
                             f"{im.camera_id}, which {cpath.name} does not define (cameras: "
                             f"{have})")
    if not images:
        raise InputError(f"{ipath}: the model has no registered images")
    return ColmapModel(cams, images, points, folder, binary)


def write_model_text(folder: Path, cameras: list[ColmapCamera], images: list[ColmapImage],
                     points: ColmapPoints, tracks: list[np.ndarray] | None = None) -> None:
    """Write ``cameras.txt``, ``images.txt``, ``points3D.txt`` (17 significant digits).

    ``tracks[k]`` is an (L, 2) int array of ``(image_id, point2D_idx)`` for point ``k``.
    """
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / "cameras.txt", "w") as f:
        f.write("# Camera list with one line of data per camera:\n"
                "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
                f"# Number of cameras: {len(cameras)}\n")
        for c in cameras:
            f.write(f"{c.id} {c.model} {c.width} {c.height} "
                    + " ".join(repr(float(p)) for p in c.params) + "\n")
    n_obs = sum(int((im.point3d_ids >= 0).sum()) for im in images)
    with open(folder / "images.txt", "w") as f:
        f.write("# Image list with two lines of data per image:\n"
                "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n"
                "#   POINTS2D[] as (X, Y, POINT3D_ID)\n"
                f"# Number of images: {len(images)}, mean observations per image: "
                f"{n_obs / max(len(images), 1)}\n")
        for im in images:
            vals = " ".join(repr(float(v)) for v in (*im.qvec, *im.tvec))
            f.write(f"{im.id} {vals} {im.camera_id} {im.name}\n")
            f.write(" ".join(f"{x!r} {y!r} {int(i)}" for (x, y), i in
                             zip(im.xys.tolist(), im.point3d_ids.tolist(), strict=True)) + "\n")
    with open(folder / "points3D.txt", "w") as f:
        f.write("# 3D point list with one line of data per point:\n"
                "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n"
                f"# Number of points: {len(points.ids)}\n")
        for k in range(len(points.ids)):
            x, y, z = points.xyz[k].tolist()
            r, g, b = (int(v) for v in points.rgb[k])
            tr = "" if tracks is None else " ".join(f"{int(a)} {int(b_)}"
                                                    for a, b_ in tracks[k].tolist())
            f.write(f"{int(points.ids[k])} {x!r} {y!r} {z!r} {r} {g} {b} "
                    f"{float(points.error[k])!r} {tr}".rstrip() + "\n")


def write_model_binary(folder: Path, cameras: list[ColmapCamera], images: list[ColmapImage],
                       points: ColmapPoints, tracks: list[np.ndarray] | None = None) -> None:
    """Write ``cameras.bin``, ``images.bin``, ``points3D.bin`` (COLMAP's binary layout)."""
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / "cameras.bin", "wb") as f:
        f.write(struct.pack("<Q", len(cameras)))
        for c in cameras:
            f.write(struct.pack("<iiQQ", c.id, MODEL_IDS[c.model], c.width, c.height))
            f.write(np.asarray(c.params, "<f8").tobytes())
    with open(folder / "images.bin", "wb") as f:
        f.write(struct.pack("<Q", len(images)))
        for im in images:
            f.write(struct.pack("<i7di", im.id, *im.qvec, *im.tvec, im.camera_id))
            f.write(im.name.encode() + b"\0")
            pts = np.empty(len(im.xys), _POINT2D)
            pts["x"], pts["y"], pts["id"] = im.xys[:, 0], im.xys[:, 1], im.point3d_ids
            f.write(struct.pack("<Q", len(pts)) + pts.tobytes())
    with open(folder / "points3D.bin", "wb") as f:
        f.write(struct.pack("<Q", len(points.ids)))
        for k in range(len(points.ids)):
            tr = np.zeros((0, 2), "<i4") if tracks is None else np.asarray(tracks[k], "<i4")
            f.write(struct.pack("<Q3d3BdQ", int(points.ids[k]), *points.xyz[k],
                                *(int(v) for v in points.rgb[k]), float(points.error[k]),
                                len(tr)))
            f.write(tr.tobytes())
