"""Image files and colour encodings: the one place where pixels are decoded, encoded and
converted between sRGB and linear.

In memory an image is float32 linear RGB, (H, W, 3), values >= 0. On disk each stored
image declares its encoding:

- ``srgb8``: 8-bit sRGB (JPEG, PNG; the default for both)
- ``srgb16``: 16-bit sRGB PNG/TIFF
- ``linear16``: 16-bit linear PNG/TIFF (what RAW import writes)
- ``linear_exr``: linear float OpenEXR

Masks are 8-bit single-channel PNGs (0 or 255), bool (H, W) in memory.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Literal

import numpy as np

from .errors import ImageReadError

Encoding = Literal["srgb8", "srgb16", "linear16", "linear_exr"]
ENCODINGS: tuple[str, ...] = ("srgb8", "srgb16", "linear16", "linear_exr")

os.environ.setdefault("OPENCV_IO_ENABLE_OPENEXR", "1")


# -- colour transfer functions (IEC 61966-2-1) --------------------------------------------
def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    """sRGB-encoded values in [0, 1] to linear, float32 (values below 0, e.g. a Poisson
    blend's overshoot, on the linear segment; no power of a negative base is taken)."""
    x = np.asarray(x, dtype=np.float32)
    curve = ((np.maximum(x, 0.04045) + 0.055) / 1.055) ** 2.4
    return np.where(x <= 0.04045, x / 12.92, curve).astype(np.float32)


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    """Linear values to sRGB encoding, clipped to [0, 1], float32."""
    x = np.clip(np.asarray(x, dtype=np.float32), 0.0, 1.0)
    return np.where(x <= 0.0031308, x * 12.92, 1.055 * np.power(x, 1 / 2.4) - 0.055).astype(
        np.float32
    )


_SRGB8_LUT = srgb_to_linear(np.arange(256, dtype=np.float32) / 255.0)


def tonemap(image: np.ndarray) -> np.ndarray:
    """The tone mapping every metric uses: linear -> sRGB, clipped to [0, 1]."""
    return linear_to_srgb(image)


#: Rec. 709 / sRGB luminance weights of linear R, G, B
LUMA = np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)


def luminance(image: np.ndarray) -> np.ndarray:
    """Rec. 709 luminance (...) float32 of a linear RGB image (..., 3)."""
    return (np.asarray(image, dtype=np.float32) @ LUMA).astype(np.float32)


def to_uint8(image: np.ndarray) -> np.ndarray:
    """Linear float image to displayable 8-bit sRGB (for previews and contact sheets)."""
    return np.round(linear_to_srgb(image) * 255.0).astype(np.uint8)


def default_encoding(path: str | Path) -> Encoding:
    """The encoding a file is assumed to have when none is declared."""
    ext = Path(path).suffix.lower()
    if ext == ".exr":
        return "linear_exr"
    if ext == ".png" and Path(path).is_file() and _png_bit_depth(Path(path)) == 16:
        return "srgb16"
    return "srgb8"


def extension_for(encoding: Encoding) -> str:
    """The file extension mvframe writes an encoding with."""
    return {"srgb8": ".png", "srgb16": ".png", "linear16": ".png", "linear_exr": ".exr"}[
        encoding
    ]


# -- reading --------------------------------------------------------------------------------
def image_size(path: str | Path) -> tuple[int, int]:
    """``(width, height)`` read from the file header only (no pixel decoding)."""
    path = Path(path)
    if not path.is_file():
        raise ImageReadError(f"{path}: image file not found")
    if path.suffix.lower() == ".exr":
        import OpenEXR

        try:
            with OpenEXR.File(str(path), header_only=True) as f:
                dw = f.header()["dataWindow"]
        except Exception as exc:  # noqa: BLE001
            raise ImageReadError(f"{path}: not a readable OpenEXR file ({exc})") from None
        return int(dw[1][0] - dw[0][0] + 1), int(dw[1][1] - dw[0][1] + 1)
    from PIL import Image

    try:
        with Image.open(path) as im:
            return im.size
    except Exception as exc:  # noqa: BLE001
        raise ImageReadError(f"{path}: not a readable image ({exc})") from None


def _png_bit_depth(path: Path) -> int | None:
    """Bit depth from a PNG's IHDR chunk, None for other files."""
    with open(path, "rb") as f:
        head = f.read(26)
    if head[:8] != b"\x89PNG\r\n\x1a\n" or len(head) < 25:
        return None
    return head[24]


