"""Ground truth from a thermal camera: camera model, ground projection, mosaic, PnP correction.

The testbed of DESIGN section 8 (paper Section V): images of known pose are projected onto
the ground plane z = 0 and mosaicked onto the field grid; the camera's true pose comes from
heated markers seen in a calibration image (a PnP problem).

Camera
    A pinhole with OpenCV's distortion ``k1, k2, p1, p2, k3``. The camera frame is OpenCV's:
    x right along the image rows, y down the image, z along the optical axis. Pixel
    ``(u, v) = (column, row)``, the centre of the top-left pixel at ``(0, 0)``, so a pixel
    covers ``[u - 1/2, u + 1/2] x [v - 1/2, v + 1/2]``. From a horizontal field of view (edge to
    edge of the image, before distortion): ``fx = fy = (width / 2) / tan(hfov / 2)`` and the
    principal point at the centre, ``((width - 1) / 2, (height - 1) / 2)``.
Pose
    :class:`CameraPose`: ``x_world = rotation @ x_camera + position``. A camera looking straight
    down with the image's top toward +y is a half turn about x (``qw, qx, qy, qz = 0, 1, 0, 0``):
    image right is east, image top is north, as on a map.
Projection
    Pixel centres are undistorted by OpenCV, iterated to convergence (``undistortPointsIter``
    in OpenCV 4.8+, ``undistortPoints`` with criteria in OpenCV 5), the
    rays ``(x', y', 1)`` rotated into the world and intersected with z = 0; rays that do not
    point down never meet the ground and are dropped.
Mosaic (decision)
    Each image is *splatted*: every pixel is split into ``s x s`` sub-pixels, ``s`` chosen per
    image so that a sub-pixel's ground footprint is at most half a cell (``s <= 8``); each
    sub-pixel centre is projected and the pixel's temperature lands in that cell with weight
    ``1 / s^2``. A cell's ``truth`` is the weighted mean over all images (overlaps are averaged,
    each pixel weighing by the share of its footprint in the cell) and ``count`` the sum of the
    weights: how many pixels' footprints fell in the cell. This is a drizzle with pixel
    fraction 1 (Fruchter & Hook, PASP 114, 2002) approximated by sub-sampling: unlike binning
    pixel centres it leaves no holes when a pixel's footprint is larger than a cell, and unlike
    interpolation it never invents values. With the paper's setting (A320 at 1.8 m: 2.5 mm
    pixels, 5 cm cells) ``s = 1`` and some 400 pixels of each image fall in a cell. Pixels that
    are NaN (dead, or outside a FLIR file's calibration) are skipped; cells with no sample are
    NaN.
Correction (decision)
    ``Correction(rotation, translation, frame)``, a rigid transform ``C``. With
    ``frame = "camera"`` (the default) ``true = logged ∘ C``: ``C`` is fixed to the camera, the
    offset between the tracked rigid body and the optical frame, and it moves with the camera.
    With ``frame = "world"`` ``true = C ∘ logged``: an error of the motion-capture frame itself.
    One calibration image determines either exactly; they differ for images taken at other
    attitudes, and a marker set on the camera (paper Fig. 5a) calls for ``"camera"``.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fieldsense._typing import Array
from fieldsense.geometry.area import Area

Frame = Literal["camera", "world"]

A320 = (320, 240, 25.0)
"""FLIR A320 defaults: width, height (px) and horizontal field of view (deg)."""
MAX_SUPERSAMPLE = 8
"""Largest number of sub-pixels per pixel side when splatting (64 samples per pixel)."""
UNDISTORT_CRITERIA = (3, 100, 1e-12)  # cv2 COUNT + EPS: up to 100 iterations, 1e-12 px

BLOCK = 1 << 20
"""Sub-pixels projected at a time when splatting (about 100 MB of work arrays)."""
MIN_MARKERS = 4
"""Fewest correspondences PnP accepts (4: a unique pose, planar or not)."""
MIN_MARKERS_RANSAC = 6
"""Fewest correspondences for RANSAC (EPnP's minimal set of 5, plus one to vote)."""


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics (px) with OpenCV distortion ``(k1, k2, p1, p2, k3)``."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if self.width < 1 or self.height < 1 or not (self.fx > 0 and self.fy > 0):
            raise ValueError(f"camera needs positive size and focal lengths, got {self}")
        if len(self.distortion) != 5:
            raise ValueError(f"distortion is (k1, k2, p1, p2, k3), got {self.distortion}")

    @property
    def shape(self) -> tuple[int, int]:
        """Image shape ``(height, width)`` (rows, columns)."""
        return (self.height, self.width)

    @classmethod
    def from_hfov(
        cls,
        width: int = A320[0],
        height: int = A320[1],
        hfov_deg: float = A320[2],
        distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0),
    ) -> Camera:
        """Square pixels, principal point at the centre, ``hfov_deg`` across the width.

        Examples
        --------
        >>> cam = Camera.from_hfov()   # the FLIR A320
        >>> round(cam.fx, 2), cam.cx, cam.cy
        (721.71, 159.5, 119.5)
        """
        f = (width / 2) / np.tan(np.radians(hfov_deg) / 2)
        return cls(width, height, float(f), float(f), (width - 1) / 2, (height - 1) / 2, distortion)

    @property
    def matrix(self) -> Array:
        """The ``(3, 3)`` intrinsic matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def rays(self, uv: ArrayLike) -> Array:
        """Camera-frame rays ``(n, 3)`` ``(x', y', 1)`` of pixel positions ``(n, 2)`` (px)."""
        import cv2

        points = np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2)
        if not points.size:
            return np.zeros((0, 3))
        dist = np.asarray(self.distortion, dtype=np.float64)
        xy = _undistort(cv2, points, self.matrix, dist).reshape(-1, 2)
        return np.column_stack([xy, np.ones(len(xy))])

    def pixel_centres(
        self, supersample: int = 1, rows: range | None = None
    ) -> tuple[Array, NDArray[np.intp]]:
        """Sub-pixel centres ``(n, 2)`` (px) and the flat pixel index (row-major) of each.

        Each pixel is split into ``supersample`` x ``supersample`` equal parts; ``rows``
        limits the result to those image rows (default: all), in row-major order.
        """
        s = int(supersample)
        rows = range(self.height) if rows is None else rows
        offsets = (np.arange(s) + 0.5) / s - 0.5
        u = (np.arange(self.width)[:, None] + offsets).ravel()
        v = (np.asarray(rows)[:, None] + offsets).ravel()
        uu, vv = np.meshgrid(u, v)
        col = np.repeat(np.arange(self.width), s)
        row = np.repeat(np.asarray(rows), s)
        index = (row[:, None] * self.width + col[None, :]).ravel()
        return np.column_stack([uu.ravel(), vv.ravel()]), index


@dataclass(frozen=True)
class CameraPose:
    """A camera pose: ``x_world = rotation @ x_camera + position`` (m; rotation ``(3, 3)``)."""

    position: Array
    rotation: Array

    def __post_init__(self) -> None:
        p = np.asarray(self.position, dtype=float).reshape(3)
        r = np.asarray(self.rotation, dtype=float).reshape(3, 3)
        object.__setattr__(self, "position", p)
        object.__setattr__(self, "rotation", r)

    @classmethod
    def from_quaternion(cls, position: ArrayLike, q: ArrayLike) -> CameraPose:
        """From ``qw, qx, qy, qz`` (normalised here)."""
        from fieldsense.geometry.poses import quaternion_to_matrix

        return cls(np.asarray(position, dtype=float), quaternion_to_matrix(q)[0])

    def quaternion(self) -> Array:
        """``qw, qx, qy, qz`` with ``qw >= 0``."""
        from scipy.spatial.transform import Rotation

        q = Rotation.from_matrix(self.rotation).as_quat(scalar_first=True)
        return np.asarray(-q if q[0] < 0 else q, dtype=float)

    def compose(self, other: CameraPose) -> CameraPose:
        """``self ∘ other``: apply ``other`` first, then ``self``."""
        return CameraPose(
            self.rotation @ other.position + self.position, self.rotation @ other.rotation
        )

    def inverse(self) -> CameraPose:
        """The inverse rigid transform."""
        rt = self.rotation.T
        return CameraPose(-rt @ self.position, rt)


def ground_points(
    camera: Camera, pose: CameraPose, uv: ArrayLike
) -> tuple[Array, NDArray[np.bool_]]:
    """Where pixel positions ``(n, 2)`` (px) see the ground: ``(xy (n, 2) m, hit (n,))``.

    Rows whose ray does not point down (``hit`` False) hold NaN.
    """
    d = camera.rays(uv) @ pose.rotation.T
    hit = d[:, 2] < 0
    scale = np.where(hit, -pose.position[2] / np.where(hit, d[:, 2], -1.0), np.nan)
    xy = pose.position[:2] + scale[:, None] * d[:, :2]
    return xy, hit


@dataclass(frozen=True)
class Splat:
    """One image on the grid: weighted sums ``total`` (degC px) and ``weight`` (px), ``(ny, nx)``.

    ``supersample`` is the sub-pixels per pixel side used; ``pixels`` the image's pixels whose
    footprint touched the grid.
    """

    total: Array
    weight: Array
    supersample: int
    pixels: int


@dataclass(frozen=True)
class Mosaic:
    """The mosaic: ``truth`` (degC, NaN without data) and ``count`` (px), both ``(ny, nx)``."""

    truth: Array
    count: Array
    images: int
    images_on_grid: int

    @property
    def coverage(self) -> float:
        """Fraction of the grid's cells with data."""
        return float(np.mean(self.count > 0))


