"""Where and when a capture was taken: the photos' time and GPS position, the sun's position
in the sky then and there, and the scene's north found from the cameras' GPS positions.

A phone photo records when (EXIF ``DateTimeOriginal`` with ``OffsetTimeOriginal``, or the
GPS date and time stamps, which are UTC) and where (EXIF GPS latitude, longitude,
altitude). Mapillary's capture apps write the same in a JSON ``ImageDescription``
(``MAPCaptureTime``, read as UTC, ``MAPLatitude``, ...): lund's photos carry only that,
and their shadows do not bear its time out (docs/relight.md). :func:`read_capture` reads
either at import (JPEG, PNG, TIFF through PIL; the TIFF-based RAWs PIL does not open,
DNG, CR2, NEF, through tifffile), into each view's ``metadata["capture"]``:

    {"time_utc": "2014-06-07T10:24:05.656Z", "latitude": 55.6981, "longitude": 13.1954,
     "altitude_m": 37.0, "gps_accuracy_m": 10.0, "utc_offset_s": 7200, "source": "mapillary"}

(a key is absent when the photo does not say it; ``gps_dop`` is the GPS tags' dilution
of precision; a local time without its UTC offset is not kept).

:func:`solar_position` is the NOAA solar calculator's algorithm (after Meeus,
*Astronomical Algorithms*): azimuth clockwise from true north and apparent elevation
(with atmospheric refraction). The tests check it against what needs no table: the noon
elevations at the solstices and equinox to 0.05 degree, and the symmetry about true noon.

:func:`register_north` finds north and east in the scene's frame: the cameras' centres
projected on the horizon plane (normal to ``up``) are fitted to their GPS positions (local
east/north metres) by a 2D similarity, rotation and scale, least squares (Umeyama). A
reflection that fits better says the scene's up is upside down.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta, timezone
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError, RequirementError

#: mean Earth radius (m) for the local east/north plane
EARTH_RADIUS_M = 6_371_008.8

_EXIF_IFD, _GPS_IFD = 0x8769, 0x8825
_DATETIME_ORIGINAL, _OFFSET_TIME_ORIGINAL, _IMAGE_DESCRIPTION = 36867, 36881, 270


# -- reading ---------------------------------------------------------------------------------
def _ratio(v: Any) -> float:
    if isinstance(v, tuple) and len(v) == 2:
        return float(v[0]) / float(v[1])
    return float(v)


def _dms(value: Any, ref: Any, negative: str) -> float | None:
    try:
        parts = [_ratio(x) for x in value]
        deg = parts[0] + (parts[1] / 60.0 if len(parts) > 1 else 0.0) + \
            (parts[2] / 3600.0 if len(parts) > 2 else 0.0)
    except (TypeError, ValueError, ZeroDivisionError, IndexError):
        return None
    if not math.isfinite(deg):
        return None
    if isinstance(ref, bytes):
        ref = ref.decode("ascii", "replace")
    return -deg if str(ref).strip().upper().startswith(negative) else deg


def iso_utc(t: datetime) -> str:
    """``t`` as an ISO UTC time with milliseconds and ``Z``."""
    return t.astimezone(UTC).strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"


def parse_time(text: str) -> datetime:
    """An ISO time (``...Z`` or with an offset) as an aware UTC datetime; ValueError when it
    has no time zone."""
    t = datetime.fromisoformat(text.strip().replace("Z", "+00:00"))
    if t.tzinfo is None:
        raise ValueError(f"time {text!r} has no time zone")
    return t.astimezone(UTC)


def _exif_time(exif_ifd: Mapping[int, Any], gps: Mapping[int, Any]) -> str | None:
    # the GPS stamps are UTC by definition
    date, hms = gps.get(29), gps.get(7)
    if date and hms:
        try:
            h, m, s = (_ratio(x) for x in hms)
            d = datetime.strptime(str(date).strip(), "%Y:%m:%d").replace(tzinfo=UTC)
            return iso_utc(d + timedelta(hours=h, minutes=m, seconds=s))
        except (TypeError, ValueError, ZeroDivisionError):
            pass
    local, offset = exif_ifd.get(_DATETIME_ORIGINAL), exif_ifd.get(_OFFSET_TIME_ORIGINAL)
    if local and offset:
        try:
            t = datetime.strptime(f"{str(local).strip()} {str(offset).strip()}",
                                  "%Y:%m:%d %H:%M:%S %z")
            return iso_utc(t)
        except ValueError:
            pass
    return None


def _mapillary(description: Any) -> dict[str, Any]:
    if isinstance(description, bytes):
        description = description.decode("utf-8", "replace")
    if not isinstance(description, str) or "MAP" not in description:
        return {}
    try:
        d = json.loads(description)
    except ValueError:
        return {}
    if not isinstance(d, dict):
        return {}
    out: dict[str, Any] = {}
    try:
        t = datetime.strptime(str(d["MAPCaptureTime"]), "%Y_%m_%d_%H_%M_%S_%f")
        out["time_utc"] = iso_utc(t.replace(tzinfo=UTC))
    except (KeyError, ValueError):
        pass
    m = re.search(r"offset (-?\d+)", str(d.get("MAPLocalTimeZone", "")))
    if m:
        out["utc_offset_s"] = int(m.group(1))
    for key, name in (("MAPLatitude", "latitude"), ("MAPLongitude", "longitude"),
                      ("MAPAltitude", "altitude_m"), ("MAPGPSAccuracyMeters",
                                                      "gps_accuracy_m")):
        try:
            v = float(d[key])
        except (KeyError, TypeError, ValueError):
            continue
        if math.isfinite(v):
            out[name] = v
    return out


def _pil_tags(path: str | Path):
    """(description, EXIF sub-IFD, GPS sub-IFD) by tag code, read by PIL; None when PIL
    cannot open the file."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            exif = im.getexif()
            exif_ifd = dict(exif.get_ifd(_EXIF_IFD))
            for tag in (_DATETIME_ORIGINAL, _OFFSET_TIME_ORIGINAL):  # TIFF/EP: in IFD0
                if tag in exif:
                    exif_ifd.setdefault(tag, exif[tag])
            return exif.get(_IMAGE_DESCRIPTION), exif_ifd, dict(exif.get_ifd(_GPS_IFD))
    except Exception:  # noqa: BLE001 - any unreadable header means "no capture metadata"
        return None


