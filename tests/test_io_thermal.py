"""Thermal-camera files (DESIGN section 9): camera.toml, poses.csv, images, markers, FLIR.

FLIR files here are *constructed* by :func:`make_fff` following the FFF layout that ExifTool's
FLIR.pm documents and flirpy's ``flirpy.io.fff.Fff`` reads (64-byte header, 32-byte record
directory, raw-data record 0x01 with a 32-byte header, camera-information record 0x20 holding
emissivity, distances, temperatures and the Planck constants R1, R2, B, F, O at flirpy's
offsets); SEQ files are such frames back to back, radiometric JPEGs carry the FFF bytes in
``FLIR\\0`` APP1 segments. None is a file from a real camera. The oracle for temperatures is
the Planck relation FLIR cameras use (ExifTool forum thread 4898; Thermimage's raw2temp),
written here independently of flirpy:

    T = B / ln(R1 / (R2 (raw_obj + O)) + F) - 273.15,
    raw_obj = (raw - (1 - E) raw_refl) / E,  raw_refl = R1 / (R2 (exp(B / T_refl) - F)) - O,

with the atmosphere and window made transparent (object distance 0, window transmission 1).
"""

from __future__ import annotations

import struct
from pathlib import Path

import cv2
import numpy as np
import pytest
import tifffile

from fieldsense.calibration.groundtruth import Camera, CameraPose, Correction, mosaic, splat
from fieldsense.cli.groundtruth import read_correction, write_correction
from fieldsense.cli.main import main
from fieldsense.errors import InputError
from fieldsense.geometry.area import Area
from fieldsense.io.rasters import read_field
from fieldsense.io.thermal import read_camera, read_image, read_markers, read_poses

HEADER = struct.Struct("<4s16sIIIIH7HIII")  # FFF file header, 64 bytes (ExifTool FLIR.pm)
RECORD = struct.Struct("<HHIIIIIII")  # FFF record directory entry, 32 bytes
# Planck constants of the order ExifTool prints for FLIR cameras; stored as float32.
PLANCK = {"R1": 21106.77, "R2": 0.012545258, "B": 1501.0, "F": 1.0, "O": -7340}
DOWN = np.diag([1.0, -1.0, -1.0])


def counts(shape: tuple[int, int], lo: int = 16000, hi: int = 24000) -> np.ndarray:
    """Raw counts rising along rows then columns (so flips and transposes show)."""
    n = shape[0] * shape[1]
    return (lo + (hi - lo) * np.arange(n) / (n - 1)).astype(np.uint16).reshape(shape)


def camera_info(w: int, h: int, emissivity: float, reflected_k: float) -> bytes:
    b = bytearray(0x480)  # flirpy reads offsets up to 0x466
    struct.pack_into("<HHH", b, 0, 2, w, h)  # byte-order mark 2, then width, height
    # emissivity, object distance (m), reflected, atmospheric, window temperature (K),
    # window transmission
    struct.pack_into("<ffffff", b, 0x20, emissivity, 0.0, reflected_k, 293.15, 293.15, 1.0)
    struct.pack_into("<f", b, 0x3C, 0.5)  # relative humidity
    struct.pack_into("<fff", b, 0x58, PLANCK["R1"], PLANCK["B"], PLANCK["F"])
    struct.pack_into("<fffff", b, 0x70, 0.006569, 0.01262, -0.002276, -0.00667, 1.9)
    struct.pack_into("<if", b, 0x308, PLANCK["O"], PLANCK["R2"])
    return bytes(b)