def _cells(area: Area, xy: Array) -> tuple[NDArray[np.intp], NDArray[np.bool_]]:
    """Flat cell index (row-major ``(y, x)``) of ground points, and whether each is on the grid."""
    ny, nx = area.shape
    with np.errstate(invalid="ignore"):
        ix = np.floor(xy[:, 0] / area.resolution)
        iy = np.floor(xy[:, 1] / area.resolution)
        ok = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
    flat = np.where(ok, iy * nx + ix, 0).astype(np.intp)
    return flat, ok


def supersampling(area: Area, camera: Camera, pose: CameraPose) -> int:
    """Sub-pixels per side so that each one's ground footprint is at most half a cell.

    The footprint is the largest distance between neighbouring pixel centres' ground points,
    over the pixels that land on the grid; ``1 <= s <=`` :data:`MAX_SUPERSAMPLE`.
    """
    return _supersampling(area, camera, ground_points(camera, pose, camera.pixel_centres()[0])[0])


def _supersampling(area: Area, camera: Camera, xy: Array) -> int:
    g = xy.reshape(camera.height, camera.width, 2)
    du = np.linalg.norm(np.diff(g, axis=1), axis=2)[:-1, :]
    dv = np.linalg.norm(np.diff(g, axis=0), axis=2)[:, :-1]
    _, on = _cells(area, g[:-1, :-1].reshape(-1, 2))
    step = np.fmax(du, dv).ravel()[on]
    step = step[np.isfinite(step)]
    if not step.size:
        return 1
    s = int(np.ceil(2 * float(np.max(step)) / area.resolution))
    return min(max(s, 1), MAX_SUPERSAMPLE)


