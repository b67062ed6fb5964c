"""Ground truth from a thermal camera (issue 4, items 1-2; DESIGN sections 8-9).

Oracles, each independent of the code under test:

- the forward model of a camera written here from OpenCV's documented pinhole and distortion
  equations (``distort``), checked against ``cv2.projectPoints``; images are *rendered* with
  it by inverting the distortion per pixel with our own Newton iteration (not
  ``cv2.undistortPoints``), shooting each pixel's ray to z = 0 and sampling an analytic floor
  pattern there. The mosaic must recover the pattern's cell averages (Gauss-Legendre);
- plain geometry (a nadir pinhole sees ``h (u - cx) / fx`` metres off its axis, rays above the
  horizon never reach the ground, a splat conserves each pixel's unit weight);
- poses composed by hand for the PnP and correction round trips.

Bad input must exit 2 through ``fieldsense.cli.main`` with one line naming the file and
leave no output behind.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest
import xarray as xr

from fieldsense.calibration.groundtruth import (
    Camera,
    CameraPose,
    Correction,
    mosaic,
    solve_pnp,
    splat,
    supersampling,
)
from fieldsense.cli.main import main
from fieldsense.geometry.area import Area
from fieldsense.geometry.poses import euler_to_matrix
from fieldsense.io.geotiff import read_geotiff, write_geotiff
from fieldsense.io.rasters import read_field

DOWN = np.diag([1.0, -1.0, -1.0])  # camera looking straight down, image top to +y
# A 160 x 120 camera with the A320's 25 deg FOV (half the A320's pixels, to keep tests fast)
# and a barrel distortion of the order of a thermal lens's, made 5x stronger than typical so
# that ignoring it is measurable: up to 2.0 px at the corners.
CAMERA = Camera.from_hfov(160, 120, 25.0, (-0.3, 0.1, 0.002, -0.001, 0.0))
AREA = Area((2.0, 2.0), 0.05, ((0.0, 0.0), (2.0, 2.0)))  # 40 x 40 cells of 5 cm
RNG_SEED = 4  # arbitrary fixed seed for poses, marker layouts and noise


def floor(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The analytic floor pattern (degC): a heater-like bump pattern of 25-45 degC."""
    return np.asarray(35 + 8 * np.sin(np.pi * x + 0.3) * np.cos(np.pi * y / 1.3) + 2 * (x - 1))


# |grad floor| <= sqrt((8 pi + 2)^2 + (8 pi / 1.3)^2): the pattern's Lipschitz constant (degC/m).
LIPSCHITZ = float(np.hypot(8 * np.pi + 2, 8 * np.pi / 1.3))


# --- the independent forward model ----------------------------------------------------------


def distort(cam: Camera, xy: np.ndarray) -> np.ndarray:
    """OpenCV's distortion of normalised coordinates (calib3d docs, k1, k2, p1, p2, k3)."""
    k1, k2, p1, p2, k3 = cam.distortion
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    return np.column_stack(
        [
            x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
            y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y,
        ]
    )


def undistort(cam: Camera, uv: np.ndarray) -> np.ndarray:
    """Normalised coordinates whose distortion lands on pixels ``uv``: Newton, central
    differences, until the residual is below 1e-15 (double precision)."""
    target = np.column_stack([(uv[:, 0] - cam.cx) / cam.fx, (uv[:, 1] - cam.cy) / cam.fy])
    xy, h = target.copy(), 1e-7
    for _ in range(30):
        f = distort(cam, xy) - target
        if np.abs(f).max() < 1e-15:
            break
        dx, dy = np.array([h, 0.0]), np.array([0.0, h])
        jx = (distort(cam, xy + dx) - distort(cam, xy - dx)) / (2 * h)
        jy = (distort(cam, xy + dy) - distort(cam, xy - dy)) / (2 * h)
        xy = xy - np.linalg.solve(np.stack([jx, jy], axis=-1), f[..., None])[..., 0]
    return xy