def tifffile_codes(tags: Mapping[str, Any], registry) -> dict[int, Any]:
    """tifffile's EXIF or GPS sub-IFD (a dict by tag name, rationals as flat tuples
    ``(num, den, num, den, ...)``) by tag code, rationals as ``(num, den)`` pairs (one pair
    alone), as PIL gives them."""
    out: dict[int, Any] = {}
    for name, value in tags.items():
        try:
            code = int(registry[name])
        except (KeyError, TypeError, ValueError):
            continue
        if code in (2, 4, 6, 7, 11) and isinstance(value, tuple) and value and \
                len(value) % 2 == 0:
            pairs = [(value[i], value[i + 1]) for i in range(0, len(value), 2)]
            value = pairs[0] if len(pairs) == 1 else pairs
        out[code] = value
    return out


def _tiff_tags(path: str | Path):
    """The same as :func:`_pil_tags` through tifffile, for the TIFF-based RAW files PIL
    does not open (DNG, CR2, NEF: CFA data); None when tifffile cannot read the file."""
    try:
        import tifffile

        with tifffile.TiffFile(path) as tf:
            tags = tf.pages.first.tags  # the first IFD, always a page (not a frame)
            exif = dict(tags["ExifTag"].value) if "ExifTag" in tags else {}
            gps = dict(tags["GPSTag"].value) if "GPSTag" in tags else {}
            ifd0 = {t.code: t.value for t in tags.values()
                    if t.code in (_IMAGE_DESCRIPTION, _DATETIME_ORIGINAL, _OFFSET_TIME_ORIGINAL)}
    except Exception:  # noqa: BLE001 - not a TIFF either: no capture metadata
        return None
    exif_ifd = tifffile_codes(exif, tifffile.TIFF.EXIF_TAGS)
    for tag in (_DATETIME_ORIGINAL, _OFFSET_TIME_ORIGINAL):
        if tag in ifd0:
            exif_ifd.setdefault(tag, ifd0[tag])
    return ifd0.get(_IMAGE_DESCRIPTION), exif_ifd, tifffile_codes(gps, tifffile.TIFF.GPS_TAGS)