def make_fff(
    raw: np.ndarray,
    emissivity: float = 1.0,
    reflected_k: float = 293.15,
    png: bool = False,
    camera_record: bool = True,
) -> bytes:
    """An FFF image of ``raw`` counts (row 0 at the top); see the module docstring."""
    h, w = raw.shape
    if png:  # FLIR's PNG raw data holds byte-swapped 16-bit samples (ExifTool FLIR.pm)
        pixels = cv2.imencode(".png", raw.astype(np.uint16).byteswap())[1].tobytes()
    else:
        pixels = raw.astype("<u2").tobytes()
    raw_record = struct.pack("<HHH", 2, w, h) + bytes(0x20 - 6) + pixels
    records = [(1, 3 if png else 2, raw_record)]  # camera information first, pixels last
    if camera_record:
        records.insert(0, (0x20, 1, camera_info(w, h, emissivity, reflected_k)))
    offset = HEADER.size + RECORD.size * len(records)
    directory, body = b"", b""
    for kind, subtype, data in records:
        directory += RECORD.pack(kind, subtype, 100, 1, offset + len(body), len(data), 0, 0, 0)
        body += data
    head = HEADER.pack(
        b"FFF\x00", b"fieldsense test".ljust(16, b"\x00"), 100, HEADER.size, len(records),
        2, 0, *(0,) * 7, 0, 0, 0,
    )  # fmt: skip
    return head + directory + body


def make_jpeg(fff: bytes, chunk: int = 16000) -> bytes:
    """A JPEG (8-bit preview by OpenCV) with ``fff`` in ``FLIR\\0`` APP1 segments: magic,
    a 0x01 byte, the segment index and the last index, then up to ``chunk`` bytes."""
    preview = cv2.imencode(".jpg", np.zeros((8, 8), np.uint8))[1].tobytes()
    parts = [fff[i : i + chunk] for i in range(0, len(fff), chunk)]
    segments = b""
    for k, part in enumerate(parts):
        body = b"FLIR\x00\x01" + bytes([k, len(parts) - 1]) + part
        segments += b"\xff\xe1" + (len(body) + 2).to_bytes(2, "big") + body
    return preview[:2] + segments + preview[2:]


def planck(raw: np.ndarray, emissivity: float = 1.0, reflected_k: float = 293.15) -> np.ndarray:
    """The oracle of the module docstring, with the float32 constants the file holds."""
    r1, r2, b, f = (float(np.float32(PLANCK[k])) for k in ("R1", "R2", "B", "F"))
    o = PLANCK["O"]
    e, t_refl = float(np.float32(emissivity)), float(np.float32(reflected_k))
    raw_refl = r1 / (r2 * (np.exp(b / t_refl) - f)) - o
    raw_obj = (raw.astype(float) - (1 - e) * raw_refl) / e
    return np.asarray(b / np.log(r1 / (r2 * (raw_obj + o)) + f) - 273.15)


# --- camera.toml -----------------------------------------------------------------------------


def write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def test_camera_defaults_are_the_a320(tmp_path: Path) -> None:
    a320 = Camera.from_hfov(320, 240, 25.0)
    assert read_camera(None) == a320
    assert read_camera(write(tmp_path / "c.toml", "")) == a320
    got = read_camera(write(tmp_path / "c.toml", "hfov_deg = 30.0\nk1 = -0.1\nk3 = 0.01\n"))
    assert got == Camera.from_hfov(320, 240, 30.0, (-0.1, 0.0, 0.0, 0.0, 0.01))


def test_camera_pinhole_keys(tmp_path: Path) -> None:
    text = "width = 640\nheight = 480\nfx = 1400.5\nfy = 1401\ncx = 320.2\ncy = 241\np1 = 1e-3\n"
    cam = read_camera(write(tmp_path / "c.toml", text))
    assert cam == Camera(640, 480, 1400.5, 1401.0, 320.2, 241.0, (0.0, 0.0, 1e-3, 0.0, 0.0))


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("fov = 25.0\n", "unknown key 'fov'"),
        ("fx = 700.0\nfy = 700.0\n", "without cx, cy"),
        ("fx = 7.0\nfy = 7.0\ncx = 1.0\ncy = 1.0\nhfov_deg = 25.0\n", "not both"),
        ("width = 320.5\n", "'width' must be a positive integer"),
        ("height = 0\n", "'height' must be a positive integer"),
        ("hfov_deg = 180.0\n", "'hfov_deg' must be in (0, 180)"),
        ("k1 = 'strong'\n", "'k1' must be a finite number"),
        ("fx = -1.0\nfy = 1.0\ncx = 1.0\ncy = 1.0\n", "'fx' must be > 0"),
        ("width = \n", "not valid TOML"),
    ],
)
def test_camera_refusals_name_the_file_and_key(tmp_path: Path, text: str, needle: str) -> None:
    path = write(tmp_path / "camera.toml", text)
    with pytest.raises(InputError, match=r"camera\.toml") as exc:
        read_camera(path)
    assert needle in str(exc.value)


