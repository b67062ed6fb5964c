"""Thermal-camera files (DESIGN section 9): ``camera.toml``, ``poses.csv``, images, markers.

camera.toml
    ``width``, ``height`` (px, integers; default the FLIR A320's 320 x 240), then either
    ``fx, fy, cx, cy`` (px) or ``hfov_deg`` (0-180 deg; square pixels, principal point at the
    centre; default 25 deg), and optional OpenCV distortion ``k1, k2, p1, p2, k3`` (default 0).
    Any other key, a partial ``fx, fy, cx, cy`` set, both forms at once, or a value of the
    wrong kind is refused.
poses.csv
    ``image`` (file name relative to the images folder), ``x, y, z`` (m, camera centre, z > 0),
    attitude ``qw,qx,qy,qz`` or ``roll,pitch,yaw`` (rad) rotating camera-frame vectors (x right,
    y down the image, z optical axis) into the world; no attitude means straight down with the
    image's top toward +y (``0, 1, 0, 0``; roll = pi). Optional ``frame``: the 0-based frame
    of a multi-frame SEQ file (required there, refused elsewhere). CSV rules are those of
    :mod:`fieldsense.io.tables`; one image (and frame) may have one pose only.
Images
    A 2-D array of temperatures in degC, row 0 at the top: ``.npy``, ``.tif``/``.tiff``
    (tifffile, first page), ``.csv`` (numbers only, no header). FLIR radiometric files through
    flirpy: ``.fff``, ``.seq`` (a sequence of FFF frames, ``flirpy.io.seq.Seq``) and radiometric
    ``.jpg``/``.jpeg`` (the FFF data that FLIR cameras store in JPEG APP1 segments starting
    ``FLIR\\0``, joined in segment order and read by ``flirpy.io.fff.Fff``). Raw counts become
    degC by flirpy's ``raw2temp`` with the file's Planck constants, emissivity, distances and
    temperatures. Raw data stored as PNG is decoded with OpenCV and byte-swapped (ExifTool
    notes that FLIR cameras write it in the wrong byte order), big-endian raw is swapped too.
    NaN pixels are kept (skipped by the mosaic); infinite values, values below -273.15 degC or
    above 2000 degC (raw counts, not degC), and files without any finite pixel are refused.
markers.csv
    ``marker`` (id), ``x, y, z`` (m, motion-capture frame), ``u, v`` (px in the calibration
    image): one row per heated marker. (``correction.toml`` is read and written by
    :mod:`fieldsense.cli.groundtruth`.)
"""

from __future__ import annotations

import math
import struct
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fieldsense._typing import Array
from fieldsense.calibration.groundtruth import A320, Camera, CameraPose
from fieldsense.errors import InputError
from fieldsense.geometry.poses import euler_to_matrix, quaternion_to_matrix
from fieldsense.io.guard import check_seq_frames, guarded
from fieldsense.io.tables import (
    EULER,
    QUATERNION,
    CsvTable,
    PathLike,
    attitude_kind,
    read_csv,
)

IMAGE_SUFFIXES = (".npy", ".tif", ".tiff", ".csv", ".fff", ".seq", ".jpg", ".jpeg")
DISTORTION = ("k1", "k2", "p1", "p2", "k3")
PINHOLE = ("fx", "fy", "cx", "cy")
CAMERA_KEYS = ("width", "height", *PINHOLE, "hfov_deg", *DISTORTION)
DOWN = np.diag([1.0, -1.0, -1.0])  # straight down, image top toward +y (half turn about x)
TEMPERATURE_RANGE = (-273.15, 2000.0)  # degC: what a temperature image may hold
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
FLIR_APP1 = b"FLIR\x00"