def read_capture(path: str | Path) -> dict[str, Any] | None:
    """The capture time (UTC) and GPS position a photo records (see the module docstring),
    or None when it records neither or neither PIL nor (for TIFF-based RAWs) tifffile
    reads its header (EXR, a missing file)."""
    found = _pil_tags(path) or _tiff_tags(path)
    return None if found is None else capture_from_tags(*found)


def capture_from_tags(description: Any, exif_ifd: Mapping[int, Any],
                      gps: Mapping[int, Any]) -> dict[str, Any] | None:
    """:func:`read_capture`'s record from the tags: the image description (Mapillary's
    JSON), the EXIF sub-IFD and the GPS sub-IFD by tag code (rationals as ``(num, den)``)."""
    out: dict[str, Any] = {}
    lat = _dms(gps.get(2), gps.get(1, "N"), "S") if 2 in gps else None
    lon = _dms(gps.get(4), gps.get(3, "E"), "W") if 4 in gps else None
    if lat is not None and lon is not None and abs(lat) <= 90 and abs(lon) <= 180 \
            and (lat, lon) != (0.0, 0.0):
        out.update(latitude=lat, longitude=lon)
        if 6 in gps:
            try:
                alt = _ratio(gps[6])
                below = gps.get(5) in (1, b"\x01")
                out["altitude_m"] = -alt if below else alt
            except (TypeError, ValueError, ZeroDivisionError):
                pass
        if 11 in gps:  # GPSDOP: not metres, but kept as the accuracy hint when nothing else
            try:
                out["gps_dop"] = _ratio(gps[11])
            except (TypeError, ValueError, ZeroDivisionError):
                pass
    t = _exif_time(exif_ifd, gps)
    if t is not None:
        out["time_utc"] = t
    zone = str(exif_ifd.get(_OFFSET_TIME_ORIGINAL, ""))
    offset = re.match(r"^\s*([+-])(\d{2}):(\d{2})\s*$", zone)
    if offset:
        sign = -1 if offset.group(1) == "-" else 1
        out["utc_offset_s"] = sign * (int(offset.group(2)) * 3600 + int(offset.group(3)) * 60)
    # the standard tags win; Mapillary's fill what they lack
    standard = set(out)
    for k, v in _mapillary(description).items():
        out.setdefault(k, v)
    if not out:
        return None
    added = set(out) - standard
    out["source"] = "exif" if not added else ("mapillary" if not standard else "exif+mapillary")
    return out


