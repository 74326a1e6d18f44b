"""Capture time and place (mvframe.core.geo): the photos' EXIF and Mapillary tags, the sun's
position, north from the cameras' GPS positions, and `relight --source-sun capture`."""

from __future__ import annotations

import json
import math
import shutil
from datetime import UTC, datetime, timedelta

import numpy as np
import pytest
from PIL import Image
from test_formats_common import REAL

import mvframe
from conftest import run_cli
from mvframe import geo


def _elevation_max(day: datetime, lat: float, lon: float) -> tuple[float, float]:
    """Highest elevation of ``day`` (minute steps) and its azimuth."""
    best = (-90.0, 0.0)
    for m in range(0, 1440, 1):
        az, el = geo.solar_position(day + timedelta(minutes=m), lat, lon, refraction=False)
        if el > best[0]:
            best = (el, az)
    return best


def test_noon_sun_at_the_solstices_and_equinox():
    """At true noon the elevation is 90 - latitude + declination (+23.44 deg at the June
    solstice, -23.44 in December, about 0 at the equinox), due south in the north and due
    north in the south; the hour of true noon follows the longitude (4 min a degree)."""
    june, dec, march = (datetime(2021, 6, 21, tzinfo=UTC), datetime(2021, 12, 21, tzinfo=UTC),
                        datetime(2021, 3, 20, tzinfo=UTC))
    el, az = _elevation_max(june, 55.7, 13.2)
    assert el == pytest.approx(90 - 55.7 + 23.44, abs=0.05)
    assert az == pytest.approx(180.0, abs=1.0)
    el, az = _elevation_max(dec, 55.7, 13.2)
    assert el == pytest.approx(90 - 55.7 - 23.44, abs=0.05)
    el, az = _elevation_max(june, -33.9, 151.2)  # Sydney, winter
    assert el == pytest.approx(90 - 33.9 - 23.44, abs=0.05)
    assert min(az, 360 - az) < 1.0  # the noon sun is due north
    el, _ = _elevation_max(march, 0.0, 0.0)
    assert el == pytest.approx(90.0, abs=0.6)
    # morning and afternoon mirror each other about true noon
    noon = min(range(600, 840), key=lambda m: -geo.solar_position(
        june + timedelta(minutes=m), 48.0, -2.0, refraction=False)[1])
    a1, e1 = geo.solar_position(june + timedelta(minutes=noon - 180), 48.0, -2.0)
    a2, e2 = geo.solar_position(june + timedelta(minutes=noon + 180), 48.0, -2.0)
    assert e1 == pytest.approx(e2, abs=0.1) and a1 + a2 == pytest.approx(360.0, abs=0.6)
    # 2 degrees west puts true noon 8 minutes later than at Greenwich
    assert noon * 60 == pytest.approx(12 * 3600 + 8 * 60 + 90, abs=180)  # + the equation of time
    # refraction lifts the sun, most near the horizon
    low = [geo.solar_position(june + timedelta(hours=h), 55.7, 13.2, r)[1]
           for h in (2.4,) for r in (False, True)]
    assert 0.05 < low[1] - low[0] < 0.6


def _rational(x: float, den: int = 10000):
    from PIL.TiffImagePlugin import IFDRational

    return IFDRational(round(x * den), den)


def _write_jpeg(path, *, gps=None, exif_time=None, description=None):
    img = Image.fromarray(np.full((12, 16, 3), 128, np.uint8))
    exif = Image.Exif()
    if description is not None:
        exif[270] = description
    if exif_time is not None:
        local, offset = exif_time
        exif.get_ifd(0x8769)[36867] = local
        exif.get_ifd(0x8769)[36881] = offset
    if gps is not None:
        lat, lon, alt = gps
        g = exif.get_ifd(0x8825)
        g[1], g[3] = ("N" if lat >= 0 else "S"), ("E" if lon >= 0 else "W")
        for tag, v in ((2, abs(lat)), (4, abs(lon))):
            d = int(v)
            m = int((v - d) * 60)
            s = (v - d - m / 60) * 3600
            g[tag] = (_rational(d, 1), _rational(m, 1), _rational(s))
        g[6] = _rational(alt, 100)
    img.save(path, exif=exif)