# --- poses.csv -------------------------------------------------------------------------------


def test_three_attitude_forms_of_straight_down_agree(tmp_path: Path) -> None:
    q = write(tmp_path / "q.csv", "image,x,y,z,qw,qx,qy,qz\na.npy,1,2,1.8,0,1,0,0\n")
    e = write(tmp_path / "e.csv", f"image,x,y,z,roll,pitch,yaw\na.npy,1,2,1.8,{np.pi!r},0,0\n")
    n = write(tmp_path / "n.csv", "image,x,y,z\na.npy,1,2,1.8\n")
    for path in (q, e, n):
        table = read_poses(path)
        assert table.images == ("a.npy",)
        assert table.frames == (None,)
        np.testing.assert_allclose(table.poses[0].rotation, DOWN, atol=1e-15)
        np.testing.assert_array_equal(table.poses[0].position, [1.0, 2.0, 1.8])


def test_frames_of_a_sequence(tmp_path: Path) -> None:
    text = "image,x,y,z,frame\nf.seq,1,1,2,0\nf.seq,1.5,1,2,2\ng.npy,1,1,2,\n"
    assert read_poses(write(tmp_path / "p.csv", text)).frames == (0, 2, None)


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("image,x,y\na.npy,1,2\n", "missing required column 'z'"),
        ("image,x,y,z,qw,qx\na.npy,1,2,3,1,0\n", "qw, qx without qy, qz"),
        ("image,x,y,z\na.npy,1,2,0\n", "line 2: camera height z = 0.0 m"),
        ("image,x,y,z\na.npy,1,2,1\na.npy,1,2,1\n", "line 3: image 'a.npy' already has a pose"),
        ("image,x,y,z\n,1,2,1\n", "line 2: column 'image' is empty"),
        ("image,x,y,z\n/abs/a.npy,1,2,1\n", "must be relative"),
        ("image,x,y,z,frame\na.seq,1,2,1,-1\n", "column 'frame' must be a frame index"),
        ("image,x,y,z,qw,qx,qy,qz\na.npy,1,2,1,0,0,0,0\n", "quaternion qw, qx, qy, qz is zero"),
        ("image,x,y,z,roll,pitch,yaw\na.npy,1,2,1,180,0,0\n", "radians"),
        ("image,x,y,z\na.npy,1,two,1\n", "line 2: column 'y' is not a number"),
    ],
)
def test_pose_refusals(tmp_path: Path, text: str, needle: str) -> None:
    with pytest.raises(InputError, match=r"poses\.csv") as exc:
        read_poses(write(tmp_path / "poses.csv", text))
    assert needle in str(exc.value)


# --- temperature arrays ----------------------------------------------------------------------


def test_arrays_round_trip_exactly(tmp_path: Path) -> None:
    a = np.random.default_rng(3).uniform(20, 60, (5, 7))  # arbitrary temperatures (degC)
    a[1, 2] = np.nan  # a dead pixel stays NaN
    np.save(tmp_path / "a.npy", a)
    tifffile.imwrite(tmp_path / "a.tif", a.astype(np.float32))
    np.savetxt(tmp_path / "a.csv", a, delimiter=",", fmt="%.17g")  # exact in text
    np.testing.assert_array_equal(read_image(tmp_path / "a.npy"), a)
    np.testing.assert_array_equal(read_image(tmp_path / "a.tif"), a.astype(np.float32))
    np.testing.assert_array_equal(read_image(tmp_path / "a.csv"), a)


