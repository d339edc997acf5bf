"""Output writers: colour maps, disparity formats, depth, calibration readers, PLY."""

from __future__ import annotations

import numpy as np
import pytest

from deeppruner.inference import outputs
from deeppruner.errors import DeepPrunerInputError
from deeppruner.io import read_image, read_kitti_disparity, read_pfm

KITTI_CALIB = """calib_time: 09-Jan-2012 13:57:47
S_rect_02: 1.242000e+03 3.750000e+02
P_rect_02: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03
S_rect_03: 1.242000e+03 3.750000e+02
P_rect_03: 7.215377e+02 0.000000e+00 6.095593e+02 -3.395242e+02 0.000000e+00 7.215377e+02 1.728540e+02 2.199936e+00 0.000000e+00 0.000000e+00 1.000000e+00 2.729905e-03
"""

MIDDLEBURY_CALIB = """cam0=[3997.684 0 1176.728; 0 3997.684 1011.728; 0 0 1]
cam1=[3997.684 0 1307.839; 0 3997.684 1011.728; 0 0 1]
doffs=131.111
baseline=193.001
width=2964
height=1988
ndisp=280
"""


def _lab_lightness(rgb: np.ndarray) -> np.ndarray:
    c = rgb / 255.0
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    y = lin @ np.array([0.2126, 0.7152, 0.0722])
    return np.where(y > (6 / 29) ** 3, 116 * np.cbrt(y) - 16, y * (29 / 3) ** 3)


def test_colormap_lightness_increases_monotonically():
    assert outputs.COLORMAP.shape == (256, 3) and outputs.COLORMAP.dtype == np.uint8
    lightness = _lab_lightness(outputs.COLORMAP.astype(np.float64))
    assert np.all(np.diff(lightness) > -0.5)  # rounding to uint8 allows tiny wiggles
    assert lightness[-1] - lightness[0] > 70


def test_colorize_disparity_fixed_scale_and_invalid_black():
    d = np.array([[0.0, -1.0, np.nan, np.inf], [1e-3, 96.0, 192.0, 500.0]])
    rgb = outputs.colorize_disparity(d, max_disp=192)
    assert rgb.shape == (2, 4, 3) and rgb.dtype == np.uint8
    assert (rgb[0] == 0).all()
    np.testing.assert_array_equal(rgb[1, 2], outputs.COLORMAP[-1])
    np.testing.assert_array_equal(rgb[1, 3], outputs.COLORMAP[-1])  # clipped, not rescaled
    np.testing.assert_array_equal(rgb[1, 1], outputs.COLORMAP[128])
    # The scale is fixed: the same value maps to the same colour whatever else is in the map.
    np.testing.assert_array_equal(outputs.colorize_disparity(np.array([[96.0]]))[0, 0], rgb[1, 1])
    unc = outputs.colorize_uncertainty(np.array([[48.0, 0.0]]), max_disp=192)
    np.testing.assert_array_equal(unc[0], outputs.COLORMAP[[-1, 0]])


def test_save_disparity_round_trips(tmp_path):
    rng = np.random.default_rng(0)
    d = rng.uniform(0.5, 200, (7, 9)).astype(np.float32)
    d[0, 0] = 0
    paths = outputs.save_disparity(tmp_path / "x_disp", d)
    assert [p.name for p in paths] == ["x_disp.png", "x_disp.pfm", "x_disp.npy"]
    np.testing.assert_array_equal(read_pfm(tmp_path / "x_disp.pfm"), d)
    np.testing.assert_array_equal(np.load(tmp_path / "x_disp.npy"), d)
    png, valid = read_kitti_disparity(tmp_path / "x_disp.png")
    assert not valid[0, 0] and valid.sum() == d.size - 1
    assert np.abs(png - d).max() <= 1 / 512 + 1e-6
    assert not list(tmp_path.glob(".*"))  # no temporary files left


def test_parse_formats():
    assert outputs.parse_formats("png16, PFM,png16") == ("png16", "pfm")
    with pytest.raises(DeepPrunerInputError, match="unknown format jpg"):
        outputs.parse_formats("png16,jpg")
    with pytest.raises(DeepPrunerInputError):
        outputs.parse_formats("")


def test_failed_write_leaves_no_file(tmp_path, monkeypatch):
    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(np, "save", boom)
    # A failed write is a one-line input error naming the file (exit 2 from the CLI).
    with pytest.raises(DeepPrunerInputError, match=r"a\.npy: cannot write \(disk full\)"):
        outputs.write_npy(tmp_path / "a.npy", np.zeros(3))
    assert list(tmp_path.iterdir()) == []


def test_depth_conversion_and_invalid_values():
    d = np.array([[10.0, 0.0, -2.0, np.nan]])
    np.testing.assert_allclose(outputs.disparity_to_depth(d, 700, 0.5), [[35.0, 0, 0, 0]])
    inf = outputs.disparity_to_depth(d, 700, 0.5, invalid=np.inf)
    assert inf[0, 0] == pytest.approx(35.0) and np.isinf(inf[0, 1:]).all()
    np.testing.assert_allclose(outputs.disparity_to_depth(d, 700, 0.5, doffs=4.0)[0, :2], [25.0, 87.5])
    assert outputs.disparity_to_depth(d, 700, 0.5).dtype == np.float32