def test_read_capture_from_exif_and_mapillary(tmp_path):
    """EXIF GPS (S and W refs negative) and DateTimeOriginal with its offset to UTC;
    Mapillary's JSON description where the standard tags are absent; a PNG without EXIF
    has no capture metadata."""
    a = tmp_path / "a.jpg"
    _write_jpeg(a, gps=(-33.8568, -70.25, 512.5), exif_time=("2023:01:15 17:30:00", "-03:00"))
    c = geo.read_capture(a)
    assert c["latitude"] == pytest.approx(-33.8568, abs=1e-6)
    assert c["longitude"] == pytest.approx(-70.25, abs=1e-6)
    assert c["altitude_m"] == pytest.approx(512.5)
    assert c["time_utc"] == "2023-01-15T20:30:00.000Z"
    assert c["source"] == "exif"

    b = tmp_path / "b.jpg"
    _write_jpeg(b, description=json.dumps({
        "MAPCaptureTime": "2014_06_07_10_24_05_656", "MAPLatitude": "55.698167",
        "MAPLongitude": "13.195389", "MAPGPSAccuracyMeters": "10.0",
        "MAPLocalTimeZone": "Europe/Stockholm (GMT+2) offset 7200 (Daylight)"}))
    c = geo.read_capture(b)
    assert c == {"time_utc": "2014-06-07T10:24:05.656Z", "latitude": 55.698167,
                 "longitude": 13.195389, "gps_accuracy_m": 10.0, "utc_offset_s": 7200,
                 "source": "mapillary"}

    # EXIF GPS wins over the description's; the time comes from the description
    _write_jpeg(b, gps=(48.0, 2.0, 30.0), description=json.dumps({
        "MAPCaptureTime": "2014_06_07_10_24_05_656", "MAPLatitude": "55.7"}))
    c = geo.read_capture(b)
    assert c["latitude"] == pytest.approx(48.0) and c["time_utc"].startswith("2014-06-07T10:24")
    assert c["source"] == "exif+mapillary"

    p = tmp_path / "c.png"
    Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(p)
    assert geo.read_capture(p) is None
    assert geo.read_capture(tmp_path / "missing.jpg") is None
    # a local time without its offset is not a UTC time
    _write_jpeg(a, exif_time=("2023:01:15 17:30:00", ""))
    assert geo.read_capture(a) is None


def test_tifffile_tags_read_as_pil_gives_them():
    """A TIFF-based RAW's GPS sub-IFD as tifffile parses it (names, flat rational tuples)
    gives the same record as PIL's (codes, pairs); the GPS stamps are UTC."""
    import tifffile

    gps = geo.tifffile_codes({
        "GPSLatitudeRef": "S", "GPSLatitude": (33, 1, 51, 1, 2448, 100),
        "GPSLongitudeRef": "E", "GPSLongitude": (151, 1, 12, 1, 3000, 100),
        "GPSAltitude": (585, 10), "GPSDateStamp": "2022:08:01",
        "GPSTimeStamp": (16, 1, 45, 1, 10, 1), "NotATag": 3}, tifffile.TIFF.GPS_TAGS)
    assert gps[2] == [(33, 1), (51, 1), (2448, 100)] and gps[6] == (585, 10)
    c = geo.capture_from_tags(None, {}, gps)
    assert c["latitude"] == pytest.approx(-(33 + 51 / 60 + 24.48 / 3600))
    assert c["longitude"] == pytest.approx(151 + 12 / 60 + 30 / 3600)
    assert c["altitude_m"] == pytest.approx(58.5)
    assert c["time_utc"] == "2022-08-01T16:45:10.000Z" and c["source"] == "exif"
    assert geo.capture_from_tags(None, {}, {}) is None