# -- the sun ---------------------------------------------------------------------------------
def solar_position(when: datetime, latitude: float, longitude: float,
                   refraction: bool = True) -> tuple[float, float]:
    """``(azimuth, elevation)`` of the sun in degrees at ``when`` (an aware datetime) seen
    from ``latitude``, ``longitude`` (degrees, east positive): azimuth clockwise from true
    north in [0, 360), elevation above the horizon (apparent, with refraction, unless
    ``refraction`` is False). NOAA's algorithm (module docstring)."""
    if when.tzinfo is None:
        raise ValueError("solar_position: the time must have a time zone")
    t_utc = when.astimezone(UTC)
    jd = t_utc.timestamp() / 86400.0 + 2440587.5
    T = (jd - 2451545.0) / 36525.0
    L0 = (280.46646 + T * (36000.76983 + T * 0.0003032)) % 360.0
    M = 357.52911 + T * (35999.05029 - 0.0001537 * T)
    e = 0.016708634 - T * (0.000042037 + 0.0000001267 * T)
    Mr = math.radians(M)
    C = (math.sin(Mr) * (1.914602 - T * (0.004817 + 0.000014 * T))
         + math.sin(2 * Mr) * (0.019993 - 0.000101 * T) + math.sin(3 * Mr) * 0.000289)
    omega = math.radians(125.04 - 1934.136 * T)
    lam = math.radians(L0 + C - 0.00569 - 0.00478 * math.sin(omega))
    eps0 = 23.0 + (26.0 + (21.448 - T * (46.815 + T * (0.00059 - T * 0.001813))) / 60.0) / 60.0
    eps = math.radians(eps0 + 0.00256 * math.cos(omega))
    decl = math.asin(math.sin(eps) * math.sin(lam))
    y = math.tan(eps / 2.0) ** 2
    L0r = math.radians(L0)
    eot = 4.0 * math.degrees(y * math.sin(2 * L0r) - 2 * e * math.sin(Mr)
                             + 4 * e * y * math.sin(Mr) * math.cos(2 * L0r)
                             - 0.5 * y * y * math.sin(4 * L0r) - 1.25 * e * e * math.sin(2 * Mr))
    minutes = (t_utc.hour * 60.0 + t_utc.minute + t_utc.second / 60.0
               + t_utc.microsecond / 6e7)
    tst = (minutes + eot + 4.0 * longitude) % 1440.0
    ha = math.radians(tst / 4.0 - 180.0)
    lat = math.radians(latitude)
    cos_z = math.sin(lat) * math.sin(decl) + math.cos(lat) * math.cos(decl) * math.cos(ha)
    zen = math.acos(max(-1.0, min(1.0, cos_z)))
    az = math.degrees(math.atan2(math.sin(ha), math.cos(ha) * math.sin(lat)
                                 - math.tan(decl) * math.cos(lat))) + 180.0
    el = 90.0 - math.degrees(zen)
    if refraction:
        el += _refraction(el)
    return az % 360.0, el


def _refraction(el: float) -> float:
    """NOAA's atmospheric refraction correction (degrees) for a true elevation ``el``."""
    if el > 85.0:
        return 0.0
    te = math.tan(math.radians(el))
    if el > 5.0:
        arcsec = 58.1 / te - 0.07 / te ** 3 + 0.000086 / te ** 5
    elif el > -0.575:
        arcsec = 1735.0 + el * (-518.2 + el * (103.4 + el * (-12.79 + el * 0.711)))
    else:
        arcsec = -20.774 / te
    return arcsec / 3600.0


# -- north in the scene ----------------------------------------------------------------------
def east_north(latitude: Sequence[float], longitude: Sequence[float],
               origin: tuple[float, float] | None = None) -> np.ndarray:
    """(N, 2) east and north metres of GPS positions from ``origin`` (default: their mean),
    on a sphere of the mean Earth radius (equirectangular). Against WGS84's radii of
    curvature, lengths are within 0.35 % and directions within 0.13 degree between 35 and
    56 degrees of latitude (computed at 35, 45 and 55.7)."""
    lat = np.radians(np.asarray(latitude, dtype=np.float64))
    lon = np.radians(np.asarray(longitude, dtype=np.float64))
    lat0, lon0 = (np.radians(origin) if origin is not None
                  else (float(lat.mean()), float(lon.mean())))
    east = (lon - lon0) * math.cos(lat0) * EARTH_RADIUS_M
    north = (lat - lat0) * EARTH_RADIUS_M
    return np.stack([east, north], axis=1)


@dataclass(frozen=True)
class GeoRegistration:
    """North and east (unit (3,) world vectors on the horizon), ``up``; ``metres_per_unit``
    from the fit's scale; the fit's ``residual_m`` (RMS, metres), the positions'
    ``spread_m`` (RMS distance from their mean), the ``views`` used, and
    ``reflected_residual_m``: the residual of the mirror-image fit (smaller than
    ``residual_m`` when the scene's up is upside down).
    ``uncertainty_deg`` is the rotation's standard error were the GPS errors independent
    (residual over spread over sqrt(N - 2)); a GPS that drifts along the walk makes the
    real error larger."""

    north: np.ndarray
    east: np.ndarray
    up: np.ndarray
    metres_per_unit: float
    residual_m: float
    reflected_residual_m: float
    spread_m: float
    uncertainty_deg: float
    views: int

    def direction(self, azimuth_deg: float, elevation_deg: float) -> np.ndarray:
        """Unit world vector for a compass azimuth (clockwise from north) and elevation."""
        a, e = math.radians(azimuth_deg), math.radians(elevation_deg)
        d = (math.cos(e) * (math.cos(a) * self.north + math.sin(a) * self.east)
             + math.sin(e) * self.up)
        return d / np.linalg.norm(d)

    def compass(self, direction: np.ndarray) -> tuple[float, float]:
        """The compass azimuth in [0, 360) and elevation (degrees) of a world direction:
        the inverse of :meth:`direction`."""
        d = np.asarray(direction, dtype=np.float64).reshape(3)
        d = d / np.linalg.norm(d)
        az = math.degrees(math.atan2(float(d @ self.east), float(d @ self.north))) % 360.0
        return az, math.degrees(math.asin(max(-1.0, min(1.0, float(d @ self.up)))))


