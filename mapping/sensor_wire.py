"""The sensor stream's wire format, `trilha-sensors/1` (see docs/sensor-stream.md). Pure codec.

Every frame: a 12-byte header (magic b"TRLS", version u8, kind u8, reserved u16, payload
length u32, little-endian) and the payload. Kinds: 1 = depth image, 2 = detections.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

MAGIC = b"TRLS"
VERSION = 1
KIND_DEPTH, KIND_DETECTIONS = 1, 2
HEADER = struct.Struct("<4sBBHI")
_DEPTH_HEAD = struct.Struct("<dHH4f3f16d")  # t, w, h, fx fy cx cy, depth_scale min max, T (row-major)
_DETECTIONS_HEAD = struct.Struct("<dH")
_DETECTION = struct.Struct("<i4f")  # id, x, y, z, radius (world ENU, m)
MAX_PAYLOAD = 64 * 1024 * 1024


class WireError(ValueError):
    """A frame that does not follow the format; the message says what is wrong."""


@dataclass(frozen=True)
class DepthFrame:
    time_s: float
    depth_m: np.ndarray  # (H, W) float32, 0 = no return
    intrinsics: tuple[float, float, float, float]
    T_world_camera: np.ndarray
    min_range_m: float
    max_range_m: float


@dataclass(frozen=True)
class Detection:
    id: int
    position_m: np.ndarray
    radius_m: float


@dataclass(frozen=True)
class Detections:
    time_s: float
    items: tuple[Detection, ...]


def encode_depth(frame: DepthFrame, depth_scale_m: float = 0.001) -> bytes:
    depth = np.asarray(frame.depth_m, dtype=float)
    h, w = depth.shape
    raw = np.clip(np.round(np.nan_to_num(depth, nan=0.0) / depth_scale_m), 0, 65535).astype("<u2")
    head = _DEPTH_HEAD.pack(frame.time_s, w, h, *frame.intrinsics, depth_scale_m, frame.min_range_m,
                            frame.max_range_m, *np.asarray(frame.T_world_camera, dtype=float).ravel())
    payload = head + raw.tobytes()
    return HEADER.pack(MAGIC, VERSION, KIND_DEPTH, 0, len(payload)) + payload


def encode_detections(dets: Detections) -> bytes:
    payload = _DETECTIONS_HEAD.pack(dets.time_s, len(dets.items)) + b"".join(
        _DETECTION.pack(int(d.id), *np.asarray(d.position_m, dtype=float), d.radius_m) for d in dets.items)
    return HEADER.pack(MAGIC, VERSION, KIND_DETECTIONS, 0, len(payload)) + payload


def parse_header(data: bytes) -> tuple[int, int]:
    """(kind, payload length) of a 12-byte header; WireError if it is not one of ours."""
    if len(data) != HEADER.size:
        raise WireError(f"header must be {HEADER.size} bytes, got {len(data)}")
    magic, version, kind, _, length = HEADER.unpack(data)
    if magic != MAGIC:
        raise WireError(f"bad magic {magic!r} (expected {MAGIC!r})")
    if version != VERSION:
        raise WireError(f"unsupported version {version} (this reader knows {VERSION})")
    if kind not in (KIND_DEPTH, KIND_DETECTIONS):
        raise WireError(f"unknown frame kind {kind}")
    if length > MAX_PAYLOAD:
        raise WireError(f"payload of {length} bytes is over the {MAX_PAYLOAD} limit")
    return kind, length


def decode_payload(kind: int, payload: bytes) -> DepthFrame | Detections:
    if kind == KIND_DEPTH:
        if len(payload) < _DEPTH_HEAD.size:
            raise WireError("depth payload shorter than its header")
        fields = _DEPTH_HEAD.unpack_from(payload)
        t, w, h = fields[0], fields[1], fields[2]
        fx, fy, cx, cy, scale, rmin, rmax = fields[3:10]
        T = np.array(fields[10:26]).reshape(4, 4)
        expected = _DEPTH_HEAD.size + 2 * w * h
        if len(payload) != expected:
            raise WireError(f"depth payload is {len(payload)} bytes, {w}x{h} needs {expected}")
        if not (scale > 0 and np.all(np.isfinite(T))):
            raise WireError("depth frame has a bad scale or pose")
        raw = np.frombuffer(payload, dtype="<u2", offset=_DEPTH_HEAD.size).reshape(h, w)
        return DepthFrame(t, raw.astype(np.float32) * np.float32(scale), (fx, fy, cx, cy), T, rmin, rmax)
    if kind == KIND_DETECTIONS:
        if len(payload) < _DETECTIONS_HEAD.size:
            raise WireError("detections payload shorter than its header")
        t, n = _DETECTIONS_HEAD.unpack_from(payload)
        if len(payload) != _DETECTIONS_HEAD.size + n * _DETECTION.size:
            raise WireError(f"detections payload does not hold {n} detections")
        items = tuple(
            Detection(i, np.array([x, y, z]), r)
            for i, x, y, z, r in _DETECTION.iter_unpack(payload[_DETECTIONS_HEAD.size:]))
        return Detections(t, items)
    raise WireError(f"unknown frame kind {kind}")