def test_register_north_recovers_the_frame():
    """Camera centres = a rotated, scaled copy of their east/north positions plus 1 m of
    GPS noise: north, east and the scale come back; a flipped up fits the mirror better."""
    rng = np.random.default_rng(3)
    en = np.cumsum(rng.normal(size=(30, 2)) * [4.0, 9.0], axis=0)  # a winding walk
    yaw = math.radians(37.0)
    north_w = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    east_w = np.cross(north_w, [0.0, 0.0, 1.0])
    centres = (np.outer(en[:, 0], east_w) + np.outer(en[:, 1], north_w)) / 8.0
    centres += np.array([3.0, -1.0, 1.6])
    noisy = en + rng.normal(size=en.shape)
    r = geo.register_north(centres, [0, 0, 1], noisy)
    assert np.degrees(np.arccos(np.clip(r.north @ north_w, -1, 1))) < 1.0
    assert np.degrees(np.arccos(np.clip(r.east @ east_w, -1, 1))) < 1.0
    assert r.metres_per_unit == pytest.approx(8.0, rel=0.02)
    assert r.residual_m < 2.0 < r.reflected_residual_m
    assert r.uncertainty_deg < 3.0
    # the direction of a compass azimuth and elevation
    d = r.direction(90.0, 0.0)
    assert d @ east_w > 0.999
    assert r.compass(r.direction(123.0, 45.0)) == pytest.approx((123.0, 45.0))
    flipped = geo.register_north(centres, [0, 0, -1], noisy)
    assert flipped.reflected_residual_m < flipped.residual_m
    with pytest.raises(ValueError, match="at least 3"):
        geo.register_north(centres[:2], [0, 0, 1], noisy[:2])


def _geotag(scene_dir, *, north=(0.0, 1.0, 0.0), metres_per_unit=10.0, views=None,
            time="2021-06-21T09:00:00.000Z", lat0=45.0, lon0=6.0, offset=7200):
    """Write capture metadata into a scene: each camera's GPS position from its centre
    (east = north x up, +z up), the same capture time."""
    data = json.loads((scene_dir / "scene.json").read_text())
    n = np.asarray(north, float)
    e = np.cross(n, [0.0, 0.0, 1.0])
    for k, v in enumerate(data["views"]):
        if views is not None and k not in views:
            continue
        R, t = np.array(v["camera"]["R"]), np.array(v["camera"]["t"])
        c = -R.T @ t * metres_per_unit
        lat = lat0 + math.degrees(c @ n / geo.EARTH_RADIUS_M)
        lon = lon0 + math.degrees(c @ e / (geo.EARTH_RADIUS_M * math.cos(math.radians(lat0))))
        v["metadata"]["capture"] = {"latitude": lat, "longitude": lon, "time_utc": time}
        if offset is not None:
            v["metadata"]["capture"]["utc_offset_s"] = offset
    (scene_dir / "scene.json").write_text(json.dumps(data))


@pytest.fixture()
def geo_room(room, tmp_path):
    dst = tmp_path / "georoom"
    shutil.copytree(room, dst)
    _geotag(dst, north=(0.6, 0.8, 0.0))
    return dst


def test_capture_sun_in_the_scene_frame(geo_room):
    """The sun of the capture's time and place, placed through the registration: its
    compass azimuth measured from the scene's north (here 0.6, 0.8, 0), its elevation
    above the scene's up."""
    s = mvframe.Scene.load(geo_room)
    cs = geo.capture_sun(s)
    az, el = geo.solar_position(datetime(2021, 6, 21, 9, tzinfo=UTC), cs.latitude,
                                cs.longitude)
    assert (cs.azimuth_deg, cs.elevation_deg) == pytest.approx((az, el))
    north, east = np.array([0.6, 0.8, 0.0]), np.array([0.8, -0.6, 0.0])
    d = cs.direction
    assert math.degrees(math.atan2(d @ east, d @ north)) % 360 == pytest.approx(az, abs=0.05)
    assert math.degrees(math.asin(d[2])) == pytest.approx(el, abs=0.05)
    assert cs.registration.metres_per_unit == pytest.approx(10.0, rel=1e-3)
    assert cs.summary()["views"] == 12


def test_scene_times():
    """HH:MM is local time on the capture's day in the photos' UTC offset; an ISO time
    needs its zone."""
    class _S:
        name = "s"
        views = [type("V", (), {"metadata": {"capture": {
            "time_utc": "2021-06-21T23:30:00.000Z", "utc_offset_s": 7200}}})()]

    t = geo.parse_scene_time(_S, "17:05", "--sun")
    assert t == datetime(2021, 6, 22, 15, 5, tzinfo=UTC)  # 01:30 local is the 22nd
    assert geo.parse_scene_time(_S, "2020-01-01T12:00-05:00", "--sun") == \
        datetime(2020, 1, 1, 17, tzinfo=UTC)
    for bad, needle in (("25:00", "not a time of day"), ("2020-01-01T12:00", "no time zone")):
        with pytest.raises(mvframe.InputError, match=needle):
            geo.parse_scene_time(_S, bad, "--sun")
    _S.views[0].metadata["capture"].pop("utc_offset_s")
    with pytest.raises(mvframe.RequirementError, match="no UTC offset"):
        geo.parse_scene_time(_S, "17:05", "--sun")
    assert geo.is_time_text("9:30") and geo.is_time_text("2020-01-01T12:00Z")
    assert not geo.is_time_text("135,30")