def _fit_2d(p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Rotation R (2, 2, det +1), scale s and RMS residual of q ~ s R p + t (Umeyama)."""
    pc, qc = p - p.mean(0), q - q.mean(0)
    H = qc.T @ pc / len(p)
    U, S, Vt = np.linalg.svd(H)
    D = np.diag([1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    R = U @ D @ Vt
    var_p = float((pc ** 2).sum() / len(p))
    s = float(np.trace(np.diag(S) @ D) / var_p) if var_p > 0 else 0.0
    res = qc - s * pc @ R.T
    return R, s, float(np.sqrt((res ** 2).sum(1).mean()))


def register_north(centres: np.ndarray, up: Sequence[float],
                   east_north_m: np.ndarray) -> GeoRegistration:
    """North and east in the scene's frame from camera ``centres`` (N, 3, scene units) and
    their GPS positions ``east_north_m`` (N, 2, metres), given the scene's ``up``.

    ValueError when fewer than 3 positions are given or they all coincide."""
    c = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
    q = np.asarray(east_north_m, dtype=np.float64).reshape(-1, 2)
    if len(c) != len(q) or len(c) < 3:
        raise ValueError(f"need at least 3 cameras with a GPS position, got {len(q)}")
    u = np.asarray(up, dtype=np.float64).reshape(3)
    u = u / np.linalg.norm(u)
    a = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    a = a - (a @ u) * u
    a /= np.linalg.norm(a)
    b = np.cross(u, a)  # (a, b, up) right-handed, like (east, north, up)
    p = np.stack([c @ a, c @ b], axis=1)
    spread_q = float(np.sqrt(((q - q.mean(0)) ** 2).sum(1).mean()))
    spread_p = float(np.sqrt(((p - p.mean(0)) ** 2).sum(1).mean()))
    if spread_q <= 0 or spread_p <= 0:
        raise ValueError("the cameras' GPS positions (or centres) all coincide")
    R, s, res = _fit_2d(p, q)
    _, _, res_mirror = _fit_2d(p * np.array([1.0, -1.0]), q)
    # q = s R p: a scene direction with plane coordinates x maps to R x in (east, north);
    # north (0, 1) comes from x = R^T (0, 1)
    xn, xe = R.T @ np.array([0.0, 1.0]), R.T @ np.array([1.0, 0.0])
    north = xn[0] * a + xn[1] * b
    east = xe[0] * a + xe[1] * b
    return GeoRegistration(north=north / np.linalg.norm(north),
                           east=east / np.linalg.norm(east), up=u,
                           metres_per_unit=s, residual_m=res, reflected_residual_m=res_mirror,
                           spread_m=spread_q,
                           uncertainty_deg=math.degrees(math.atan2(
                               res, spread_q * math.sqrt(max(len(q) - 2, 1)))),
                           views=len(q))


# -- the capture's sun -----------------------------------------------------------------------
#: the GPS positions must spread over at least this many metres (RMS) to find north
MIN_SPREAD_M = 10.0
#: and the fit may miss them by at most this share of the spread (atan 0.3: 17 degrees)
MAX_RELATIVE_RESIDUAL = 0.3


@dataclass(frozen=True)
class CaptureSun:
    """The sun over a capture at ``time_utc`` (ISO): unit ``direction`` (3,) in the scene's
    frame, its compass ``azimuth_deg`` and ``elevation_deg``, the views' mean ``latitude``
    / ``longitude``, and the :class:`GeoRegistration` that placed it."""

    direction: np.ndarray
    azimuth_deg: float
    elevation_deg: float
    time_utc: str
    latitude: float
    longitude: float
    registration: GeoRegistration

    def summary(self) -> dict[str, Any]:
        r = self.registration
        return {"time_utc": self.time_utc, "latitude": self.latitude,
                "longitude": self.longitude, "compass_azimuth_deg": self.azimuth_deg,
                "elevation_deg": self.elevation_deg, "views": r.views,
                "gps_residual_m": r.residual_m, "gps_spread_m": r.spread_m,
                "north_uncertainty_deg": r.uncertainty_deg,
                "metres_per_unit": r.metres_per_unit}


def capture_times(scene) -> list[datetime]:
    """The views' capture times (UTC, aware), sorted; empty when none is recorded."""
    return sorted(parse_time(c["time_utc"]) for v in scene.views
                  if "time_utc" in (c := v.metadata.get("capture") or {}))


def register_scene(scene, what: str) -> tuple[GeoRegistration, float, float]:
    """North in ``scene`` from its views' GPS positions (:func:`register_north`), with the
    mean latitude and longitude. RequirementError (starting with ``what``) when fewer than
    3 views have a position, they spread over under :data:`MIN_SPREAD_M`, or the cameras
    do not fit them (residual over :data:`MAX_RELATIVE_RESIDUAL` of the spread)."""
    where = f"{what}: scene {scene.name!r}"
    placed = [(v, c) for v in scene.views
              if "latitude" in (c := v.metadata.get("capture") or {}) and "longitude" in c]
    if len(placed) < 3:
        raise RequirementError(f"{where}: {len(placed)} of {len(scene.views)} views record a "
                               "GPS position, at least 3 are needed to find north")
    lat = [float(c["latitude"]) for _, c in placed]
    lon = [float(c["longitude"]) for _, c in placed]
    centres = np.array([v.camera.center for v, _ in placed])
    try:
        reg = register_north(centres, scene.up, east_north(lat, lon))
    except ValueError as exc:
        raise RequirementError(f"{where}: {exc}") from None
    if reg.spread_m < MIN_SPREAD_M:
        raise RequirementError(f"{where}: the views' GPS positions spread over "
                               f"{reg.spread_m:.1f} m, under the {MIN_SPREAD_M:g} m needed to "
                               "find north from them")
    if reg.residual_m > MAX_RELATIVE_RESIDUAL * reg.spread_m:
        raise RequirementError(f"{where}: the cameras do not fit their GPS positions "
                               f"(residual {reg.residual_m:.1f} m over a spread of "
                               f"{reg.spread_m:.1f} m)")
    return reg, float(np.mean(lat)), float(np.mean(lon))


def sun_at(scene, when: datetime, what: str,
           placed: tuple[GeoRegistration, float, float] | None = None) -> CaptureSun:
    """The sun over ``scene``'s place at ``when`` (aware), in the scene's frame;
    InputError when it is below the horizon then. ``placed``: :func:`register_scene`'s
    result, made here when not given (a caller asking for many times fits north once)."""
    reg, la, lo = placed or register_scene(scene, what)
    az, el = solar_position(when, la, lo)
    if el <= 0.0:
        raise InputError(f"{what}: at {iso_utc(when)} the sun was below the horizon of "
                         f"scene {scene.name!r} (elevation {el:.1f} deg)")
    return CaptureSun(direction=reg.direction(az, el), azimuth_deg=az, elevation_deg=el,
                      time_utc=iso_utc(when), latitude=la, longitude=lo, registration=reg)


def capture_sun(scene, what: str = "--source-sun capture") -> CaptureSun:
    """The sun when and where ``scene``'s photos were taken (their ``capture`` metadata,
    written by ``mvframe import``): :func:`sun_at` the median capture time.
    RequirementError when no view records a time, or as :func:`register_scene`."""
    times = capture_times(scene)
    if not times:
        raise RequirementError(f"{what}: scene {scene.name!r}: no view records its capture "
                               "time (EXIF DateTimeOriginal with OffsetTimeOriginal, or the "
                               "GPS time stamps, read by `mvframe import`)")
    return sun_at(scene, times[len(times) // 2], what)


_CLOCK = re.compile(r"^\s*(\d{1,2}):(\d{2})\s*$")


def is_time_text(text: str) -> bool:
    """Whether ``text`` is a time for :func:`parse_scene_time` (``HH:MM`` or an ISO date
    and time) rather than ``AZ,EL``."""
    t = str(text).strip()
    return bool(_CLOCK.match(t)) or bool(re.match(r"^\d{4}-\d{2}-\d{2}T\d", t))


def parse_scene_time(scene, text: str, what: str) -> datetime:
    """``HH:MM`` (local time on the capture's day, in the UTC offset the photos record) or
    an ISO time with its zone (``2014-06-07T17:00+02:00``, ``...Z``) as an aware UTC
    datetime. InputError for a malformed time or an ISO time without zone;
    RequirementError when ``HH:MM`` is given but the photos record no capture time or no
    UTC offset."""
    t = str(text).strip()
    m = _CLOCK.match(t)
    if m is None:
        try:
            return parse_time(t)
        except ValueError as exc:
            raise InputError(f"{what} {text!r}: {exc} (give HH:MM, or an ISO time with "
                             "its offset such as 2014-06-07T17:00+02:00)") from None
    hh, mm = int(m.group(1)), int(m.group(2))
    if hh > 23 or mm > 59:
        raise InputError(f"{what} {text!r}: not a time of day (HH:MM, 00:00-23:59)")
    timed = bool(capture_times(scene))
    if not timed or not any("utc_offset_s" in (v.metadata.get("capture") or {})
                            for v in scene.views):
        raise RequirementError(f"{what} {text!r}: scene {scene.name!r}: the photos record "
                               f"{'no UTC offset' if timed else 'no capture time'}, so "
                               "HH:MM has no day or zone; give an ISO time with its offset "
                               "such as 2014-06-07T17:00+02:00")
    midnight, _ = capture_day(scene, what)
    return midnight.replace(hour=hh, minute=mm).astimezone(UTC)


def capture_day(scene, what: str) -> tuple[datetime, timezone]:
    """Local midnight (aware) of the capture's day and its zone: the median capture time in
    the photos' median UTC offset (UTC when they record none). RequirementError when no
    view records its capture time."""
    times = capture_times(scene)
    if not times:
        raise RequirementError(f"{what}: scene {scene.name!r}: no view records its capture "
                               "time")
    offsets = sorted(int(c["utc_offset_s"]) for v in scene.views
                     if "utc_offset_s" in (c := v.metadata.get("capture") or {}))
    zone = timezone(timedelta(seconds=offsets[len(offsets) // 2] if offsets else 0))
    local = times[len(times) // 2].astimezone(zone)
    return local.replace(hour=0, minute=0, second=0, microsecond=0), zone


def nearest_on_day(scene, direction: np.ndarray, what: str,
                   step_minutes: float = 2.0) -> tuple[float, CaptureSun]:
    """The angle (degrees) from ``direction`` (a unit world vector) to the nearest position
    the sun took above the horizon on the capture's day (:func:`capture_day`), sampled every
    ``step_minutes``, and the sun there. A truth-free bound on a sun estimate's error where
    the date is right but perhaps not the hour. RequirementError as :func:`register_scene`
    or when no view records its time."""
    midnight, _ = capture_day(scene, what)
    placed = register_scene(scene, what)
    reg, la, lo = placed
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    best: tuple[float, datetime] | None = None
    for k in range(int(round(24 * 60 / step_minutes)) + 1):
        t = midnight + timedelta(minutes=k * step_minutes)
        az, el = solar_position(t, la, lo)
        if el <= 0.0:
            continue
        ang = math.degrees(math.acos(max(-1.0, min(1.0, float(reg.direction(az, el) @ d)))))
        if best is None or ang < best[0]:
            best = (ang, t)
    if best is None:
        raise InputError(f"{what}: the sun did not rise on the capture's day over scene "
                         f"{scene.name!r}")
    return best[0], sun_at(scene, best[1], what, placed)