@pytest.mark.parametrize(
    ("name", "data", "needle"),
    [
        ("rgb.npy", np.zeros((4, 5, 3)), "not a 2-D temperature array"),
        ("inf.npy", np.array([[20.0, np.inf]]), "infinite"),
        ("dead.npy", np.full((2, 2), np.nan), "no finite temperature"),
        ("raw.npy", np.full((2, 2), 18000.0), "must hold temperatures in degC"),
        ("cold.npy", np.full((2, 2), -300.0), "must hold temperatures in degC"),
        ("text.npy", np.array([["a", "b"]]), "not temperatures"),
    ],
)
def test_array_refusals(tmp_path: Path, name: str, data: np.ndarray, needle: str) -> None:
    np.save(tmp_path / name, data)
    with pytest.raises(InputError, match=name) as exc:
        read_image(tmp_path / name)
    assert needle in str(exc.value)


def test_unreadable_files_are_refused(tmp_path: Path) -> None:
    write(tmp_path / "a.csv", "20.5,21\n22,warm\n")
    write(tmp_path / "a.png", "")
    np.save(tmp_path / "b.npy", np.zeros((3, 3)))
    for path, needle in [
        (tmp_path / "a.csv", "not a readable CSV image"),
        (tmp_path / "a.png", "unknown image type '.png'"),
        (tmp_path / "none.npy", "no such image file"),
    ]:
        with pytest.raises(InputError, match=path.name) as exc:
            read_image(path)
        assert needle in str(exc.value)
    with pytest.raises(InputError, match=r"only meaningful for a \.seq"):
        read_image(tmp_path / "b.npy", frame=1)


# --- FLIR files through flirpy ---------------------------------------------------------------


def test_fff_temperatures_follow_the_planck_curve(tmp_path: Path) -> None:
    raw = counts((6, 8))
    (tmp_path / "a.fff").write_bytes(make_fff(raw))
    got = read_image(tmp_path / "a.fff")
    # flirpy computes in float64 from the same float32 constants: rounding only.
    np.testing.assert_allclose(got, planck(raw), atol=1e-9)
    assert 11 < got.min() < got.max() < 52  # counts 16000-24000: 11.4 to 51.4 degC
    assert np.all(np.diff(got.ravel()) > 0)  # row 0 at the top, rows left to right


def test_fff_emissivity_and_reflected_temperature(tmp_path: Path) -> None:
    raw = counts((4, 4))
    (tmp_path / "e.fff").write_bytes(make_fff(raw, emissivity=0.95, reflected_k=303.15))
    got = read_image(tmp_path / "e.fff")
    # flirpy reads kelvins less 273.14 and adds 273.15 back: the reflected temperature it
    # uses is 0.01 K high, which moves T by (1 - E) / E x 0.01 K ~ 5e-4 K.
    np.testing.assert_allclose(got, planck(raw, 0.95, 303.15), atol=1e-3)
    assert np.max(np.abs(got - planck(raw))) > 0.5  # the emissivity is not ignored


def test_radiometric_jpeg_in_three_segments_and_png_raw(tmp_path: Path) -> None:
    raw = counts((120, 160))
    for name, fff in [("a.jpg", make_fff(raw)), ("b.JPEG", make_fff(raw, png=True))]:
        data = make_jpeg(fff)
        assert data.count(b"FLIR\x00\x01") == (3 if name == "a.jpg" else 1)
        (tmp_path / name).write_bytes(data)
        np.testing.assert_allclose(read_image(tmp_path / name), planck(raw), atol=1e-9)