def project(cam: Camera, pose: CameraPose, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels ``(n, 2)`` and depths ``(n,)`` of world points ``(n, 3)``."""
    c = (points - pose.position) @ pose.rotation
    d = distort(cam, c[:, :2] / c[:, 2:3])
    return np.column_stack([cam.fx * d[:, 0] + cam.cx, cam.fy * d[:, 1] + cam.cy]), c[:, 2]


def pixel_grid(cam: Camera) -> np.ndarray:
    v, u = np.mgrid[0 : cam.height, 0 : cam.width]
    return np.column_stack([u.ravel(), v.ravel()]).astype(float)


def ground_truth_points(cam: Camera, pose: CameraPose) -> tuple[np.ndarray, np.ndarray]:
    """Ground points ``(n, 2)`` of every pixel centre (row-major) and whether each hits."""
    xy = undistort(cam, pixel_grid(cam))
    d = np.column_stack([xy, np.ones(len(xy))]) @ pose.rotation.T
    hit = d[:, 2] < 0
    s = -pose.position[2] / np.where(hit, d[:, 2], -1.0)
    return pose.position[:2] + s[:, None] * d[:, :2], hit


def render(cam: Camera, pose: CameraPose) -> np.ndarray:
    """The image ``(height, width)`` of :func:`floor` seen from ``pose`` (NaN: sky)."""
    g, hit = ground_truth_points(cam, pose)
    return np.where(hit, floor(g[:, 0], g[:, 1]), np.nan).reshape(cam.height, cam.width)


def cell_average(area: Area) -> np.ndarray:
    """Mean of :func:`floor` over each cell, 8 x 8 Gauss-Legendre (exact to ~1e-12 here)."""
    g, w = np.polynomial.legendre.leggauss(8)
    r = area.resolution
    xs = area.x[:, None] + g * r / 2
    ys = area.y[:, None] + g * r / 2
    values = floor(xs[None, None, :, :], ys[:, :, None, None])  # (ny, 8, nx, 8)
    return np.asarray(np.einsum("i,j,yjxi->yx", w, w, values) / 4)


def attitude(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """A camera looking down, tilted by ``roll``, ``pitch`` (rad) and turned by ``yaw``."""
    return np.asarray(euler_to_matrix(roll, pitch, yaw)[0] @ DOWN)


def survey(rng: np.random.Generator, tilt: float = 0.1) -> list[CameraPose]:
    """25 poses on a 0.4 m lattice at 1.6-2.0 m, tilted up to ``tilt`` rad, any yaw."""
    poses = []
    for x in np.arange(0.2, 2.0, 0.4):
        for y in np.arange(0.2, 2.0, 0.4):
            r, p = rng.uniform(-tilt, tilt, 2)
            R = attitude(r, p, rng.uniform(-np.pi, np.pi))
            poses.append(CameraPose(np.array([x, y, 1.8 + rng.uniform(-0.2, 0.2)]), R))
    return poses


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(a.T @ b) - 1) / 2, -1.0, 1.0))))


# --- camera model and projection -------------------------------------------------------------


def test_hfov_spans_the_image_edge_to_edge() -> None:
    cam = Camera.from_hfov()  # FLIR A320 defaults: 320 x 240 px, 25 deg
    assert (cam.width, cam.height, cam.cx, cam.cy) == (320, 240, 159.5, 119.5)
    # The left edge of pixel 0 (u = -0.5) and the right edge of pixel 319 (u = 319.5) see
    # 12.5 deg either side of the axis.
    rays = cam.rays([[-0.5, cam.cy], [319.5, cam.cy]])
    np.testing.assert_allclose(np.degrees(np.arctan(rays[:, 0])), [-12.5, 12.5], atol=1e-12)
    assert cam.fx == cam.fy


def test_forward_model_is_opencvs() -> None:
    rng = np.random.default_rng(RNG_SEED)
    pose = CameraPose(np.array([0.3, -0.2, 1.7]), attitude(0.1, -0.05, 0.7))
    points = np.column_stack([rng.uniform(-0.2, 0.8, 50), rng.uniform(-0.7, 0.3, 50), np.zeros(50)])
    ours, _ = project(CAMERA, pose, points)
    rvec = cv2.Rodrigues(pose.rotation.T)[0]
    tvec = -pose.rotation.T @ pose.position
    dist = np.array(CAMERA.distortion)
    theirs = cv2.projectPoints(points, rvec, tvec, CAMERA.matrix, dist)[0].reshape(-1, 2)
    np.testing.assert_allclose(ours, theirs, atol=1e-9)  # px


@pytest.mark.parametrize("tilt", [(0.0, 0.0, 0.0), (0.25, -0.15, 2.0)], ids=["nadir", "tilted"])
def test_ground_points_invert_the_forward_model(tilt: tuple[float, float, float]) -> None:
    from fieldsense.calibration.groundtruth import ground_points

    pose = CameraPose(np.array([1.0, 1.0, 1.8]), attitude(*tilt))
    want, hit = ground_truth_points(CAMERA, pose)
    got, got_hit = ground_points(CAMERA, pose, pixel_grid(CAMERA))
    np.testing.assert_array_equal(got_hit, hit)
    np.testing.assert_allclose(got[hit], want[hit], atol=1e-9)  # m, double-precision level


def test_straight_down_quaternion_puts_the_image_top_north() -> None:
    from fieldsense.calibration.groundtruth import ground_points

    cam = Camera.from_hfov()
    pose = CameraPose.from_quaternion([2.0, 2.0, 1.8], [0.0, 1.0, 0.0, 0.0])
    np.testing.assert_allclose(pose.rotation, DOWN, atol=1e-15)
    top, right = [cam.cx, 0.0], [cam.width - 1.0, cam.cy]
    xy, _ = ground_points(cam, pose, [top, right])
    # A nadir pinhole sees h * (pixel offset) / f metres off its axis: the top row's centre
    # is cy = 119.5 px above the axis, the last column's 159.5 px right of it.
    np.testing.assert_allclose(xy[0], [2.0, 2.0 + 1.8 * 119.5 / cam.fy], atol=1e-12)
    np.testing.assert_allclose(xy[1], [2.0 + 1.8 * 159.5 / cam.fx, 2.0], atol=1e-12)
    # The same through a mosaic: an image hot in its top half heats the cells north of y = 2.
    image = np.where(np.arange(cam.height)[:, None] < cam.height / 2, 50.0, 20.0)
    m = mosaic(Area(), [splat(Area(), cam, np.broadcast_to(image, (240, 320)), pose)])
    y = np.broadcast_to(Area().y[:, None], m.truth.shape)
    seen = np.isfinite(m.truth)
    assert np.all(m.truth[seen & (y > 2.0)] == 50.0)
    assert np.all(m.truth[seen & (y < 2.0)] == 20.0)


def test_rays_above_the_horizon_are_dropped() -> None:
    from fieldsense.calibration.groundtruth import ground_points

    cam = Camera.from_hfov()
    # Optical axis horizontal toward +y, image down toward -z: rows below the centre row
    # (v > cy = 119.5, i.e. rows 120-239) look down, the others up.
    level = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    # the bottom row meets the floor 1.8 m ahead
    pose = CameraPose(np.array([2.0, 0.0, 0.3]), level)
    xy, hit = ground_points(cam, pose, pixel_grid(cam))
    assert hit.sum() == 120 * 320
    assert np.all(pixel_grid(cam)[hit, 1] > cam.cy)
    assert np.all(np.isnan(xy[~hit]))
    part = splat(Area(), cam, np.full((240, 320), 30.0), pose)
    assert 0 < part.pixels < 120 * 320  # some of the downward rays land past the area
    assert np.all(np.isfinite(part.total))
    assert np.all(np.isfinite(part.weight))


# --- mosaic ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Survey:
    poses: list[CameraPose]
    images: list[np.ndarray]
    clean: np.ndarray  # (ny, nx): cells that every image touching them covers whole


def _clean_cells(poses: list[CameraPose], images: list[np.ndarray]) -> np.ndarray:
    """Cells not cut by any image border: each image touching the cell sees all four corners
    at least one pixel inside its frame (forward model), so the samples tile the cell."""
    ny, nx = AREA.shape
    r = AREA.resolution
    corners = []
    for dx in (0, 1):
        for dy in (0, 1):
            xx, yy = np.meshgrid((np.arange(nx) + dx) * r, (np.arange(ny) + dy) * r)
            corners.append(np.column_stack([xx.ravel(), yy.ravel(), np.zeros(xx.size)]))
    clean = np.ones(ny * nx, dtype=bool)
    for pose, image in zip(poses, images, strict=True):
        touched = splat(AREA, CAMERA, image, pose).weight.ravel() > 0
        inside = np.ones(ny * nx, dtype=bool)
        for c in corners:
            uv, depth = project(CAMERA, pose, c)
            inside &= (depth > 0) & np.all((uv >= 0.5) & (uv <= [158.5, 118.5]), axis=1)
        clean &= ~touched | inside
    return clean.reshape(AREA.shape)


@pytest.fixture(scope="module")
def tilted_survey() -> Survey:
    poses = survey(np.random.default_rng(RNG_SEED))
    images = [render(CAMERA, p) for p in poses]
    return Survey(poses, images, _clean_cells(poses, images))


def test_mosaic_recovers_the_floor_with_distortion_and_tilt(tilted_survey: Survey) -> None:
    s = tilted_survey
    m = mosaic(AREA, (splat(AREA, CAMERA, im, p) for im, p in zip(s.images, s.poses, strict=True)))
    assert m.images == m.images_on_grid == 25
    assert m.coverage >= 0.99  # measured 0.996: tilts open a few gaps between footprints
    seen = m.count > 0
    assert np.all(np.isnan(m.truth[~seen]))
    # Rigorous: at s = 1 every sample is the floor at a point inside its cell, so it is within
    # LIPSCHITZ x half the cell diagonal of the value at the centre.
    xx, yy = np.meshgrid(AREA.x, AREA.y)
    bound = LIPSCHITZ * AREA.resolution / np.sqrt(2)  # 1.18 degC
    assert np.max(np.abs(m.truth - floor(xx, yy))[seen]) <= bound
    # Tight, on cells no image border cuts (samples tile them evenly): measured max 0.018
    # degC, RMS 0.004 degC; ignoring the distortion gives 0.100 degC (next test). Cells that
    # a border cuts see part of the cell only: up to 0.40 degC, within the bound above.
    clean = s.clean & seen
    assert clean.sum() >= 500  # measured 637 of 1600 cells
    err = (m.truth - cell_average(AREA))[clean]
    assert np.max(np.abs(err)) < 0.03
    assert np.sqrt(np.mean(err**2)) < 0.01


def test_ignoring_the_distortion_fails_the_tolerance(tilted_survey: Survey) -> None:
    s = tilted_survey
    pinhole = Camera(CAMERA.width, CAMERA.height, CAMERA.fx, CAMERA.fy, CAMERA.cx, CAMERA.cy)
    m = mosaic(AREA, (splat(AREA, pinhole, im, p) for im, p in zip(s.images, s.poses, strict=True)))
    err = (m.truth - cell_average(AREA))[s.clean & (m.count > 0)]
    assert np.max(np.abs(err)) > 0.05  # measured 0.100 degC: the test above can fail


def test_overlaps_are_averaged_and_counts_add() -> None:
    pose = CameraPose(np.array([1.0, 1.0, 1.8]), DOWN)
    a = splat(AREA, CAMERA, np.full((120, 160), 20.0), pose)
    b = splat(AREA, CAMERA, np.full((120, 160), 40.0), pose)
    m = mosaic(AREA, [a, b])
    seen = m.count > 0
    np.testing.assert_allclose(m.truth[seen], 30.0, rtol=1e-14)  # the mean of 20 and 40
    np.testing.assert_array_equal(m.count, a.weight + b.weight)
    assert m.count.sum() == 2 * 160 * 120  # the whole footprint lies on the grid


def test_nan_pixels_are_skipped() -> None:
    pose = CameraPose(np.array([1.0, 1.0, 1.8]), DOWN)
    image = np.full((120, 160), 25.0)
    image[:, :80] = np.nan  # the left half dead: it sees x < 1 m
    m = mosaic(AREA, [splat(AREA, CAMERA, image, pose)])
    seen = m.count > 0
    assert np.all(m.truth[seen] == 25.0)
    assert np.all(AREA.x[np.flatnonzero(seen.any(axis=0))] > 1.0)
    assert m.count.sum() == 80 * 120


def test_supersampling_leaves_no_holes_under_coarse_pixels() -> None:
    area = Area((2.0, 2.0), 0.05, ((0.0, 0.0), (2.0, 2.0)))
    cam = Camera.from_hfov(20, 15, 25.0)
    pose = CameraPose(np.array([1.0, 1.0, 3.0]), DOWN)
    # A nadir pinhole's pixels are h / fx = 3 tan(12.5 deg) / 10 = 6.65 cm on the ground,
    # larger than the 5 cm cells: 2 x 6.65 / 5 rounds up to 3 sub-pixels per side.
    assert supersampling(area, cam, pose) == 3
    image = np.full((15, 20), 30.0)
    auto, once = splat(area, cam, image, pose), splat(area, cam, image, pose, supersample=1)
    assert auto.supersample == 3
    # Each pixel weighs 1 in all (s^2 samples of 1 / s^2): counts sum to the pixel count.
    assert auto.weight.sum() == pytest.approx(300, rel=1e-12)
    assert once.weight.sum() == 300
    # Cells wholly inside the footprint (1.33 m x 1.0 m around (1, 1), less one cell).
    xx, yy = np.meshgrid(area.x, area.y)
    inner = (np.abs(xx - 1.0) < 1.33 / 2 - 0.05) & (np.abs(yy - 1.0) < 1.0 / 2 - 0.05)
    assert np.all(auto.weight[inner] > 0)
    assert np.any(once.weight[inner] == 0)  # centre binning alone leaves holes


def test_splat_in_blocks_equals_splat_at_once(monkeypatch: pytest.MonkeyPatch) -> None:
    import fieldsense.calibration.groundtruth as gt

    cam = Camera.from_hfov(20, 15, 25.0, (-0.3, 0.1, 0.0, 0.0, 0.0))
    pose = CameraPose(np.array([1.0, 1.0, 3.0]), attitude(0.2, 0.1, 0.5))
    image = np.random.default_rng(RNG_SEED).uniform(20, 40, (15, 20))
    whole = splat(AREA, cam, image, pose)
    monkeypatch.setattr(gt, "BLOCK", 100)  # one image row (20 px x 9 sub-pixels) per block
    rows = splat(AREA, cam, image, pose)
    assert rows.supersample == whole.supersample > 1  # 4: coarse pixels, tilted view
    np.testing.assert_allclose(rows.total, whole.total, rtol=1e-13)
    np.testing.assert_array_equal(rows.weight, whole.weight)
    assert rows.pixels == whole.pixels


# --- PnP and correction ----------------------------------------------------------------------

PNP_CAMERA = Camera.from_hfov(320, 240, 25.0, (-0.2, 0.05, 0.001, -0.0005, 0.0))
PNP_TRUE = CameraPose(np.array([1.1, 0.9, 1.75]), attitude(0.05, -0.08, 0.4))


def markers(rng: np.random.Generator, n: int = 20, depth: float = 0.5) -> np.ndarray:
    """``n`` marker positions (m) seen from :data:`PNP_TRUE` at pixels 20 px or more inside
    the frame, at heights 0 to ``depth`` m (a 3-D calibration frame)."""
    uv = np.column_stack([rng.uniform(20, 300, n), rng.uniform(20, 220, n)])
    xy = undistort(PNP_CAMERA, uv)
    d = np.column_stack([xy, np.ones(n)]) @ PNP_TRUE.rotation.T
    z = rng.uniform(0.0, depth, n)
    return np.asarray(PNP_TRUE.position + d * ((z - PNP_TRUE.position[2]) / d[:, 2])[:, None])


def test_pnp_recovers_the_pose_from_noisy_markers() -> None:
    # 20 markers over a 0.5 m deep frame, 0.2 px pixel noise (a heated marker's centroid on
    # a 320 x 240 sensor). Measured over these 20 seeds: at worst 2.0 mm and 0.085 deg; over
    # 200 seeds 3.7 mm and 0.145 deg. The 25 deg FOV lets small tilts trade against
    # translation: a flat frame (depth 0) gives ten times worse, 0.4 m and 16 markers 0.19 deg.
    for seed in range(20):
        rng = np.random.default_rng(seed)
        points = markers(rng)
        pixels = project(PNP_CAMERA, PNP_TRUE, points)[0] + rng.normal(0.0, 0.2, (20, 2))
        sol = solve_pnp(PNP_CAMERA, points, pixels)
        assert np.linalg.norm(sol.pose.position - PNP_TRUE.position) < 0.01  # m
        assert angle_deg(sol.pose.rotation, PNP_TRUE.rotation) < 0.2  # deg
        assert 0.1 < sol.rms_px < 0.4  # residual of 0.2 px noise in 2-D, 6 dof fitted


def test_pnp_ransac_rejects_a_misidentified_marker() -> None:
    rng = np.random.default_rng(RNG_SEED)
    points = markers(rng)
    pixels = project(PNP_CAMERA, PNP_TRUE, points)[0] + rng.normal(0.0, 0.1, (20, 2))
    pixels[5] += [25.0, -18.0]  # one marker matched to the wrong blob
    plain = solve_pnp(PNP_CAMERA, points, pixels)
    assert np.linalg.norm(plain.pose.position - PNP_TRUE.position) > 0.02  # spoilt
    robust = solve_pnp(PNP_CAMERA, points, pixels, ransac_px=2.0)
    assert 5 not in robust.inliers
    assert len(robust.inliers) == 19
    assert np.linalg.norm(robust.pose.position - PNP_TRUE.position) < 0.01
    assert angle_deg(robust.pose.rotation, PNP_TRUE.rotation) < 0.2


def test_pnp_refuses_degenerate_markers() -> None:
    rng = np.random.default_rng(RNG_SEED)
    points = markers(rng)
    pixels = project(PNP_CAMERA, PNP_TRUE, points)[0]
    with pytest.raises(ValueError, match="at least 4"):
        solve_pnp(PNP_CAMERA, points[:3], pixels[:3])
    line = PNP_TRUE.position + np.outer(np.linspace(1.0, 1.6, 6), PNP_TRUE.rotation[:, 2])
    with pytest.raises(ValueError, match="collinear"):
        solve_pnp(PNP_CAMERA, line, project(PNP_CAMERA, PNP_TRUE, line)[0])


@pytest.mark.parametrize("frame", ["camera", "world"])
def test_correction_round_trip(frame: str) -> None:
    rng = np.random.default_rng(RNG_SEED)
    # A mounting offset: 3 cm, 2 cm, -1 cm and a 2 deg tilt between rigid body and optics.
    offset = CameraPose(np.array([0.03, 0.02, -0.01]), euler_to_matrix(0.02, -0.025, 0.01)[0])
    lift = np.array([0.0, 0.0, 1.0])
    logged = [CameraPose(rng.uniform(0, 2, 3) + lift, attitude(*rng.uniform(-1, 1, 3)))
              for _ in range(5)]  # fmt: skip
    if frame == "camera":  # the offset rides with the camera: true = logged ∘ offset
        true = [p.compose(offset) for p in logged]
    else:  # the motion-capture frame is off: true = offset ∘ logged
        true = [offset.compose(p) for p in logged]
    c = Correction.from_calibration(true[0], logged[0], frame)  # type: ignore[arg-type]
    np.testing.assert_allclose(c.rotation, offset.rotation, atol=1e-12)
    np.testing.assert_allclose(c.translation, offset.position, atol=1e-12)
    for t, lg in zip(true, logged, strict=True):
        fixed = c.apply(lg)
        np.testing.assert_allclose(fixed.position, t.position, atol=1e-12)
        np.testing.assert_allclose(fixed.rotation, t.rotation, atol=1e-12)
    # Back: the inverse correction turns true poses into logged ones.
    inv = Correction(c.transform.inverse().rotation, c.transform.inverse().position, c.frame)
    np.testing.assert_allclose(
        inv.apply(c.apply(logged[3])).position, logged[3].position, atol=1e-12
    )
    assert c.angle_deg == pytest.approx(angle_deg(offset.rotation, np.eye(3)), abs=1e-9)


def test_geotiff_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(RNG_SEED)
    truth = rng.uniform(20, 60, AREA.shape)
    truth[3, 7] = np.nan
    count = rng.integers(0, 500, AREA.shape).astype(float)
    path = tmp_path / "truth.tif"
    write_geotiff(path, AREA, {"truth": truth, "count": count}, units={"count": "1"})
    bands, x, y = read_geotiff(path)
    assert list(bands) == ["truth", "count"]
    np.testing.assert_allclose(x, AREA.x, atol=1e-12)
    np.testing.assert_allclose(y, AREA.y, atol=1e-12)
    # float32 bands: 60 degC keeps 2^-18 ~ 4e-6 degC; integers below 2^24 are exact.
    np.testing.assert_allclose(bands["truth"], truth, atol=1e-5)
    np.testing.assert_array_equal(bands["count"], count)
    import rasterio

    with rasterio.open(path) as src:
        assert src.crs is None
        assert src.tags(1)["units"] == "degC"
        assert src.tags(2)["units"] == "1"
        assert src.xy(0, 0) == pytest.approx((0.025, 1.975))  # row 0 is the north edge


# --- command line ----------------------------------------------------------------------------

CONFIG = """\
[area]
size = [2.0, 2.0]
resolution = 0.05
flight_region = [[0.2, 0.2], [1.8, 1.8]]

[platform]
start = [1.0, 1.0]
"""
CAMERA_TOML = """\
width = 160
height = 120
hfov_deg = 25.0
k1 = -0.3
k2 = 0.1
p1 = 0.002
p2 = -0.001
"""


def run(capsys: pytest.CaptureFixture[str], *argv: object) -> tuple[int, str, str]:
    status = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return status, out, err


def write_poses(path: Path, names: list[str], poses: list[CameraPose]) -> None:
    rows = ["image,x,y,z,qw,qx,qy,qz"]
    for name, p in zip(names, poses, strict=True):
        rows.append(",".join([name, *(repr(float(v)) for v in (*p.position, *p.quaternion()))]))
    path.write_text("\n".join(rows) + "\n", encoding="utf-8")


@pytest.fixture
def inputs(tmp_path: Path, tilted_survey: Survey) -> Path:
    """A config, camera.toml, nine .npy images of the tilted survey and their poses.csv."""
    (tmp_path / "config.toml").write_text(CONFIG, encoding="utf-8")
    (tmp_path / "camera.toml").write_text(CAMERA_TOML, encoding="utf-8")
    images = tmp_path / "images"
    images.mkdir()
    names = [f"img{k:02d}.npy" for k in range(9)]
    for name, image in zip(names, tilted_survey.images[:9], strict=True):
        np.save(images / name, image)
    write_poses(tmp_path / "poses.csv", names, tilted_survey.poses[:9])
    return tmp_path


def mosaic_args(root: Path, *extra: object) -> list[object]:
    return [
        "groundtruth", root / "config.toml", "--images", root / "images",
        "--poses", root / "poses.csv", "--camera", root / "camera.toml",
        "--out", root / "truth.nc", *extra,
    ]  # fmt: skip


def test_cli_writes_truth_and_count(capsys: pytest.CaptureFixture[str], inputs: Path) -> None:
    status, out, err = run(capsys, *mosaic_args(inputs, "--geotiff", inputs / "truth.tif"))
    assert (status, err) == (0, "")
    assert "9 images" in out
    s = [splat(AREA, CAMERA, np.load(inputs / "images" / f"img{k:02d}.npy"), p)
         for k, p in enumerate(tilted_survey_poses(inputs))]  # fmt: skip
    want = mosaic(AREA, s)
    truth, _, _ = read_field(inputs / "truth.nc", "truth", AREA)
    np.testing.assert_array_equal(truth, want.truth)  # NaN where no image looked
    count, _, _ = read_field(inputs / "truth.nc", "count", AREA)
    np.testing.assert_array_equal(count, want.count)
    with xr.open_dataset(inputs / "truth.nc") as ds:
        assert ds["count"].attrs["units"] == "1"
        assert ds["truth"].attrs["units"] == "degC"
    bands, _, _ = read_geotiff(inputs / "truth.tif")
    np.testing.assert_allclose(bands["truth"], want.truth, atol=1e-5)  # float32
    np.testing.assert_array_equal(bands["count"], want.count)


def tilted_survey_poses(root: Path) -> list[CameraPose]:
    from fieldsense.io.thermal import read_poses

    return list(read_poses(root / "poses.csv").poses)


def test_cli_calibrate_then_correct(capsys: pytest.CaptureFixture[str], inputs: Path) -> None:
    rng = np.random.default_rng(RNG_SEED)
    # The rigid body the motion capture tracks is 3 cm, 2 cm, -1 cm and ~2 deg off the optics.
    mount = CameraPose(np.array([0.03, 0.02, -0.01]), euler_to_matrix(0.02, -0.025, 0.01)[0])
    true = tilted_survey_poses(inputs)
    names = [f"img{k:02d}.npy" for k in range(9)]
    write_poses(inputs / "poses.csv", names, [p.compose(mount.inverse()) for p in true])
    # The calibration image: 20 markers seen from PNP_TRUE with 0.1 px noise.
    points = markers(rng)
    pixels = project(PNP_CAMERA, PNP_TRUE, points)[0] + rng.normal(0.0, 0.1, (20, 2))
    rows = ["marker,x,y,z,u,v"] + [
        ",".join([f"m{i}", *(repr(float(v)) for v in (*points[i], *pixels[i]))]) for i in range(20)
    ]
    (inputs / "markers.csv").write_text("\n".join(rows) + "\n", encoding="utf-8")
    write_poses(inputs / "calib.csv", ["calib.npy"], [PNP_TRUE.compose(mount.inverse())])
    (inputs / "a320.toml").write_text("k1 = -0.2\nk2 = 0.05\np1 = 0.001\np2 = -0.0005\n")
    status, out, err = run(
        capsys, "groundtruth", "calibrate", "--markers", inputs / "markers.csv",
        "--poses", inputs / "calib.csv", "--camera", inputs / "a320.toml",
        "--out", inputs / "correction.toml",
    )  # fmt: skip
    assert (status, err) == (0, ""), err
    assert "20 inliers" in out
    status, _, err = run(capsys, *mosaic_args(inputs, "--correction", inputs / "correction.toml"))
    assert (status, err) == (0, ""), err
    fixed = read_field(inputs / "truth.nc", "truth", AREA)[0]
    exact = mosaic(AREA, (splat(AREA, CAMERA, render(CAMERA, p), p) for p in true))
    seen = np.isfinite(fixed) & np.isfinite(exact.truth)
    # PnP leaves a few mm and < 0.1 deg (3 mm on the floor at 1.8 m), so LIPSCHITZ x 3 mm =
    # 0.1 degC bounds the difference (measured 0.026 degC); uncorrected, the 3.7 cm, 2 deg
    # mount offset moves the floor by centimetres (measured 0.58 degC).
    assert np.max(np.abs(fixed - exact.truth)[seen]) < 0.1
    assert run(capsys, *mosaic_args(inputs))[0] == 0
    raw = read_field(inputs / "truth.nc", "truth", AREA)[0]
    assert np.nanmax(np.abs(raw - exact.truth)) > 0.3


def _break(root: Path, what: str) -> str:
    """Break one input; return the file name the error line must mention."""
    images, poses = root / "images", root / "poses.csv"
    if what == "truncated image":
        data = (images / "img03.npy").read_bytes()
        (images / "img03.npy").write_bytes(data[: len(data) // 2])
        return "img03.npy"
    if what == "corrupt tiff":
        (images / "img04.npy").unlink()
        (images / "img04.tif").write_bytes(b"II*\x00" + bytes(range(256)) * 4)
        text = poses.read_text().replace("img04.npy", "img04.tif")
        poses.write_text(text)
        return "img04.tif"
    if what == "image without a pose":
        np.save(images / "extra.npy", np.zeros((120, 160)))
        return "extra.npy"
    if what == "pose of a missing image":
        (images / "img05.npy").unlink()
        return "poses.csv"
    if what == "missing column":
        lines = poses.read_text().splitlines()
        poses.write_text("\n".join(",".join(ln.split(",")[:3] + ln.split(",")[4:]) for ln in lines))
        return "poses.csv"
    if what == "bad camera key":
        (root / "camera.toml").write_text(CAMERA_TOML + "fov = 25.0\n")
        return "camera.toml"
    if what == "partial intrinsics":
        (root / "camera.toml").write_text("width = 160\nheight = 120\nfx = 300.0\n")
        return "camera.toml"
    if what == "wrong image size":
        np.save(images / "img06.npy", np.zeros((120, 161)))
        return "img06.npy"
    if what == "camera under the floor":
        lines = poses.read_text().splitlines()
        cells = lines[2].split(",")
        cells[3] = "-0.5"
        lines[2] = ",".join(cells)
        poses.write_text("\n".join(lines) + "\n")
        return "poses.csv line 3"
    raise AssertionError(what)


BAD = [
    "truncated image", "corrupt tiff", "image without a pose", "pose of a missing image",
    "missing column", "bad camera key", "partial intrinsics", "wrong image size",
    "camera under the floor",
]  # fmt: skip


@pytest.mark.parametrize("what", BAD)
def test_cli_refuses_bad_input(capsys: pytest.CaptureFixture[str], inputs: Path, what: str) -> None:
    name = _break(inputs, what)
    status, out, err = run(capsys, *mosaic_args(inputs, "--geotiff", inputs / "truth.tif"))
    assert (status, out) == (2, "")
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("fieldsense groundtruth: ")
    assert name in lines[0], lines[0]
    assert not (inputs / "truth.nc").exists()
    assert not (inputs / "truth.tif").exists()
    assert [p.name for p in inputs.iterdir() if p.name.startswith(".")] == []  # no temp files


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["groundtruth", "--poses", "p.csv", "--out", "t.nc"], "--images is required"),
        (["groundtruth", "calibrate", "--poses", "p.csv", "--out", "c.toml"], "--markers is"),
        (["groundtruth", "calibrate", "--markers", "m.csv", "--poses", "p.csv", "--out", "c.toml",
          "--images", "."], "--images is an option of the mosaic"),
        (["groundtruth", "--images", ".", "--poses", "p.csv", "--out", "t.nc", "--ransac", "2"],
         "--ransac is an option of `fieldsense groundtruth calibrate`"),
    ],
)  # fmt: skip
def test_cli_refuses_options_of_the_other_mode(
    capsys: pytest.CaptureFixture[str], argv: list[str], needle: str
) -> None:
    status, _, err = run(capsys, *argv)
    assert status == 2
    assert needle in err
    assert len(err.splitlines()) == 1


def test_cli_calibrate_refuses_too_few_markers(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    (tmp_path / "markers.csv").write_text("marker,x,y,z,u,v\na,0,0,0,10,10\nb,1,0,0,20,10\n")
    write_poses(tmp_path / "calib.csv", ["c.npy"], [PNP_TRUE])
    out = tmp_path / "correction.toml"
    status, _, err = run(
        capsys, "groundtruth", "calibrate", "--markers", tmp_path / "markers.csv",
        "--poses", tmp_path / "calib.csv", "--out", out,
    )  # fmt: skip
    assert status == 2
    assert "markers.csv" in err
    assert "at least 4" in err
    assert not out.exists()


def test_help_states_units(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["groundtruth", "--help"])
    assert exc.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    for needle in ["Units: metres, seconds, degC", "x, y, z (m", "(px)", "calibrate"]:
        assert needle in text
