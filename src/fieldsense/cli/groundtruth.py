"""``fieldsense groundtruth``: thermal images of known pose -> ground-truth field (NetCDF).

Two modes (DESIGN sections 8-10)::

    fieldsense groundtruth [CONFIG] --images DIR --poses poses.csv [--camera camera.toml]
        --out truth.nc [--geotiff truth.tif] [--correction correction.toml] [--supersample N]
    fieldsense groundtruth calibrate --markers markers.csv --poses poses.csv [--image NAME]
        [--camera camera.toml] --out correction.toml [--frame camera|world] [--ransac PX]

The first projects every image named in ``poses.csv`` onto the ground and mosaics them on the
``[area]`` grid (:mod:`fieldsense.calibration.groundtruth`); it writes ``truth`` (degC) and
``count``
(pixels, units ``1``). Every image file directly in DIR must have a pose, and every pose an
image. The second solves PnP for the calibration image (its logged pose is its row in
``poses.csv``, chosen with ``--image`` when there are several) and writes the correction that
``--correction`` then applies to every logged pose. File formats: :mod:`fieldsense.io.thermal`.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fieldsense.cli.common import (
    EPILOG,
    add_origin_option,
    add_quiet_option,
    load_config,
    origin_of,
    progress_bar,
)
from fieldsense.errors import InputError

if TYPE_CHECKING:
    from collections.abc import Iterator

    import numpy as np
    from numpy.typing import NDArray

    from fieldsense._typing import Progress
    from fieldsense.calibration.groundtruth import Camera, CameraPose, Correction, Frame, Splat
    from fieldsense.geometry.area import Area
    from fieldsense.geometry.geodesy import GeodeticOrigin
    from fieldsense.io.thermal import PoseTable

MOSAIC_ONLY = ("images", "geotiff", "correction", "supersample", "origin")
CALIBRATE_ONLY = ("markers", "image", "frame", "ransac")


def add_parser(subparsers: Any) -> None:
    """Register ``groundtruth`` (and its ``calibrate`` mode) on the CLI's subparsers."""
    text = "mosaic thermal images of known pose into a ground-truth field (NetCDF, GeoTIFF)"
    p = subparsers.add_parser(
        "groundtruth",
        help=text,
        description=f"{text}; `groundtruth calibrate` finds the camera pose correction by PnP",
        epilog=EPILOG,
        usage=(
            "%(prog)s [CONFIG] --images DIR --poses poses.csv [--camera camera.toml] --out "
            "truth.nc [--geotiff truth.tif] [--correction correction.toml]\n       %(prog)s "
            "calibrate --markers markers.csv --poses poses.csv [--image NAME] "
            "[--camera camera.toml] --out correction.toml"
        ),
    )
    p.add_argument(
        "config", nargs="?", type=Path, default=None, metavar="CONFIG | calibrate",
        help="TOML configuration whose [area] is the grid (default: the built-in defaults); "
        "or the word `calibrate` for the PnP mode",
    )  # fmt: skip
    p.add_argument("--images", metavar="DIR", type=Path, help="folder of temperature images (degC)")
    p.add_argument(
        "--poses", metavar="CSV", type=Path,
        help="poses CSV: image, x, y, z (m, camera centre), qw,qx,qy,qz or roll,pitch,yaw "
        "(rad, camera frame to world), optional frame (SEQ frame index)",
    )  # fmt: skip
    p.add_argument(
        "--camera", metavar="TOML", type=Path,
        help="camera TOML: width, height (px), fx, fy, cx, cy (px) or hfov_deg (deg), "
        "k1, k2, p1, p2, k3 (default: FLIR A320, 320 x 240 px, 25 deg, no distortion)",
    )  # fmt: skip
    p.add_argument(
        "--out", metavar="FILE", type=Path, help="output: truth NetCDF, or correction TOML"
    )
    p.add_argument(
        "--geotiff", metavar="TIF", type=Path, help="also write truth and count as a GeoTIFF"
    )
    p.add_argument(
        "--correction", metavar="TOML", type=Path, help="correction TOML applied to every pose"
    )
    p.add_argument(
        "--supersample", metavar="N", type=int,
        help="sub-pixels per pixel side, 1-8 (default: per image, footprint <= half a cell)",
    )  # fmt: skip
    p.add_argument(
        "--markers",
        metavar="CSV",
        type=Path,
        help="calibrate: marker CSV: marker, x, y, z (m), u, v (px)",
    )
    p.add_argument(
        "--image", metavar="NAME", help="calibrate: the calibration image's name in poses.csv"
    )
    p.add_argument(
        "--frame", choices=["camera", "world"],
        help="calibrate: correction fixed to the camera (true = logged ∘ C, default) or to "
        "the world (true = C ∘ logged)",
    )  # fmt: skip
    p.add_argument(
        "--ransac", type=float, metavar="PX",
        help="calibrate: reject outlier markers by RANSAC with this reprojection threshold (px)",
    )  # fmt: skip
    add_origin_option(p)
    add_quiet_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the mosaic, or the ``calibrate`` mode."""
    if args.config is not None and str(args.config) == "calibrate":
        owner = "the mosaic (`fieldsense groundtruth` without `calibrate`)"
        _options(args, ("markers", "poses", "out"), MOSAIC_ONLY, owner)
        return _calibrate(args)
    _options(args, ("images", "poses", "out"), CALIBRATE_ONLY, "`fieldsense groundtruth calibrate`")
    return _mosaic(args)


def _options(
    args: argparse.Namespace, need: tuple[str, ...], foreign: tuple[str, ...], owner: str
) -> None:
    """Refuse a missing required option, or one that belongs to the other mode."""
    for name in need:
        if getattr(args, name) is None:
            raise InputError(f"--{name} is required")
    for name in foreign:
        if getattr(args, name) is not None:
            raise InputError(f"--{name} is an option of {owner}")


def _mosaic(args: argparse.Namespace) -> int:
    from fieldsense.calibration.groundtruth import MAX_SUPERSAMPLE, mosaic
    from fieldsense.gp.prior import area_from_config
    from fieldsense.io.thermal import read_camera, read_poses

    if args.supersample is not None and not 1 <= args.supersample <= MAX_SUPERSAMPLE:
        raise InputError(f"--supersample: must be 1 to {MAX_SUPERSAMPLE}, got {args.supersample}")
    cfg = load_config(args)
    area = area_from_config(cfg)
    camera = read_camera(args.camera)
    table = read_poses(args.poses)
    poses = list(table.poses)
    if args.correction is not None:
        correction = read_correction(args.correction)
        poses = [correction.apply(p) for p in poses]
        for i, pose in enumerate(poses):
            if pose.position[2] <= 0:
                raise InputError(f"{table.where(i)}: the corrected camera is not above the ground")
    files = _image_files(args, table)
    origin = origin_of(args)  # before the mosaic: fail fast
    with progress_bar(args, "groundtruth: images") as progress:
        result = mosaic(area, _splats(area, camera, args, files, table, poses, progress))
    if result.images_on_grid == 0:
        raise InputError(
            f"{args.poses}: no image sees the area [0, {area.size[0]}] x [0, {area.size[1]}] m"
        )
    _write(args, area, cfg, result.truth, result.count, len(files), origin)
    print(
        f"{result.images} images ({result.images_on_grid} on the grid), camera "
        f"{camera.width} x {camera.height} px; {100 * result.coverage:.1f} % of "
        f"{area.shape[0] * area.shape[1]} cells covered; wrote {args.out}"
        + (f" and {args.geotiff}" if args.geotiff else "")
    )
    return 0


def _image_files(args: argparse.Namespace, table: PoseTable) -> list[Path]:
    """The image file of each pose; refuse missing images and images without a pose."""
    from fieldsense.io.thermal import list_images

    folder = Path(args.images)
    present = list_images(folder)
    files = [folder / name for name in table.images]
    for i, f in enumerate(files):
        if not f.is_file():
            raise InputError(f"{table.where(i)}: image {table.images[i]!r} is not in {folder}")
    skip = {Path(p).resolve() for p in (args.poses, args.camera, args.correction, args.config) if p}
    named = {f.resolve() for f in files}
    for f in present:
        if f.resolve() not in named and f.resolve() not in skip:
            raise InputError(f"{f}: image without a pose in {args.poses}")
    return files


def _splats(
    area: Area,
    camera: Camera,
    args: argparse.Namespace,
    files: list[Path],
    table: PoseTable,
    poses: list[CameraPose],
    progress: Progress | None,
) -> Iterator[Splat]:
    from fieldsense.calibration.groundtruth import splat
    from fieldsense.io.thermal import read_image

    n = len(files)
    for i, (f, pose) in enumerate(zip(files, poses, strict=True)):
        image = read_image(f, table.frames[i])
        if image.shape != (camera.height, camera.width):
            where = args.camera or "the default camera (FLIR A320)"
            raise InputError(
                f"{f}: image is {image.shape[1]} x {image.shape[0]} px, but {where} says "
                f"{camera.width} x {camera.height}"
            )
        yield splat(area, camera, image, pose, args.supersample)
        if progress is not None:
            progress(i + 1, n)


def _write(
    args: argparse.Namespace,
    area: Area,
    cfg: Any,
    truth: Any,
    count: Any,
    n: int,
    origin: GeodeticOrigin | None,
) -> None:
    """NetCDF (and GeoTIFF) together: both are renamed into place only if both succeed."""
    from fieldsense._version import __version__
    from fieldsense.config import render
    from fieldsense.io.geotiff import write_geotiff
    from fieldsense.io.rasters import write_fields
    from fieldsense.io.tables import atomic_path

    if args.geotiff is not None and Path(args.geotiff).resolve() == Path(args.out).resolve():
        raise InputError(f"--geotiff {args.geotiff}: must differ from --out")
    attrs: dict[str, str | float | int] = {
        "title": "fieldsense ground truth from thermal images",
        "fieldsense_version": __version__,
        "config": render(cfg),
        "images": n,
        "poses": str(args.poses),
        "mosaic": "weighted mean of pixel footprints (sub-pixel splatting) per cell",
    }
    fields = {"truth": truth, "count": count}
    with atomic_path(args.out) as nc:
        write_fields(nc, area, fields, attrs=attrs, units={"count": "1"}, origin=origin)
        if args.geotiff is not None:
            write_geotiff(args.geotiff, area, fields, units={"count": "1"}, origin=origin)


def _calibrate(args: argparse.Namespace) -> int:
    from fieldsense.calibration.groundtruth import Correction, solve_pnp
    from fieldsense.io.thermal import read_camera, read_markers, read_poses

    camera = read_camera(args.camera)
    ids, points, pixels = read_markers(args.markers, camera)
    table = read_poses(args.poses)
    row = _calibration_row(table, args.image)
    if args.ransac is not None and not args.ransac > 0:
        raise InputError(f"--ransac: the threshold must be > 0 px, got {args.ransac}")
    try:
        solution = solve_pnp(camera, points, pixels, args.ransac)
    except ValueError as exc:
        raise InputError(f"{args.markers}: {exc}") from None
    frame: Frame = "world" if args.frame == "world" else "camera"
    correction = Correction.from_calibration(solution.pose, table.poses[row], frame)
    rejected = sorted(set(ids) - {ids[i] for i in solution.inliers})
    notes: dict[str, float | str] = {
        "image": table.images[row],
        "markers": len(ids),
        "inliers": len(solution.inliers),
        "reprojection_rms_px": solution.rms_px,
        "rotation_deg": correction.angle_deg,
        "translation_m": float((correction.translation**2).sum() ** 0.5),
    }
    write_correction(args.out, correction, notes)
    p = solution.pose.position
    print(
        f"PnP on {len(ids)} markers ({len(solution.inliers)} inliers"
        + (f"; rejected {', '.join(rejected)}" if rejected else "")
        + f"): camera at ({p[0]:.4f}, {p[1]:.4f}, {p[2]:.4f}) m, reprojection RMS "
        f"{solution.rms_px:.3f} px; correction ({frame} frame) {correction.angle_deg:.3f} deg, "
        f"{notes['translation_m']:.4f} m; wrote {args.out}"
    )
    return 0


def _calibration_row(table: PoseTable, image: str | None) -> int:
    if image is None:
        if len(table) != 1:
            raise InputError(
                f"{table.name}: {len(table)} poses; name the calibration image with --image"
            )
        return 0
    rows = [i for i, name in enumerate(table.images) if name == image]
    if len(rows) != 1:
        found = "no pose" if not rows else f"{len(rows)} poses (one per frame)"
        raise InputError(f"{table.name}: {found} for image {image!r} (--image)")
    return rows[0]


def write_correction(path: Path, correction: Correction, notes: dict[str, float | str]) -> None:
    """Write ``correction.toml``: ``frame``, ``rotation`` (qw, qx, qy, qz), ``translation`` (m).

    ``notes`` go to an informative ``[calibration]`` table that :func:`read_correction` skips.
    Numbers are written with ``repr``, so they read back exactly.
    """
    from fieldsense.calibration.groundtruth import CameraPose
    from fieldsense.io.tables import atomic_write_text

    q = CameraPose(correction.translation, correction.rotation).quaternion()
    rule = "logged ∘ C" if correction.frame == "camera" else "C ∘ logged"
    lines = [
        "# Camera pose correction C from `fieldsense groundtruth calibrate`.",
        f"# true pose = {rule}; a pose maps camera-frame points to world points.",
        f'frame = "{correction.frame}"',
        f"rotation = [{', '.join(repr(float(v)) for v in q)}]  # qw, qx, qy, qz",
        f"translation = [{', '.join(repr(float(v)) for v in correction.translation)}]  # m",
        "",
        "[calibration]  # informative, not read back",
    ]
    for key, value in notes.items():
        text = f'"{value}"' if isinstance(value, str) else repr(float(value))
        lines.append(f"{key} = {text}")
    atomic_write_text(path, "\n".join(lines) + "\n")


def read_correction(path: Path) -> Correction:
    """Read ``correction.toml`` (see :func:`write_correction`); the quaternion is normalised."""
    import numpy as np

    from fieldsense.calibration.groundtruth import Correction
    from fieldsense.geometry.poses import quaternion_to_matrix
    from fieldsense.io.thermal import read_toml

    name = str(path)
    data = read_toml(name)
    unknown = sorted(set(data) - {"frame", "rotation", "translation", "calibration"})
    if unknown:
        raise InputError(f"{name}: unknown key {unknown[0]!r}; known: frame, rotation, translation")
    frame = data.get("frame", "camera")
    if frame not in ("camera", "world"):
        raise InputError(f'{name}: key \'frame\' must be "camera" or "world", got {frame!r}')
    q, t = (_vector(name, data, k, n) for k, n in (("rotation", 4), ("translation", 3)))
    if not np.any(q):
        raise InputError(f"{name}: key 'rotation' is a zero quaternion")
    return Correction(quaternion_to_matrix(q)[0], t, frame)


def _vector(name: str, data: dict[str, Any], key: str, n: int) -> NDArray[np.float64]:
    import math

    import numpy as np

    value = data.get(key)
    items = value if isinstance(value, list) and len(value) == n else [math.nan]
    numbers = all(isinstance(v, int | float) and not isinstance(v, bool) for v in items)
    if not numbers or not all(math.isfinite(v) for v in items):
        raise InputError(f"{name}: key {key!r} must be a list of {n} finite numbers, got {value!r}")
    return np.asarray(items, dtype=float)