def test_seq_frames(tmp_path: Path) -> None:
    frames = [counts((6, 8), 16000 + 1000 * k, 20000 + 1000 * k) for k in range(3)]
    (tmp_path / "f.seq").write_bytes(b"".join(make_fff(r) for r in frames))
    for k, raw in enumerate(frames):
        np.testing.assert_allclose(read_image(tmp_path / "f.seq", frame=k), planck(raw), atol=1e-9)
    with pytest.raises(InputError, match="holds 3 frames; give the frame index"):
        read_image(tmp_path / "f.seq")
    with pytest.raises(InputError, match="frame 3 requested, but the file holds 3"):
        read_image(tmp_path / "f.seq", frame=3)
    (tmp_path / "one.seq").write_bytes(make_fff(frames[0]))
    np.testing.assert_allclose(read_image(tmp_path / "one.seq"), planck(frames[0]), atol=1e-9)


# Segment 1 of 3 relabelled 3: segments 0, 2, 3 of "0 to 2".
GAP_JPEG = make_jpeg(make_fff(counts((120, 160)))).replace(b"FLIR\x00\x01\x01", b"FLIR\x00\x01\x03")


@pytest.mark.parametrize(
    ("name", "data", "needle"),
    [
        ("cut.fff", make_fff(counts((6, 8)))[:1000], "corrupt FLIR FFF data"),
        ("short.fff", make_fff(counts((6, 8)))[:-20], "truncated FLIR raw image"),
        ("head.fff", make_fff(counts((6, 8)))[:40], "corrupt FLIR FFF data"),
        ("nocal.fff", make_fff(counts((6, 8)), camera_record=False), "Planck constants"),
        ("junk.fff", b"GIF89a" + bytes(100), "not FLIR FFF data"),
        ("plain.jpg", cv2.imencode(".jpg", np.zeros((8, 8), np.uint8))[1].tobytes(),
         "no FLIR radiometric data"),
        ("half.jpg", make_jpeg(make_fff(counts((120, 160))))[:25000], "truncated file"),
        ("gap.jpg", GAP_JPEG, "incomplete"),
        ("not.jpg", b"hello", "not a JPEG file"),
        ("empty.seq", b"", "no FFF frame found"),
    ],
)  # fmt: skip
def test_corrupt_flir_files(tmp_path: Path, name: str, data: bytes, needle: str) -> None:
    (tmp_path / name).write_bytes(data)
    with pytest.raises(InputError, match=name.replace(".", r"\.")) as exc:
        read_image(tmp_path / name)
    assert needle in str(exc.value)


CONFIG = "[area]\nsize = [2.0, 2.0]\nresolution = 0.05\nflight_region = [[0.2, 0.2], [1.8, 1.8]]\n"
CONFIG += "[platform]\nstart = [1.0, 1.0]\n"