def test_relight_with_the_capture_sun_to_a_time(geo_room, tmp_path):
    """`--source-sun capture --sun 17:00` through the CLI: relit, with the suns it used and
    where they came from recorded, and a time-lapse of the afternoon (4.5.6.2) whose frames
    change with the hour; a time of night is refused."""
    out = tmp_path / "o"
    day = tmp_path / "afternoon.json"
    day.write_text(json.dumps(["14:00", "17:00", "20:00"]))
    p = run_cli("chain", geo_room, "relight", "--sun", "17:00", "--source-sun", "capture",
                "--view", "v000", "--sun-path", day, "--out", out)
    assert p.returncode == 0, p.stderr
    s = mvframe.Scene.load(out)
    lapse = s.files["timelapse"]
    frames = [np.asarray(Image.open(lapse / f"frame_{i:04d}.png"), float) for i in range(3)]
    assert (lapse / "timelapse.mp4").stat().st_size > 0
    import cv2

    video = cv2.VideoCapture(str(lapse / "timelapse.mp4"))
    shown = []
    while (got := video.read())[0]:
        shown.append(got[1])
    video.release()
    assert len(shown) == 3 and shown[0].shape == (120, 160, 3)  # every frame, in the video
    assert all(f.shape == (120, 160, 3) for f in frames)
    assert np.abs(frames[0] - frames[2]).mean() > 1.0  # 14:00 and 20:00 differ
    rec = s.metadata["relight"]
    src = mvframe.Scene.load(geo_room)
    cs = geo.capture_sun(src)
    assert rec["source_sun_capture"]["time_utc"] == "2021-06-21T09:00:00.000Z"
    from mvframe_sun_relight.sun import az_el_from_direction

    assert rec["source_sun_az_el"] == pytest.approx(list(az_el_from_direction(s, cs.direction)))
    assert rec["target_sun_time"]["time_utc"] == "2021-06-21T15:00:00.000Z"  # 17:00 at +2 h
    tgt = geo.sun_at(src, datetime(2021, 6, 21, 15, tzinfo=UTC), "--sun")
    assert rec["target_sun_az_el"] == pytest.approx(list(az_el_from_direction(s, tgt.direction)))
    assert np.allclose(s.lighting.sun.direction, tgt.direction)
    assert 180 < tgt.azimuth_deg < 300  # an afternoon sun in the west
    # --source-sun takes a time too (a photo clock known to be wrong)
    from mvframe_sun_relight.editor import RelightParams, source_sun_of

    got = source_sun_of(src, RelightParams(sun="200,40", source_sun="13:00"), None)
    assert np.allclose(got, geo.sun_at(src, datetime(2021, 6, 21, 11, tzinfo=UTC), "x").direction)
    # and a time-lapse's path: times and [azimuth, elevation] mixed; a night time refused
    from mvframe_sun_relight.editor import _read_path
    from mvframe_sun_relight.sun import direction_from_az_el

    path = tmp_path / "day.json"
    path.write_text(json.dumps(["08:00", [120, 30], "2021-06-21T18:00Z"]))
    suns = _read_path(str(path), src)
    assert np.allclose(suns[0], geo.sun_at(src, datetime(2021, 6, 21, 6, tzinfo=UTC),
                                           "x").direction)
    assert np.allclose(suns[1], direction_from_az_el(src, 120, 30))
    assert np.allclose(suns[2], geo.sun_at(src, datetime(2021, 6, 21, 18, tzinfo=UTC),
                                           "x").direction)
    path.write_text(json.dumps(["08:00", "23:59"]))
    with pytest.raises(mvframe.InputError, match="entry 1.*below the horizon"):
        _read_path(str(path), src)
    night = tmp_path / "n"
    p = run_cli("chain", geo_room, "relight", "--sun", "23:30", "--source-sun", "capture",
                "--out", night)
    assert p.returncode == 2 and "below the horizon" in p.stderr and not night.exists()