def splat(
    area: Area, camera: Camera, image: ArrayLike, pose: CameraPose, supersample: int | None = None
) -> Splat:
    """Splat one image ``(height, width)`` (degC, row 0 at the top) onto the grid.

    ``supersample`` defaults to :func:`supersampling`; see the module docstring. Sub-pixels
    are projected in blocks of about :data:`BLOCK` points, so memory stays bounded.
    """
    values = np.asarray(image, dtype=float)
    if values.shape != (camera.height, camera.width):
        raise ValueError(f"image of shape {values.shape}; the camera has {camera.shape}")
    if not pose.position[2] > 0:
        raise ValueError(f"the camera must be above the ground, got z = {pose.position[2]} m")
    uv, pixel = camera.pixel_centres()
    xy, hit = ground_points(camera, pose, uv)
    s = _supersampling(area, camera, xy) if supersample is None else int(supersample)
    n = area.shape[0] * area.shape[1]
    weight, total = np.zeros(n), np.zeros(n)
    seen = np.zeros(camera.width * camera.height, dtype=bool)
    step = max(1, BLOCK // (camera.width * s * s))
    for start in range(0, camera.height, step):
        if s > 1:
            uv, pixel = camera.pixel_centres(s, range(start, min(start + step, camera.height)))
            xy, hit = ground_points(camera, pose, uv)
        flat, on = _cells(area, xy)
        sample = values.ravel()[pixel]
        keep = hit & on & np.isfinite(sample)
        weight += np.bincount(flat[keep], minlength=n)
        total += np.bincount(flat[keep], weights=sample[keep], minlength=n)
        seen[pixel[keep]] = True
        if s == 1:
            break
    w = 1.0 / (s * s)
    return Splat(
        (total * w).reshape(area.shape), (weight * w).reshape(area.shape), s, int(seen.sum())
    )


def mosaic(area: Area, splats: Iterable[Splat]) -> Mosaic:
    """Combine splats: the weighted mean of every sample in each cell (module docstring)."""
    total = np.zeros(area.shape)
    weight = np.zeros(area.shape)
    images = on_grid = 0
    for part in splats:
        total += part.total
        weight += part.weight
        images += 1
        on_grid += part.pixels > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        truth = np.where(weight > 0, total / weight, np.nan)
    return Mosaic(truth, weight, images, on_grid)


@dataclass(frozen=True)
class PnPSolution:
    """The camera pose PnP found, its RMS reprojection error (px) and the inlier indices."""

    pose: CameraPose
    rms_px: float
    inliers: NDArray[np.intp]


def solve_pnp(
    camera: Camera, points: ArrayLike, pixels: ArrayLike, ransac_px: float | None = None
) -> PnPSolution:
    """The camera pose in the markers' frame from 3-D points ``(n, 3)`` (m) and pixels ``(n, 2)``.

    OpenCV's SQPnP (a global solver) then Levenberg-Marquardt refinement
    (``cv2.solvePnPRefineLM``) on all points; with ``ransac_px``, ``cv2.solvePnPRansac`` with
    that inlier threshold (px) first, refinement on its inliers.

    Raises
    ------
    ValueError
        Too few points, collinear points, no solution, or markers behind the camera.
    """
    import cv2

    obj = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    img = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    need = MIN_MARKERS if ransac_px is None else MIN_MARKERS_RANSAC
    if len(obj) < need or len(img) != len(obj):
        raise ValueError(f"PnP needs at least {need} marker correspondences, got {len(obj)}")
    sv = np.linalg.svd(obj - obj.mean(axis=0), compute_uv=False)
    if sv[1] <= 1e-9 * max(sv[0], 1e-300):
        raise ValueError("the markers are collinear: their pose about that line is undetermined")
    K, dist = camera.matrix, np.asarray(camera.distortion, dtype=np.float64)
    inliers = np.arange(len(obj))
    if ransac_px is None:
        ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_SQPNP)
    else:
        ok, rvec, tvec, found = cv2.solvePnPRansac(
            obj,
            img,
            K,
            dist,
            reprojectionError=float(ransac_px),
            confidence=0.999,
            iterationsCount=1000,
        )
        if ok and found is not None and len(found) >= MIN_MARKERS:
            inliers = np.sort(np.asarray(found, dtype=np.intp).ravel())
        else:
            ok = False
    if not ok:
        raise ValueError("OpenCV found no camera pose for these correspondences")
    rvec, tvec = cv2.solvePnPRefineLM(obj[inliers], img[inliers], K, dist, rvec, tvec)
    R = cv2.Rodrigues(rvec)[0]
    depth = (obj[inliers] @ R.T + tvec.ravel())[:, 2]
    if np.any(depth <= 0):
        raise ValueError("the solution puts markers behind the camera")
    proj = cv2.projectPoints(obj[inliers], rvec, tvec, K, dist)[0].reshape(-1, 2)
    rms = float(np.sqrt(np.mean(np.sum((proj - img[inliers]) ** 2, axis=1))))
    rt = np.asarray(R.T, dtype=float)
    return PnPSolution(CameraPose(-rt @ np.ravel(tvec), rt), rms, inliers)