def read_camera(path: PathLike | None) -> Camera:
    """Intrinsics from ``camera.toml`` (module docstring); ``None`` gives the A320 defaults."""
    if path is None:
        return Camera.from_hfov()
    name = str(path)
    data = read_toml(name)
    unknown = sorted(set(data) - set(CAMERA_KEYS))
    if unknown:
        raise InputError(
            f"{name}: unknown key {unknown[0]!r}; known keys: {', '.join(CAMERA_KEYS)}"
        )
    width, height = (_size(name, data, k, d) for k, d in (("width", A320[0]), ("height", A320[1])))
    dist = tuple(_number(name, data, k, 0.0) for k in DISTORTION)
    have = [k for k in PINHOLE if k in data]
    if have and "hfov_deg" in data:
        raise InputError(f"{name}: give either fx, fy, cx, cy or hfov_deg, not both")
    if have and len(have) < 4:
        lack = ", ".join(k for k in PINHOLE if k not in have)
        raise InputError(f"{name}: {', '.join(have)} without {lack}; give all of fx, fy, cx, cy")
    if not have:
        hfov = _number(name, data, "hfov_deg", A320[2])
        if not 0 < hfov < 180:
            raise InputError(f"{name}: key 'hfov_deg' must be in (0, 180) deg, got {hfov!r}")
        return Camera.from_hfov(width, height, hfov, dist)  # type: ignore[arg-type]
    fx, fy, cx, cy = (_number(name, data, k, 0.0) for k in PINHOLE)
    for key, value in (("fx", fx), ("fy", fy)):
        if value <= 0:
            raise InputError(f"{name}: key {key!r} must be > 0 px, got {value!r}")
    return Camera(width, height, fx, fy, cx, cy, dist)  # type: ignore[arg-type]


