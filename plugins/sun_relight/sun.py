"""Sun directions for relighting: the scene's sun frame, ``AZ,EL`` parsing, caster/shadow pairs.

The sun frame of a scene
------------------------
- **up** is ``scene.up`` (recorded, else the normalised median camera up).
- **reference axis** (azimuth 0), projected onto the horizon plane (normal to up):
  1. ``scene.metadata["sun_reference_axis"]`` when present: three numbers, or one of
     ``"+x" "-x" "+y" "-y" "+z" "-z"``;
  2. otherwise the world +x axis, or the world +y axis when +x lies within 25 degrees of
     up (|x . up| > 0.9). This depends on the scene's world frame only (not on camera
     order), so it is stable across runs and views. For the synthetic scenes (+z up) it
     is +x.
- **second axis** ``up x reference`` (for +z up and +x reference: +y); azimuth grows from
  the reference axis towards it, in degrees in [0, 360).
- **elevation** is the angle above the horizon plane, in degrees, in (0, 90].

The direction towards the sun is ``cos(el) cos(az) ref + cos(el) sin(az) second +
sin(el) up``: for +z up that is ``(cos el cos az, cos el sin az, sin el)``, the convention
of the synthetic scenes (docs/synthetic.md, ``mvframe_datasets.synth.truth.sun_vector``);
it is re-implemented here, not imported (plugins import no other plugin) and the tests
check that the two agree on the synthetic frame.

Internally a sun is always a unit (3,) float64 vector in world coordinates pointing from
the scene towards the sun.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mvframe import InputError, Scene

_AXES = {"+x": (1.0, 0.0, 0.0), "-x": (-1.0, 0.0, 0.0), "+y": (0.0, 1.0, 0.0),
         "-y": (0.0, -1.0, 0.0), "+z": (0.0, 0.0, 1.0), "-z": (0.0, 0.0, -1.0)}


@dataclass(frozen=True)
class SunFrame:
    """Orthonormal frame for sun angles: ``up``, ``reference`` (azimuth 0) and ``second``
    (azimuth 90) = up x reference, each a unit (3,) float64 vector."""

    up: np.ndarray
    reference: np.ndarray
    second: np.ndarray

    @classmethod
    def from_axes(cls, up: Sequence[float] | np.ndarray,
                  reference: Sequence[float] | np.ndarray | None = None) -> SunFrame:
        """A frame from an up vector and an optional reference axis (projected onto the
        horizon; by default the world +x, or +y when +x is within 25 degrees of up)."""
        u = np.asarray(up, dtype=np.float64).reshape(3)
        n = float(np.linalg.norm(u))
        if not np.all(np.isfinite(u)) or n < 1e-12:
            raise InputError(f"up vector {u.tolist()}: must be a finite non-zero vector")
        u = u / n
        if reference is None:
            x = np.array([1.0, 0.0, 0.0])
            ref = x if abs(float(x @ u)) <= 0.9 else np.array([0.0, 1.0, 0.0])
        else:
            ref = np.asarray(reference, dtype=np.float64).reshape(3)
            if not np.all(np.isfinite(ref)):
                raise InputError(f"sun reference axis {ref.tolist()}: not finite")
        r = ref - (ref @ u) * u
        rn = float(np.linalg.norm(r))
        if rn < 1e-6 * max(float(np.linalg.norm(ref)), 1e-12) or rn < 1e-12:
            raise InputError(f"sun reference axis {ref.tolist()}: parallel to up "
                             f"{u.tolist()} (it must have a horizontal component)")
        r = r / rn
        return cls(up=u, reference=r, second=np.cross(u, r))

    @property
    def matrix(self) -> np.ndarray:
        """Rows reference, second, up (3, 3): world vector -> frame coordinates."""
        return np.stack([self.reference, self.second, self.up])


def _axis_from_metadata(value: Any) -> np.ndarray:
    if isinstance(value, str):
        key = value.strip().lower()
        if key in ("x", "y", "z"):
            key = "+" + key
        if key not in _AXES:
            raise InputError(f"scene metadata sun_reference_axis {value!r}: expected three "
                             "numbers or one of +x, -x, +y, -y, +z, -z")
        return np.array(_AXES[key])
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        a = np.zeros(0)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise InputError(f"scene metadata sun_reference_axis {value!r}: expected three "
                         "finite numbers or one of +x, -x, +y, -y, +z, -z")
    return a


def sun_frame(scene: Scene | SunFrame | tuple) -> SunFrame:
    """The sun frame of a scene (see the module docstring). A :class:`SunFrame` is returned
    as is; a tuple ``(up, reference)`` or ``(up,)`` builds one with :meth:`SunFrame.from_axes`."""
    if isinstance(scene, SunFrame):
        return scene
    if isinstance(scene, tuple):
        return SunFrame.from_axes(*scene)
    ref = scene.metadata.get("sun_reference_axis")
    return SunFrame.from_axes(scene.up, None if ref is None else _axis_from_metadata(ref))


def direction_from_az_el(frame: Scene | SunFrame | tuple, azimuth_deg: float,
                         elevation_deg: float) -> np.ndarray:
    """Unit vector (3,) towards the sun for azimuth and elevation in degrees.

    ``frame``: a Scene, a :class:`SunFrame` or ``(up, reference_axis)``. No horizon check
    here (see :func:`check_above_horizon` and :func:`parse_az_el`)."""
    f = sun_frame(frame)
    a, e = math.radians(float(azimuth_deg)), math.radians(float(elevation_deg))
    d = (math.cos(e) * math.cos(a) * f.reference + math.cos(e) * math.sin(a) * f.second
         + math.sin(e) * f.up)
    return d / np.linalg.norm(d)


def az_el_from_direction(frame: Scene | SunFrame | tuple,
                         direction: Sequence[float] | np.ndarray) -> tuple[float, float]:
    """``(azimuth in [0, 360), elevation in [-90, 90])`` in degrees of a direction (3,)."""
    f = sun_frame(frame)
    d = np.asarray(direction, dtype=np.float64).reshape(3)
    n = float(np.linalg.norm(d))
    if not np.isfinite(n) or n < 1e-12:
        raise InputError(f"sun direction {d.tolist()}: must be a finite non-zero vector")
    x, y, z = f.matrix @ (d / n)
    az = math.degrees(math.atan2(y, x)) % 360.0
    if math.hypot(x, y) < 1e-12:
        az = 0.0
    return float(az), float(math.degrees(math.asin(max(-1.0, min(1.0, z)))))


def elevation_of(frame: Scene | SunFrame | tuple, direction: np.ndarray) -> float:
    """Elevation in degrees of a direction above the scene horizon."""
    return az_el_from_direction(frame, direction)[1]


def check_above_horizon(frame: Scene | SunFrame | tuple, direction: np.ndarray,
                        what: str = "sun") -> np.ndarray:
    """Normalise ``direction`` (3,) and refuse it (InputError) when it is not above the
    scene horizon."""
    d = np.asarray(direction, dtype=np.float64).reshape(3)
    n = float(np.linalg.norm(d))
    if not np.all(np.isfinite(d)) or n < 1e-12:
        raise InputError(f"{what}: direction {d.tolist()} must be a finite non-zero vector")
    d = d / n
    el = elevation_of(frame, d)
    if el <= 0.0:
        raise InputError(f"{what}: sun below the horizon (elevation {el:.1f} deg; it must "
                         "be above 0)")
    return d


def parse_az_el(text: str, option: str = "--sun") -> tuple[float, float]:
    """``"AZIMUTH,ELEVATION"`` in degrees to ``(azimuth in [0, 360), elevation)``.

    InputError (naming ``option``) when it is not two finite numbers, when the elevation is
    above 90, or when the sun is at or below the horizon (``sun below the horizon``)."""
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != 2 or not all(parts):
        raise InputError(f"{option} {text!r}: expected AZIMUTH,ELEVATION in degrees, "
                         "for example 135,30")
    try:
        az, el = float(parts[0]), float(parts[1])
    except ValueError:
        raise InputError(f"{option} {text!r}: expected two numbers AZIMUTH,ELEVATION in "
                         "degrees, for example 135,30") from None
    if not (math.isfinite(az) and math.isfinite(el)):
        raise InputError(f"{option} {text!r}: azimuth and elevation must be finite")
    if el <= 0.0:
        raise InputError(f"{option} {text!r}: sun below the horizon (elevation {el:g} deg; "
                         "it must be above 0 and at most 90)")
    if el > 90.0:
        raise InputError(f"{option} {text!r}: elevation {el:g} deg is above 90 (the zenith)")
    return az % 360.0, el


def sun_from_text(frame: Scene | SunFrame | tuple, text: str,
                  option: str = "--sun") -> np.ndarray:
    """Parse ``"AZ,EL"`` and return the unit direction (3,) towards the sun."""
    az, el = parse_az_el(text, option)
    return direction_from_az_el(frame, az, el)


def _parse_point(text: str, option: str, which: str) -> np.ndarray:
    parts = [p.strip() for p in text.split(",")]
    try:
        if len(parts) != 3:
            raise ValueError
        p = np.array([float(x) for x in parts])
    except ValueError:
        raise InputError(f"{option}: the {which} point {text!r} must be three numbers "
                         "X,Y,Z") from None
    if not np.all(np.isfinite(p)):
        raise InputError(f"{option}: the {which} point {text!r} must be finite")
    return p


def parse_shadow_pair(text: str,
                      option: str = "--source-from-shadow") -> tuple[np.ndarray, np.ndarray]:
    """``"X,Y,Z:X,Y,Z"`` (caster point, then its shadow, world coordinates) to two (3,)."""
    halves = str(text).split(":")
    if len(halves) != 2:
        raise InputError(f"{option} {text!r}: expected CASTER:SHADOW as X,Y,Z:X,Y,Z "
                         "(a point of the shadow caster, then the point of its shadow)")
    return (_parse_point(halves[0], option, "caster"),
            _parse_point(halves[1], option, "shadow"))


def sun_from_shadow_pair(caster: Sequence[float] | np.ndarray,
                         shadow: Sequence[float] | np.ndarray,
                         frame: Scene | SunFrame | tuple | None = None,
                         option: str = "--source-from-shadow",
                         scale: float | None = None) -> np.ndarray:
    """The source sun from a caster point and the point of its shadow (thesis 4.5): the
    light travels from the sun past the caster to the shadow, so the unit direction
    towards the sun is ``normalise(caster - shadow)`` (3,).

    Refused (InputError): non-finite points, points closer than ``1e-6 * scale`` (scale:
    the scene extent when a Scene is given, else 1), and, with a frame, a caster that is
    not above its shadow (the sun would be at or below the horizon)."""
    c = np.asarray(caster, dtype=np.float64).reshape(3)
    s = np.asarray(shadow, dtype=np.float64).reshape(3)
    if not (np.all(np.isfinite(c)) and np.all(np.isfinite(s))):
        raise InputError(f"{option}: caster and shadow points must be finite")
    if scale is None:
        scale = frame.extent() if isinstance(frame, Scene) else 1.0
    d = c - s
    n = float(np.linalg.norm(d))
    if n <= 1e-6 * max(scale, 1e-12):
        raise InputError(f"{option}: the caster {c.tolist()} and its shadow {s.tolist()} are "
                         "the same point; click a point of the caster and the point of its "
                         "shadow")
    d = d / n
    if frame is not None:
        el = elevation_of(frame, d)
        if el <= 0.0:
            raise InputError(f"{option}: sun below the horizon (elevation {el:.1f} deg): the "
                             "caster must be above its shadow (did you swap the two points?)")
    return d


def angle_between_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle in degrees between two (3,) directions."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    c = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))