@dataclass(frozen=True)
class Correction:
    """A rigid correction ``C`` of logged camera poses (module docstring: ``frame``)."""

    rotation: Array
    translation: Array
    frame: Frame = "camera"

    @property
    def transform(self) -> CameraPose:
        """``C`` as a rigid transform."""
        return CameraPose(self.translation, self.rotation)

    @classmethod
    def from_calibration(
        cls, true: CameraPose, logged: CameraPose, frame: Frame = "camera"
    ) -> Correction:
        """The ``C`` that turns ``logged`` into ``true`` exactly."""
        if frame == "camera":
            c = logged.inverse().compose(true)
        elif frame == "world":
            c = true.compose(logged.inverse())
        else:
            raise ValueError(f"frame must be 'camera' or 'world', got {frame!r}")
        return cls(c.rotation, c.position, frame)

    def apply(self, logged: CameraPose) -> CameraPose:
        """The corrected (true) pose of a logged pose."""
        if self.frame == "camera":
            return logged.compose(self.transform)
        return self.transform.compose(logged)

    @property
    def angle_deg(self) -> float:
        """The rotation's angle (deg)."""
        c = (np.trace(self.rotation) - 1) / 2
        return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def _undistort(cv2: Any, points: Array, matrix: Array, dist: Array) -> Array:
    """``undistortPoints`` iterated to :data:`UNDISTORT_CRITERIA`, in OpenCV 4.x and 5.x.

    OpenCV 4 iterates in ``undistortPointsIter`` (its ``undistortPoints`` stops after five
    iterations and takes no criteria); OpenCV 5 removed it and gave ``undistortPoints`` the
    ``criteria`` argument. Both give normalised coordinates (no ``R``, no ``P``).
    """
    iterate = getattr(cv2, "undistortPointsIter", None)
    if iterate is not None:
        out = iterate(points, matrix, dist, None, None, UNDISTORT_CRITERIA)
    else:
        out = cv2.undistortPoints(points, matrix, dist, criteria=UNDISTORT_CRITERIA)
    return np.asarray(out, dtype=np.float64)
