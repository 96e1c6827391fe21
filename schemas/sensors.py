"""Camera messages: intrinsics, depth and infrared images, point clouds (raw little-endian)."""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from tmsbot.schemas.base import Finite, Header, Message

#: Image encodings: numpy dtype (little-endian) of one pixel.
ENCODING_DTYPES: dict[str, np.dtype] = {
    "16UC1": np.dtype("<u2"),  # depth in millimetres or a 16-bit amplitude image
    "32FC1": np.dtype("<f4"),  # depth in metres
    "8UC1": np.dtype("u1"),
}
MAX_PIXELS = 4096 * 4096


class CameraIntrinsics(Message):
    """Pinhole intrinsics in pixels (OpenCV convention: x right, y down, z forward)."""

    width: int = Field(gt=0, le=4096)
    height: int = Field(gt=0, le=4096)
    fx: Finite = Field(gt=0)
    fy: Finite = Field(gt=0)
    cx: Finite
    cy: Finite
    #: OpenCV distortion (k1, k2, p1, p2, k3); zeros for an ideal or rectified camera.
    distortion: tuple[Finite, Finite, Finite, Finite, Finite] = (0.0, 0.0, 0.0, 0.0, 0.0)
    camera_id: str = Field(default="sim-kinect-v2", max_length=64)

    def matrix(self) -> np.ndarray:
        """(3, 3) camera matrix K."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])


class _Raster(Message):
    header: Header
    width: int = Field(gt=0, le=4096)
    height: int = Field(gt=0, le=4096)
    encoding: Literal["16UC1", "32FC1", "8UC1"]
    data: bytes

    @model_validator(mode="after")
    def _length_matches(self):
        expected = self.width * self.height * ENCODING_DTYPES[self.encoding].itemsize
        if len(self.data) != expected:
            raise ValueError(
                f"data must hold {self.width}x{self.height} {self.encoding} = {expected} bytes, "
                f"got {len(self.data)}"
            )
        return self

    def to_array(self) -> np.ndarray:
        """(height, width) read-only view of the pixels, dtype from the encoding."""
        return np.frombuffer(self.data, dtype=ENCODING_DTYPES[self.encoding]).reshape(
            self.height, self.width
        )

    @classmethod
    def from_array(cls, header: Header, image: np.ndarray, **fields):
        """Build from a (H, W) uint16, float32 or uint8 array (copied as little-endian bytes)."""
        image = np.asarray(image)
        if image.ndim != 2:
            raise ValueError(f"image must be (H, W), got {image.shape}")
        matches = [
            (name, dtype)
            for name, dtype in ENCODING_DTYPES.items()
            if image.dtype.kind == dtype.kind and image.dtype.itemsize == dtype.itemsize
        ]
        if not matches:
            raise ValueError(f"image dtype must be uint16, float32 or uint8, got {image.dtype}")
        encoding, dtype = matches[0]
        data = np.ascontiguousarray(image, dtype=dtype).tobytes()
        return cls(
            header=header,
            width=image.shape[1],
            height=image.shape[0],
            encoding=encoding,
            data=data,
            **fields,
        )


class DepthFrame(_Raster):
    """A depth image: ``16UC1`` millimetres (0 = no measurement) or ``32FC1`` metres (NaN = none).

    Carries the intrinsics so a frame can be back-projected on its own (recorded, replayed).
    """

    intrinsics: CameraIntrinsics | None = None

    def depth_m(self) -> np.ndarray:
        """(H, W) float32 depth in metres, NaN where there is no measurement."""
        image = self.to_array()
        if self.encoding == "16UC1":
            depth = image.astype(np.float32) * np.float32(1e-3)
            depth[image == 0] = np.nan
            return depth
        if self.encoding == "32FC1":
            return image.astype(np.float32)
        raise ValueError(f"encoding {self.encoding} is not a depth encoding")


class InfraredFrame(_Raster):
    """An infrared amplitude image in the same pixel grid as the depth image (Kinect v2)."""


class PointCloud(Message):
    """N points, (N, 3) float32 little-endian metres, in ``header.frame_id``."""

    header: Header
    count: int = Field(ge=0, le=MAX_PIXELS)
    data: bytes

    @model_validator(mode="after")
    def _length_matches(self):
        if len(self.data) != self.count * 12:
            raise ValueError(
                f"data must hold {self.count} x 3 float32 = {self.count * 12} bytes, "
                f"got {len(self.data)}"
            )
        return self

    def to_array(self) -> np.ndarray:
        """(N, 3) float32 read-only view."""
        return np.frombuffer(self.data, dtype="<f4").reshape(self.count, 3)

    @classmethod
    def from_array(cls, header: Header, points: np.ndarray) -> PointCloud:
        points = np.asarray(points)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"points must be (N, 3), got {points.shape}")
        if not np.all(np.isfinite(points)):
            raise ValueError("points must be finite")
        data = np.ascontiguousarray(points, dtype="<f4").tobytes()
        return cls(header=header, count=points.shape[0], data=data)