def test_capture_sun_refusals(room, tmp_path):
    """No capture metadata, too few GPS positions, positions that do not spread: status 2,
    the message says what is missing, nothing written."""
    out = tmp_path / "o"

    def refused(scene_dir, *needles):
        p = run_cli("chain", scene_dir, "relight", "--sun", "200,40", "--source-sun",
                    "capture", "--out", out)
        assert p.returncode == 2, p.stderr
        assert "Traceback" not in p.stderr
        for n in needles:
            assert n in p.stderr, (n, p.stderr)
        assert not out.exists()

    refused(room, "no view records its capture time")
    few = tmp_path / "few"
    shutil.copytree(room, few)
    _geotag(few, views={0, 1})
    refused(few, "2 of 12 views record a GPS position", "at least 3")
    tight = tmp_path / "tight"
    shutil.copytree(room, tight)
    _geotag(tight, metres_per_unit=0.5)
    refused(tight, "spread over", "find north")
    night = tmp_path / "night"
    shutil.copytree(room, night)
    _geotag(night, time="2021-06-21T23:00:00.000Z")
    refused(night, "below the horizon")


def test_real_capture_records_time_and_place(tmp_path):
    """lund's photos carry Mapillary's tags: `mvframe import` keeps them per view."""
    if not (REAL / "lund").is_dir():
        pytest.skip(f"{REAL / 'lund'} is absent")
    out = tmp_path / "lund"
    p = run_cli("-q", "import", REAL / "lund", "--out", out)
    assert p.returncode == 0, p.stderr
    s = mvframe.Scene.load(out)
    caps = [v.metadata["capture"] for v in s.views]
    assert len(caps) == 29
    assert caps[0]["time_utc"] == "2014-06-07T10:24:05.656Z"
    assert all(55.69 < c["latitude"] < 55.71 and 13.18 < c["longitude"] < 13.21 for c in caps)
    r = geo.capture_sun(s).registration
    assert r.spread_m > 30 and r.residual_m < 0.3 * r.spread_m


def test_info_shows_the_capture(geo_room, room):
    """`mvframe info` says what the views record of their capture and the sun then."""
    p = run_cli("info", geo_room)
    assert p.returncode == 0, p.stderr
    assert "capture: 12 views timed (2021-06-21T09:00:00.000Z" in p.stdout
    assert "12 with GPS; sun then: compass azimuth" in p.stdout
    data = json.loads(run_cli("info", "--json", geo_room).stdout)
    cs = geo.capture_sun(mvframe.Scene.load(geo_room))
    assert data["capture"]["sun"]["compass_azimuth_deg"] == pytest.approx(cs.azimuth_deg)
    plain = json.loads(run_cli("info", "--json", room).stdout)
    assert plain["capture"] == {"timed_views": 0, "placed_views": 0}
    assert "capture:" not in run_cli("info", room).stdout


def test_sun_bench_against_the_capture_and_its_day(geo_room, room, tmp_path):
    """`mvframe bench sun` on a geotagged scene without truth: both cues' estimates against
    the capture's sun, and their distance to the day's sun path, which is never more than
    the error against a sun on that path; the capture's own sun is on it."""
    out = tmp_path / "sun.json"
    p = run_cli("-q", "--threads", "2", "bench", "sun", "--scene", geo_room, "--json", out)
    assert p.returncode == 0, p.stderr
    data = json.loads(out.read_text())
    assert data["reference"]["kind"] == "capture"
    assert data["capture"]["time_utc"] == "2021-06-21T09:00:00.000Z"
    for cue in ("detector", "luminance"):
        r = data["results"][cue]
        assert 0 <= r["day_path_distance_deg"] <= r["source_sun_error_deg"] + 0.5
        assert 0 <= r["compass_azimuth_deg"] < 360 and r["seconds"] > 0
    s = mvframe.Scene.load(geo_room)
    ang, near = geo.nearest_on_day(s, geo.capture_sun(s).direction, "x", step_minutes=1.0)
    assert ang < 0.2 and near.time_utc.startswith("2021-06-21T09:0")
    # no reference at all: refused
    p = run_cli("-q", "bench", "sun", "--scene", room)
    assert p.returncode == 2 and "no reference sun" in p.stderr