def _read_raw(path: Path) -> np.ndarray:
    """Decode a file to its stored values: uint8, uint16 or float32, (H, W) or (H, W, C)."""
    ext = path.suffix.lower()
    if ext == ".exr":
        import OpenEXR

        with OpenEXR.File(str(path)) as f:
            ch = f.channels()
            if "RGB" in ch:
                a = ch["RGB"].pixels
            elif "RGBA" in ch:
                a = ch["RGBA"].pixels[..., :3]
            elif {"R", "G", "B"} <= set(ch):
                a = np.stack([ch[c].pixels for c in "RGB"], axis=-1)
            else:
                a = next(iter(ch.values())).pixels
        return np.asarray(a, dtype=np.float32)
    # 16-bit files (and TIFF) go through OpenCV; 8-bit through Pillow, which reports
    # truncated files instead of silently padding them.
    if not (ext in (".tif", ".tiff") or _png_bit_depth(path) == 16):
        from PIL import Image

        with Image.open(path) as f:
            im: Image.Image = f
            if im.mode not in ("RGB", "L", "RGBA"):
                im = im.convert("RGBA" if "A" in im.mode or im.mode == "P" else "RGB")
            im.load()
            return np.asarray(im)
    import cv2

    a = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if a is None:
        raise ValueError("OpenCV could not decode it")
    if a.ndim == 3:
        a = a[..., :3][..., ::-1] if a.shape[2] >= 3 else a
    return np.ascontiguousarray(a)


def read_image(path: str | Path, encoding: Encoding | None = None, *,
               what: str = "") -> np.ndarray:
    """Read an image file to float32 linear RGB (H, W, 3).

    ``what`` names the image in error messages (e.g. ``"view 'v003'"``).
    """
    path = Path(path)
    encoding = encoding or default_encoding(path)
    label = f"{path}" + (f" ({what})" if what else "")
    if not path.is_file():
        raise ImageReadError(f"{label}: image file not found")
    try:
        a = _read_raw(path)
    except ImageReadError:
        raise
    except Exception as exc:  # noqa: BLE001
        raise ImageReadError(f"{label}: image is truncated or cannot be decoded ({exc})") from None
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=2)
    elif a.shape[2] == 4:
        a = a[..., :3]
    elif a.shape[2] == 2:
        a = np.repeat(a[..., :1], 3, axis=2)
    if encoding == "linear_exr":
        out = a.astype(np.float32)
    elif a.dtype == np.uint8 and encoding == "srgb8":
        out = _SRGB8_LUT[a]
    else:
        scale = 65535.0 if a.dtype == np.uint16 else 255.0
        out = a.astype(np.float32) / scale
        if encoding in ("srgb8", "srgb16"):
            out = srgb_to_linear(out)
    out = np.maximum(np.nan_to_num(out, nan=0.0, posinf=0.0), 0.0)
    return np.ascontiguousarray(out, dtype=np.float32)


def write_image(path: str | Path, image: np.ndarray, encoding: Encoding | None = None) -> None:
    """Write a float32 linear RGB image (H, W, 3) with the given encoding."""
    path = Path(path)
    encoding = encoding or default_encoding(path)
    image = np.asarray(image, dtype=np.float32)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"write_image: expected (H, W, 3), got {image.shape}")
    path.parent.mkdir(parents=True, exist_ok=True)
    if encoding == "linear_exr":
        import OpenEXR

        header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
        with OpenEXR.File(header, {"RGB": np.ascontiguousarray(image)}) as f:
            f.write(str(path))
        return
    if encoding == "srgb8":
        data = np.round(linear_to_srgb(image) * 255.0).astype(np.uint8)
    elif encoding == "srgb16":
        data = np.round(linear_to_srgb(image) * 65535.0).astype(np.uint16)
    elif encoding == "linear16":
        data = np.round(np.clip(image, 0.0, 1.0) * 65535.0).astype(np.uint16)
    else:
        raise ValueError(f"unknown encoding {encoding!r}")
    if data.dtype == np.uint8 and path.suffix.lower() in (".jpg", ".jpeg"):
        from PIL import Image

        # no chroma subsampling: coloured marks a few pixels wide keep their colour
        Image.fromarray(data).save(path, quality=95, subsampling=0)
        return
    import cv2

    # PNG level 1: most of the size of level 9 at a fraction of the time
    if not cv2.imwrite(str(path), np.ascontiguousarray(data[..., ::-1]),
                       [cv2.IMWRITE_PNG_COMPRESSION, 1]):
        raise OSError(f"{path}: could not write image")


def read_mask(path: str | Path, *, what: str = "") -> np.ndarray:
    """Read a mask image to bool (H, W): any non-zero pixel is set."""
    path = Path(path)
    label = f"{path}" + (f" ({what})" if what else "")
    if not path.is_file():
        raise ImageReadError(f"{label}: mask file not found")
    try:
        a = _read_raw(path)
    except Exception as exc:  # noqa: BLE001
        raise ImageReadError(f"{label}: mask is truncated or cannot be decoded ({exc})") from None
    if a.ndim == 3:
        a = a.max(axis=2)
    return a > 0


def write_mask(path: str | Path, mask: np.ndarray) -> None:
    """Write a bool mask (H, W) as an 8-bit PNG (0 / 255)."""
    from PIL import Image

    path = Path(path)
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"write_mask: expected (H, W), got {mask.shape}")
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray((mask > 0).astype(np.uint8) * 255).save(path)
