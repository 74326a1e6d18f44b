"""The pinhole Camera: an immutable pydantic model with projection and ray helpers."""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    PlainSerializer,
    WithJsonSchema,
    field_validator,
    model_validator,
)

from . import geometry


def _as_frozen_array(shape: tuple[int, ...]):
    def convert(value: Any) -> np.ndarray:
        a = np.array(value, dtype=np.float64)
        if a.shape != shape:
            raise ValueError(f"expected an array of shape {shape}, got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError("contains a non-finite value")
        a.setflags(write=False)
        return a

    return convert


Matrix3 = Annotated[
    np.ndarray,
    BeforeValidator(_as_frozen_array((3, 3))),
    PlainSerializer(lambda a: a.tolist(), return_type=list),
    WithJsonSchema({"type": "array", "items": {"type": "array", "items": {"type": "number"}}}),
]
Vector3 = Annotated[
    np.ndarray,
    BeforeValidator(_as_frozen_array((3,))),
    PlainSerializer(lambda a: a.tolist(), return_type=list),
    WithJsonSchema({"type": "array", "items": {"type": "number"}}),
]


class Camera(BaseModel):
    """A pinhole camera: OpenCV axes, ``R, t`` world to camera, intrinsics in pixels.

    Pixel centres sit at integer + 0.5 (see :mod:`mvframe.core.geometry`). Immutable: the
    ``with_*`` methods return new cameras.
    """

    model_config = ConfigDict(frozen=True, arbitrary_types_allowed=True, extra="forbid")

    id: str = Field(min_length=1)
    width: int = Field(gt=0)
    height: int = Field(gt=0)
    fx: float = Field(gt=0)
    fy: float = Field(gt=0)
    cx: float
    cy: float
    R: Matrix3 = Field(default_factory=lambda: np.eye(3))
    t: Vector3 = Field(default_factory=lambda: np.zeros(3))

    @field_validator("fx", "fy", "cx", "cy")
    @classmethod
    def _finite(cls, v: float) -> float:
        if not np.isfinite(v):
            raise ValueError("must be finite")
        return v

    @model_validator(mode="after")
    def _rotation(self) -> Camera:
        R = self.R
        if np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
            raise ValueError("R must be a rotation matrix (orthonormal, determinant +1)")
        return self

    # -- derived quantities -------------------------------------------------------------
    @property
    def K(self) -> np.ndarray:
        """Intrinsic matrix (3, 3)."""
        return geometry.intrinsics_matrix(self.fx, self.fy, self.cx, self.cy)

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` in pixels."""
        return (self.width, self.height)

    @property
    def center(self) -> np.ndarray:
        """Optical centre in world coordinates, (3,)."""
        return -self.R.T @ self.t

    @property
    def forward(self) -> np.ndarray:
        """Viewing direction (camera +z) in world coordinates, (3,)."""
        return self.R[2].copy()

    @property
    def up(self) -> np.ndarray:
        """World direction that points up in the image (camera -y), (3,)."""
        return -self.R[1]

    def world_to_camera(self) -> np.ndarray:
        """4x4 world-to-camera matrix."""
        m = np.eye(4)
        m[:3, :3] = self.R
        m[:3, 3] = self.t
        return m

    def camera_to_world(self) -> np.ndarray:
        """4x4 camera-to-world matrix (OpenCV axes)."""
        return np.linalg.inv(self.world_to_camera())

    def fov_degrees(self) -> tuple[float, float]:
        """Horizontal and vertical field of view in degrees."""
        return (
            float(np.degrees(2 * np.arctan(self.width / (2 * self.fx)))),
            float(np.degrees(2 * np.arctan(self.height / (2 * self.fy)))),
        )

    # -- geometry ---------------------------------------------------------------------
    def project(self, points: np.ndarray):
        """World points (..., 3) to ``(uv (..., 2), z (...))``; see :func:`geometry.project`."""
        return geometry.project(self.K, self.R, self.t, np.asarray(points))

    def unproject(self, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Pixel coordinates (..., 2) at camera depth z (...) to world points (..., 3)."""
        return geometry.unproject(self.K, self.R, self.t, np.asarray(uv), np.asarray(z))

    def rays(self, uv: np.ndarray | None = None):
        """``(origin (3,), unit directions (..., 3))`` through uv, by default every pixel
        centre as (H, W, 3)."""
        if uv is None:
            uv = geometry.pixel_centers(self.width, self.height)
        return geometry.camera_rays(self.K, self.R, self.t, np.asarray(uv))

    def in_image(self, uv: np.ndarray) -> np.ndarray:
        """Whether continuous pixel coordinates (..., 2) fall inside the image, (...) bool."""
        return (
            (uv[..., 0] >= 0) & (uv[..., 0] < self.width) & (uv[..., 1] >= 0)
            & (uv[..., 1] < self.height)
        )

    # -- constructors and copies -----------------------------------------------------------
    def with_pose(self, R: np.ndarray, t: np.ndarray) -> Camera:
        return self.model_copy(update={"R": _as_frozen_array((3, 3))(R),
                                       "t": _as_frozen_array((3,))(t)})

    def scaled(self, factor: float) -> Camera:
        """The same camera for an image resized by ``factor`` (pixel-centre convention)."""
        w = max(1, round(self.width * factor))
        h = max(1, round(self.height * factor))
        sx, sy = w / self.width, h / self.height
        return self.model_copy(
            update={"width": w, "height": h, "fx": self.fx * sx, "fy": self.fy * sy,
                    "cx": self.cx * sx, "cy": self.cy * sy}
        )

    @classmethod
    def look_at(cls, id: str, eye, target, up, width: int, height: int,
                fov_x_degrees: float = 60.0) -> Camera:
        """A camera at ``eye`` looking at ``target`` with ``up`` upwards in the image."""
        R, t = geometry.look_at(eye, target, up)
        fx = width / (2 * np.tan(np.radians(fov_x_degrees) / 2))
        return cls(id=id, width=width, height=height, fx=fx, fy=fx, cx=width / 2,
                   cy=height / 2, R=R, t=t)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Camera):
            return NotImplemented
        return self.model_dump() == other.model_dump()

    def __hash__(self) -> int:
        return hash(self.model_dump_json())