def test_cli_mosaics_a_flir_sequence(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    frames = [counts((120, 160), 16000 + 2000 * k, 20000 + 2000 * k) for k in range(2)]
    images = tmp_path / "images"
    images.mkdir()
    (images / "flight.seq").write_bytes(b"".join(make_fff(r) for r in frames))
    (images / "still.jpg").write_bytes(make_jpeg(make_fff(frames[1], png=True)))
    write(tmp_path / "poses.csv", "image,x,y,z,frame\nflight.seq,0.7,1,1.8,0\n"
          "flight.seq,1.3,1,1.8,1\nstill.jpg,1,1.2,1.6,\n")  # fmt: skip
    write(tmp_path / "camera.toml", "width = 160\nheight = 120\nhfov_deg = 25.0\n")
    write(tmp_path / "c.toml", CONFIG)
    out = tmp_path / "truth.nc"
    argv = ["groundtruth", tmp_path / "c.toml", "--images", images, "--poses",
            tmp_path / "poses.csv", "--camera", tmp_path / "camera.toml", "--out", out]  # fmt: skip
    assert main([str(a) for a in argv]) == 0, capsys.readouterr().err
    area, cam = Area((2.0, 2.0), 0.05, ((0.2, 0.2), (1.8, 1.8))), Camera.from_hfov(160, 120, 25.0)
    poses = [
        CameraPose(np.array(p, dtype=float), DOWN)
        for p in ([0.7, 1, 1.8], [1.3, 1, 1.8], [1, 1.2, 1.6])
    ]
    want = mosaic(area, (splat(area, cam, planck(r), p)
                         for r, p in zip([*frames, frames[1]], poses, strict=True)))  # fmt: skip
    np.testing.assert_allclose(read_field(out, "truth", area)[0], want.truth, atol=1e-9)

    (images / "flight.seq").write_bytes(b"".join(make_fff(r) for r in frames)[:-3000])
    out.unlink()
    assert main([str(a) for a in argv]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1
    assert "flight.seq" in err[0]
    assert not out.exists()


# --- markers and corrections -----------------------------------------------------------------


def test_markers(tmp_path: Path) -> None:
    cam = Camera.from_hfov()
    text = "marker,x,y,z,u,v\nm1,0.1,0.2,0.0,10.5,20\nm2,0.3,0.2,0.1,319.5,-0.5\n"
    ids, points, pixels = read_markers(write(tmp_path / "m.csv", text), cam)
    assert ids == ["m1", "m2"]
    np.testing.assert_array_equal(points, [[0.1, 0.2, 0.0], [0.3, 0.2, 0.1]])
    np.testing.assert_array_equal(pixels, [[10.5, 20.0], [319.5, -0.5]])  # image edges pass
    for body, needle in [
        ("m1,0,0,0,320,5\n", "line 2: pixel (u, v) = (320.0, 5.0) lies outside"),
        ("m1,0,0,0,1,1\nm1,0,0,0,2,2\n", "line 3: marker 'm1' appears twice"),
        (",0,0,0,1,1\n", "column 'marker' is empty"),
    ]:
        with pytest.raises(InputError, match=r"m\.csv") as exc:
            read_markers(write(tmp_path / "m.csv", "marker,x,y,z,u,v\n" + body), cam)
        assert needle in str(exc.value)
    with pytest.raises(InputError, match="missing required column 'v'"):
        read_markers(write(tmp_path / "m.csv", "marker,x,y,z,u\nm1,0,0,0,1\n"), cam)


@pytest.mark.parametrize("frame", ["camera", "world"])
def test_correction_toml_round_trip(tmp_path: Path, frame: str) -> None:
    from fieldsense.geometry.poses import euler_to_matrix

    c = Correction(euler_to_matrix(0.02, -0.03, 0.5)[0], np.array([0.03, -0.02, 0.011]), frame)  # type: ignore[arg-type]
    path = tmp_path / "correction.toml"
    write_correction(path, c, {"markers": 12, "image": "calib.tif"})
    back = read_correction(path)
    assert back.frame == frame
    np.testing.assert_allclose(back.rotation, c.rotation, atol=1e-15)
    np.testing.assert_array_equal(back.translation, c.translation)  # repr round-trips floats


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ('frame = "body"\nrotation = [1, 0, 0, 0]\ntranslation = [0, 0, 0]\n', "'frame'"),
        ("rotation = [1, 0, 0]\ntranslation = [0, 0, 0]\n", "'rotation' must be a list of 4"),
        ("rotation = [0, 0, 0, 0]\ntranslation = [0, 0, 0]\n", "zero quaternion"),
        ("rotation = [1, 0, 0, 0]\n", "'translation' must be a list of 3"),
        ("rotation = [1, 0, 0, 0]\ntranslation = [0, 0, 0]\nscale = 2\n", "unknown key 'scale'"),
    ],
)
def test_correction_refusals(tmp_path: Path, text: str, needle: str) -> None:
    with pytest.raises(InputError, match=r"correction\.toml") as exc:
        read_correction(write(tmp_path / "correction.toml", text))
    assert needle in str(exc.value)