def test_kitti_calibration(tmp_path):
    path = tmp_path / "calib_cam_to_cam.txt"
    path.write_text(KITTI_CALIB)
    for reader in (outputs.read_kitti_calibration, outputs.read_calibration):
        c = reader(path)
        assert c.focal == pytest.approx(721.5377)
        assert c.baseline == pytest.approx((44.85728 + 339.5242) / 721.5377)
        assert c.baseline == pytest.approx(0.5327, abs=1e-3)
        assert (c.cx, c.cy, c.doffs) == (pytest.approx(609.5593), pytest.approx(172.854), 0.0)
        assert c.image_size == (375, 1242)
    odometry = tmp_path / "000000.txt"
    odometry.write_text("P0: " + " ".join(["1"] * 12) + "\n"
                        + KITTI_CALIB.replace("P_rect_02", "P2").replace("P_rect_03", "P3"))
    assert outputs.read_calibration(odometry).baseline == pytest.approx(0.5327, abs=1e-3)


def test_middlebury_calibration(tmp_path):
    path = tmp_path / "calib.txt"
    path.write_text(MIDDLEBURY_CALIB)
    c = outputs.read_calibration(path)
    assert c.focal == pytest.approx(3997.684) and c.baseline == pytest.approx(0.193001)
    assert c.doffs == pytest.approx(131.111) and c.cx == pytest.approx(1176.728)
    assert c.image_size == (1988, 2964)
    c.check_image("im0.png", 1988, 2964)
    with pytest.raises(DeepPrunerInputError, match=r"im0.png: image is 512x256 but the calibration .*calib.txt "
                                                   r"is for 2964x1988"):
        c.check_image("im0.png", 256, 512)


def test_kitti_calibration_is_checked_against_the_image():
    raw = outputs.Calibration(721.5, 0.54, cx=609.6, cy=172.9, image_size=(375, 1242), source="cam_to_cam.txt")
    raw.check_image("a.png", 375, 1242)
    with pytest.raises(DeepPrunerInputError, match="is for 1242x375"):
        raw.check_image("a.png", 256, 512)
    benchmark = outputs.Calibration(721.5, 0.54, cx=609.6, cy=172.9, source="calib/000000.txt")
    benchmark.check_image("a.png", 375, 1242)  # no size: the principal point must lie inside
    with pytest.raises(DeepPrunerInputError, match="principal point cx=609.6 outside it"):
        benchmark.check_image("a.png", 256, 512)


@pytest.mark.parametrize("text, message", [
    ("hello\n", "unknown calibration format"),
    ("P_rect_02: 1 2 3\nP_rect_03: 1 2 3\n", "must have 12 numbers"),
    ("cam0=[1 0 0; 0 1 0]\nbaseline=1\n", "cam0 must be a 3x3 matrix"),
    ("cam0=[a b c]\nbaseline=1\n", "not numeric"),
    ("cam0=[1 0 0; 0 1 0; 0 0 1]\nbaseline=1\nwidth=8\nheight=8\n", "Middlebury calibration without doffs"),
])
def test_bad_calibration_files_name_the_file(tmp_path, text, message):
    path = tmp_path / "calib.txt"
    path.write_text(text)
    with pytest.raises(DeepPrunerInputError, match=message) as info:
        outputs.read_calibration(path)
    assert str(path) in str(info.value)
    with pytest.raises(DeepPrunerInputError, match="not found"):
        outputs.read_calibration(tmp_path / "none.txt")


def _read_ply(path):
    raw = path.read_bytes()
    end = raw.index(b"end_header\n") + len(b"end_header\n")
    header = raw[:end].decode("ascii").splitlines()
    count = int(next(h for h in header if h.startswith("element vertex")).split()[-1])
    return header, raw[end:], count


@pytest.mark.parametrize("binary", [True, False])
def test_ply_writer(tmp_path, binary):
    depth = np.array([[2.0, 0.0], [4.0, np.inf]], np.float32)
    points, index = outputs.depth_to_points(depth, focal=2.0, cx=0.0, cy=0.0)
    np.testing.assert_array_equal(index, [0, 2])
    np.testing.assert_allclose(points, [[0, 0, 2], [0, 2, 4]])
    colours = np.array([[255, 0, 0], [0, 0, 255]], np.uint8)
    path = outputs.write_ply(tmp_path / "c.ply", points, colours, binary=binary)
    header, body, count = _read_ply(path)
    assert count == 2 and header[-4:-1] == ["property uchar red", "property uchar green",
                                            "property uchar blue"]
    if binary:
        assert header[1] == "format binary_little_endian 1.0"
        rec = np.frombuffer(body, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                                         ("r", "u1"), ("g", "u1"), ("b", "u1")])
        np.testing.assert_allclose(np.stack([rec["x"], rec["y"], rec["z"]], 1), points)
        assert rec["b"].tolist() == [0, 255]
    else:
        assert header[1] == "format ascii 1.0"
        rows = [list(map(float, line.split())) for line in body.decode().splitlines()]
        np.testing.assert_allclose(rows, [[0, 0, 2, 255, 0, 0], [0, 2, 4, 0, 0, 255]])


def test_colour_png_written_atomically(tmp_path):
    rgb = outputs.colorize_disparity(np.full((4, 5), 50.0))
    outputs.save_colormap(tmp_path / "c.png", rgb)
    np.testing.assert_array_equal(read_image(tmp_path / "c.png"), rgb)
    assert [p.name for p in tmp_path.iterdir()] == ["c.png"]
