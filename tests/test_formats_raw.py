"""RAW import: a CFA DNG written here with tifffile decodes through rawpy/libraw to the
linear values it was written with; exposure metadata; --poses; undecodable files."""

from __future__ import annotations

import numpy as np
import pytest
from test_formats_common import assert_same_cameras, load, make_rig, rig_model, run_cli

from mvframe import InputError
from mvframe_datasets.formats import RawAdapter, colmap_io

tifffile = pytest.importorskip("tifffile")
pytest.importorskip("rawpy")

BLACK, WHITE = 256, 4095
# XYZ -> linear sRGB (D65): as the DNG ColorMatrix it makes libraw's camera -> sRGB identity
XYZ_TO_SRGB = np.array([[3.2404542, -1.5371385, -0.4985314],
                        [-0.9692660, 1.8760108, 0.0415560],
                        [0.0556434, -0.2040259, 1.0572252]])


def write_dng(path, rgb: np.ndarray, iso=400, exposure=(1, 250), fnumber=(28, 10),
              taken: tuple[str, str] | None = None) -> None:
    """A minimal CFA DNG (RGGB, 12-bit in 16, black 256) of a linear RGB image (H, W, 3)."""
    h, w, _ = rgb.shape
    cfa = np.empty((h, w))
    cfa[0::2, 0::2] = rgb[0::2, 0::2, 0]
    cfa[0::2, 1::2] = rgb[0::2, 1::2, 1]
    cfa[1::2, 0::2] = rgb[1::2, 0::2, 1]
    cfa[1::2, 1::2] = rgb[1::2, 1::2, 2]
    raw = np.round(BLACK + cfa * (WHITE - BLACK)).astype(np.uint16)
    cm = tuple(v for x in XYZ_TO_SRGB.ravel() for v in (round(x * 10000), 10000))
    tags = [
        (33421, "H", 2, (2, 2), True), (33422, "B", 4, (0, 1, 1, 2), True),
        (50706, "B", 4, (1, 4, 0, 0), True), (50708, "s", 0, "mvframe test camera", True),
        (50714, "H", 1, (BLACK,), True), (50717, "H", 1, (WHITE,), True),
        (50721, "2i", 9, cm, True), (50778, "H", 1, (21,), True),
        (50728, "2I", 3, (1, 1, 1, 1, 1, 1), True),
        (33434, "2I", 1, exposure, True), (33437, "2I", 1, fnumber, True),
        (34855, "H", 1, (iso,), True), (271, "s", 0, "mvframe", True),
        (272, "s", 0, "test", True),
    ]
    if taken is not None:  # DateTimeOriginal and OffsetTimeOriginal, in IFD0 as TIFF/EP has them
        tags += [(36867, "s", 0, taken[0], True), (36881, "s", 0, taken[1], True)]
    tifffile.imwrite(path, raw, photometric=32803, extratags=tags, subfiletype=0)


def two_colour(h=48, w=64):
    rgb = np.zeros((h, w, 3))
    rgb[:, : w // 2] = (0.2, 0.4, 0.6)
    rgb[:, w // 2:] = (0.5, 0.1, 0.3)
    return rgb


def test_dng_decodes_to_the_linear_values_it_was_written_with(tmp_path):
    folder = tmp_path / "raws"
    folder.mkdir()
    write_dng(folder / "IMG_0001.dng", two_colour())
    write_dng(folder / "IMG_0002.dng", two_colour()[:, ::-1].copy(), iso=100,
              exposure=(1, 60), fnumber=(8, 1), taken=("2022:08:01 18:45:10", "+02:00"))
    assert RawAdapter().detect(folder) == pytest.approx(0.8)
    scene = load(RawAdapter, folder, tmp_path / "a")
    assert scene.metadata["needs_poses"] is True
    # the capture time a RAW records is kept (in UTC), as for every format
    assert scene.view("IMG_0002").metadata["capture"] == {
        "time_utc": "2022-08-01T16:45:10.000Z", "utc_offset_s": 7200, "source": "exif"}
    assert "capture" not in scene.view("IMG_0001").metadata
    v = scene.view("IMG_0001")
    assert v.encoding == "linear16" and v.image_path.suffix == ".png"
    img = v.image()
    assert img.shape == (48, 64, 3)
    # interior of each half (demosaicing blends only near the edge between them)
    assert np.abs(img[4:-4, 4:26] - [0.2, 0.4, 0.6]).max() < 2e-3
    assert np.abs(img[4:-4, 38:-4] - [0.5, 0.1, 0.3]).max() < 2e-3
    ex = v.metadata["exposure"]
    assert ex["iso"] == 400 and ex["exposure_time_s"] == pytest.approx(1 / 250)
    assert ex["f_number"] == pytest.approx(2.8) and ex["white_level"] == WHITE
    ex2 = scene.view("IMG_0002").metadata["exposure"]
    assert ex2["ev100"] == pytest.approx(np.log2(64 * 60), rel=1e-4)
    assert v.metadata["needs_poses"] is True


def test_poses_from_a_colmap_model_matched_by_stem(tmp_path):
    folder = tmp_path / "raws"
    folder.mkdir()
    rig = make_rig(2, 32, 24)  # previews at half the RAW resolution
    rig.names = ["IMG_0001.jpg", "IMG_0002.jpg"]
    for n in rig.names:
        write_dng(folder / n.replace(".jpg", ".dng"), two_colour())
    cams, images, pts, tracks = rig_model(rig)
    colmap_io.write_model_text(tmp_path / "model", cams, images, pts, tracks)
    scene = load(RawAdapter, folder, tmp_path / "a", poses=str(tmp_path / "model"))
    assert "needs_poses" not in scene.metadata
    expect = [c.scaled(2.0).model_copy(update={"id": f"IMG_000{i + 1}"})
              for i, c in enumerate(rig.cameras)]
    assert_same_cameras(list(scene.cameras), expect, 1e-9)
    assert scene.files.get("sparse_points") is not None


def test_missing_pose_is_reported(tmp_path):
    folder = tmp_path / "raws"
    folder.mkdir()
    rig = make_rig(1, 32, 24)
    rig.names = ["IMG_0001.jpg"]
    write_dng(folder / "IMG_0001.dng", two_colour())
    write_dng(folder / "IMG_0009.dng", two_colour())
    colmap_io.write_model_text(tmp_path / "model", *rig_model(rig))
    with pytest.raises(InputError, match=r"no pose for 1 of 2 RAW files: IMG_0009\.dng"):
        load(RawAdapter, folder, tmp_path / "a", poses=str(tmp_path / "model"))
    scene = load(RawAdapter, folder, tmp_path / "b", poses=str(tmp_path / "model"),
                 skip_missing=True)
    assert scene.view_ids == ("IMG_0001",)


def test_undecodable_raw_names_the_file(tmp_path):
    folder = tmp_path / "raws"
    folder.mkdir()
    write_dng(folder / "IMG_0001.dng", two_colour())
    (folder / "IMG_0002.nef").write_bytes(b"II*\0" + b"\x00garbage" * 50)
    with pytest.raises(InputError) as e:
        load(RawAdapter, folder, tmp_path / "a")
    assert "IMG_0002.nef" in str(e.value) and "libraw cannot decode" in str(e.value)
    r = run_cli("import", folder, "--out", tmp_path / "s")
    assert r.returncode == 2 and "IMG_0002.nef" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "s").exists()