def read_toml(name: str) -> dict[str, Any]:
    """A TOML file's tables; an unreadable or invalid file is refused naming ``name``."""
    try:
        with open(name, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise InputError(f"{name}: no such file") from None
    except OSError as exc:
        raise InputError(f"{name}: cannot be read ({exc.strerror or exc})") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{name}: not valid TOML ({exc})") from None


def _number(name: str, data: dict[str, Any], key: str, default: float) -> float:
    value = data.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise InputError(f"{name}: key {key!r} must be a finite number, got {value!r}")
    return float(value)


def _size(name: str, data: dict[str, Any], key: str, default: int) -> int:
    value = data.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise InputError(f"{name}: key {key!r} must be a positive integer (px), got {value!r}")
    return int(value)


@dataclass(frozen=True)
class PoseTable:
    """The rows of ``poses.csv``: image names, SEQ frames (``None``: single image), poses."""

    name: str
    images: tuple[str, ...]
    frames: tuple[int | None, ...]
    poses: tuple[CameraPose, ...]
    lines: tuple[int, ...]

    def __len__(self) -> int:
        return len(self.images)

    def where(self, row: int) -> str:
        """``poses.csv line N`` for data row ``row``."""
        return f"{self.name} line {self.lines[row]}"


def read_poses(path: PathLike) -> PoseTable:
    """Read ``poses.csv`` (module docstring) into a :class:`PoseTable`."""
    table = read_csv(path)
    table.require("image", "x", "y", "z")
    names = [str(s) for s in table.text("image")]
    position = np.column_stack([table.numbers(c, allow_missing=False) for c in ("x", "y", "z")])
    frames = _frames(table)
    seen: dict[tuple[str, int | None], int] = {}
    for i, image in enumerate(names):
        if not image:
            raise table.error(i, "column 'image' is empty")
        if Path(image).is_absolute():
            raise table.error(i, f"image {image!r} must be relative to the images folder")
        if position[i, 2] <= 0:
            raise table.error(
                i, f"camera height z = {float(position[i, 2])!r} m: must be above the ground"
            )
        key = (image, frames[i])
        if key in seen:
            raise table.error(i, f"image {image!r} already has a pose on line {seen[key]}")
        seen[key] = table.lines[i]
    rotation = _rotations(table)
    poses = tuple(CameraPose(p, r) for p, r in zip(position, rotation, strict=True))
    return PoseTable(table.name, tuple(names), frames, poses, table.lines)


def _frames(table: CsvTable) -> tuple[int | None, ...]:
    if not table.has("frame"):
        return (None,) * len(table)
    out: list[int | None] = []
    for i, cell in enumerate(table.text("frame")):
        if not cell:
            out.append(None)
        elif cell.isdigit():
            out.append(int(cell))
        else:
            raise table.error(i, f"column 'frame' must be a frame index 0, 1, ..., got {cell!r}")
    return tuple(out)


def _rotations(table: CsvTable) -> Array:
    kind = attitude_kind(table)
    if kind == "none":
        return np.tile(DOWN, (len(table), 1, 1))
    names = QUATERNION if kind == "quaternion" else EULER
    a = np.column_stack([table.numbers(c, allow_missing=False) for c in names])
    if kind == "quaternion":
        zero = np.flatnonzero(np.all(a == 0, axis=1))
        if zero.size:
            raise table.error(int(zero[0]), "quaternion qw, qx, qy, qz is zero")
        return quaternion_to_matrix(a)
    big = np.argwhere(np.abs(a[:, :2]) > math.pi + 1e-9)
    if big.size:
        i, j = (int(k) for k in big[0])
        raise table.error(
            i, f"{names[j]} {float(a[i, j])!r} is beyond pi: attitude angles are in radians"
        )
    return euler_to_matrix(*a.T)


def list_images(folder: PathLike) -> list[Path]:
    """Files directly in ``folder`` with an image suffix (case-insensitive), sorted."""
    root = Path(folder)
    if not root.is_dir():
        raise InputError(f"{root}: not a folder (--images must name the folder of images)")
    return sorted(
        p
        for p in root.iterdir()
        if p.is_file() and not p.name.startswith(".") and p.suffix.lower() in IMAGE_SUFFIXES
    )


def read_image(path: PathLike, frame: int | None = None) -> Array:
    """A temperature image ``(rows, columns)`` in degC, row 0 at the top (module docstring)."""
    p = Path(path)
    kind = p.suffix.lower()
    if kind not in IMAGE_SUFFIXES:
        raise InputError(
            f"{p}: unknown image type {p.suffix!r}; known: {', '.join(IMAGE_SUFFIXES)}"
        )
    if frame is not None and kind != ".seq":
        raise InputError(f"{p}: a frame index ({frame}) is only meaningful for a .seq file")
    if not p.is_file():
        raise InputError(f"{p}: no such image file")
    with guarded(p, f"{kind[1:].upper()} image"):  # any decoder failure: one line, bounded time
        if kind == ".seq":
            check_seq_frames(p)
            values = _seq_frame(p, frame)
        elif kind in (".fff", ".jpg", ".jpeg"):
            data = _bytes(p)
            values = _fff_temperature(_jpeg_fff(p, data) if kind != ".fff" else data, str(p))
        else:
            values = _array(p, kind)
    return _checked(str(p), values)


def _bytes(p: Path) -> bytes:
    try:
        return p.read_bytes()
    except OSError as exc:
        raise InputError(f"{p}: cannot be read ({exc.strerror or exc})") from None


def _array(p: Path, kind: str) -> Array:
    try:
        if kind == ".npy":
            a = np.load(p, allow_pickle=False)
        elif kind == ".csv":
            a = np.loadtxt(p, delimiter=",", ndmin=2, encoding="utf-8")
        else:
            import tifffile

            a = tifffile.imread(p, key=0)
    except Exception as exc:  # decoders raise many kinds on a corrupt or truncated file
        raise InputError(f"{p}: not a readable {kind[1:].upper()} image ({exc})") from None
    a = np.asarray(a)
    if a.dtype.kind not in "biuf":
        raise InputError(f"{p}: holds {a.dtype} values, not temperatures")
    return np.asarray(a, dtype=float)


def _checked(name: str, a: Array) -> Array:
    if a.ndim != 2 or 0 in a.shape:
        raise InputError(f"{name}: not a 2-D temperature array (shape {a.shape})")
    finite = np.isfinite(a)
    if np.any(np.isinf(a)):
        raise InputError(f"{name}: holds infinite values")
    if not np.any(finite):
        raise InputError(f"{name}: holds no finite temperature")
    lo, hi = float(np.nanmin(a)), float(np.nanmax(a))
    if lo < TEMPERATURE_RANGE[0] or hi > TEMPERATURE_RANGE[1]:
        raise InputError(
            f"{name}: values from {lo:g} to {hi:g} lie outside {TEMPERATURE_RANGE[0]} .. "
            f"{TEMPERATURE_RANGE[1]} degC (images must hold temperatures in degC)"
        )
    return a


def _seq_frame(p: Path, frame: int | None) -> Array:
    from flirpy.io.seq import Seq

    try:
        seq = Seq(str(p), raw=True)
    except (OSError, struct.error, ValueError, IndexError) as exc:
        raise InputError(f"{p}: not a readable FLIR SEQ file ({exc})") from None
    n = len(seq)
    if n == 0:
        raise InputError(f"{p}: no FFF frame found (not a FLIR SEQ file, or corrupt)")
    if frame is None and n > 1:
        raise InputError(f"{p}: holds {n} frames; give the frame index in a 'frame' column")
    k = 0 if frame is None else frame
    if k >= n:
        raise InputError(f"{p}: frame {k} requested, but the file holds {n} (0 to {n - 1})")
    return _fff_temperature(bytes(seq[k]), f"{p} frame {k}")


def _jpeg_fff(p: Path, data: bytes) -> bytes:
    """The FFF data of a radiometric JPEG: FLIR APP1 payloads in segment order."""
    if data[:2] != b"\xff\xd8":
        raise InputError(f"{p}: not a JPEG file")
    chunks: dict[int, bytes] = {}
    last = 0
    i = 2
    while i + 4 <= len(data) and data[i] == 0xFF:
        marker, size = data[i + 1], int.from_bytes(data[i + 2 : i + 4], "big")
        if marker == 0xDA or size < 2:  # start of scan: no metadata segment follows
            break
        if i + 2 + size > len(data):
            raise InputError(f"{p}: JPEG segment at byte {i} runs past the end (truncated file?)")
        body = data[i + 4 : i + 2 + size]
        if marker == 0xE1 and body[:5] == FLIR_APP1 and len(body) >= 8:
            chunks[body[6]] = body[8:]
            last = max(last, body[7])
        i += 2 + size
    if not chunks:
        raise InputError(f"{p}: no FLIR radiometric data (not a radiometric JPEG)")
    if sorted(chunks) != list(range(last + 1)):
        raise InputError(
            f"{p}: FLIR segments {sorted(chunks)} of 0 to {last} are incomplete (truncated file?)"
        )
    return b"".join(chunks[k] for k in range(last + 1))


def _fff_temperature(data: bytes, name: str) -> Array:
    """Temperatures (degC) of one FFF image, through ``flirpy.io.fff.Fff``."""
    from flirpy.io.fff import Fff

    if data[:4] != b"FFF\x00":
        raise InputError(f"{name}: not FLIR FFF data (no 'FFF' header)")
    try:
        fff = Fff(data)
        raw = next((r for r in fff.records if r.record_type == 1), None)
        if raw is None:
            raise InputError(f"{name}: FLIR file without a raw thermal image record")
        if "Planck R1" not in fff.meta:
            raise InputError(f"{name}: FLIR file without camera information (Planck constants)")
        fff.image = _raw_counts(data, raw, fff.width, fff.height, name)
        with np.errstate(all="ignore"):
            values = np.asarray(fff.get_radiometric_image(), dtype=float)
    except InputError:
        raise
    except (struct.error, ValueError, IndexError, KeyError, TypeError, AttributeError) as exc:
        raise InputError(f"{name}: corrupt FLIR FFF data ({type(exc).__name__}: {exc})") from None
    values[~np.isfinite(values)] = np.nan  # counts outside the Planck curve's range
    return values


def _raw_counts(data: bytes, record: Any, width: int, height: int, name: str) -> NDArray[Any]:
    start = record.record_offset + 0x20
    end = record.record_offset + record.record_length
    payload = data[start:end]
    if width * height == 0 or end > len(data):
        raise InputError(f"{name}: truncated FLIR raw image ({len(data)} bytes, needs {end})")
    if payload[:8] == PNG_MAGIC:
        import cv2

        raw = cv2.imdecode(np.frombuffer(payload, np.uint8), cv2.IMREAD_UNCHANGED)
        if raw is None or raw.dtype != np.uint16 or raw.shape != (height, width):
            raise InputError(f"{name}: FLIR raw PNG is not a {width} x {height} 16-bit image")
        return raw.byteswap()
    if len(payload) < 2 * width * height:
        raise InputError(f"{name}: truncated FLIR raw image ({len(payload)} bytes of pixels)")
    big = int.from_bytes(data[record.record_offset : record.record_offset + 2], "little") != 2
    raw = np.frombuffer(payload, dtype=">u2" if big else "<u2", count=width * height)
    return raw.reshape(height, width).astype(np.uint16)


def read_markers(path: PathLike, camera: Camera) -> tuple[list[str], Array, Array]:
    """Markers: ``(ids, points (n, 3) m, pixels (n, 2) px)``; pixels must lie in the image."""
    table = read_csv(path)
    table.require("marker", "x", "y", "z", "u", "v")
    ids = table.ids("marker", "marker")
    points = np.column_stack([table.numbers(c, allow_missing=False) for c in ("x", "y", "z")])
    pixels = np.column_stack([table.numbers(c, allow_missing=False) for c in ("u", "v")])
    size = np.array([camera.width, camera.height])
    outside = np.flatnonzero(np.any((pixels < -0.5) | (pixels > size - 0.5), axis=1))
    if outside.size:
        i = int(outside[0])
        raise table.error(
            i,
            f"pixel (u, v) = ({float(pixels[i, 0])!r}, {float(pixels[i, 1])!r}) lies outside the "
            f"{camera.width} x {camera.height} image",
        )
    return ids, points, pixels
