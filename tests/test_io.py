"""Tests of deeppruner.io: PFM, KITTI PNG, images, atomic writes."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from PIL import Image

import errno
import os

from deeppruner.errors import DeepPrunerInputError
from deeppruner.io import (DEPTH_PNG_SCALE, OutputRangeWarning, check_output_dir, check_output_file,
                           write_depth_png)
from deeppruner.io import (atomic_write, read_disparity, read_image, read_kitti_disparity, read_pfm,
                           write_image, write_kitti_disparity, write_pfm)


@pytest.mark.parametrize("little", [True, False])
@pytest.mark.parametrize("shape", [(5, 7), (4, 6, 3)])
def test_pfm_round_trip_bit_exact(tmp_path, little, shape):
    rng = np.random.default_rng(1)
    a = (rng.standard_normal(shape) * 100).astype(np.float32)
    a.flat[0], a.flat[1], a.flat[2] = np.inf, -0.0, np.float32(1e-40)  # inf, -0, subnormal
    path = tmp_path / "a.pfm"
    write_pfm(path, a, little_endian=little)
    b = read_pfm(path)
    assert b.dtype == np.float32 and b.shape == shape
    assert b.tobytes() == a.tobytes()
    assert path.read_bytes().startswith(b"PF\n" if len(shape) == 3 else b"Pf\n")


def _handmade_pfm(kind: bytes, w: int, h: int, scale: bytes, values: list[float], fmt: str):
    return kind + b"\n" + f"{w} {h}\n".encode() + scale + b"\n" + struct.pack(fmt, *values)


def test_pfm_spec_row_order_and_endianness(tmp_path):
    # Rows are stored bottom-up; the scale sign gives the byte order.
    for scale, fmt in ((b"-1.0", "<6f"), (b"1.0", ">6f"), (b"-0.5", "<6f")):
        p = tmp_path / "m.pfm"
        p.write_bytes(_handmade_pfm(b"Pf", 3, 2, scale, [1, 2, 3, 4, 5, 6], fmt))
        np.testing.assert_array_equal(read_pfm(p), [[4, 5, 6], [1, 2, 3]])
    p.write_bytes(_handmade_pfm(b"PF", 1, 2, b"-1", [1, 2, 3, 4, 5, 6], "<6f"))
    np.testing.assert_array_equal(read_pfm(p), [[[4, 5, 6]], [[1, 2, 3]]])


def test_pfm_errors(tmp_path):
    with pytest.raises(DeepPrunerInputError, match="not found"):
        read_pfm(tmp_path / "missing.pfm")
    bad = tmp_path / "bad.pfm"
    bad.write_bytes(b"P6\n3 2\n255\n" + bytes(18))
    with pytest.raises(DeepPrunerInputError, match="bad.pfm: not a PFM"):
        read_pfm(bad)
    bad.write_bytes(_handmade_pfm(b"Pf", 3, 2, b"-1.0", [1, 2, 3, 4, 5, 6], "<6f")[:-3])
    with pytest.raises(DeepPrunerInputError, match="truncated"):
        read_pfm(bad)
    with pytest.raises(DeepPrunerInputError):
        write_pfm(tmp_path / "x.pfm", np.zeros((2, 2, 2), np.float32))
    assert not (tmp_path / "x.pfm").exists()


def test_kitti_disparity_round_trip(tmp_path):
    d = np.array([[0.0, 1.0, 2.5, np.nan], [-3.0, 255.99609375, 300.0, np.inf]], np.float32)
    p = tmp_path / "d.png"
    with pytest.warns(OutputRangeWarning, match="1 pixel"):  # 300 px does not fit: said, not silent
        write_kitti_disparity(p, d)
    raw = np.asarray(Image.open(p))
    assert raw.dtype == np.uint16
    np.testing.assert_array_equal(raw, [[0, 256, 640, 0], [0, 65535, 65535, 0]])
    disp, valid = read_kitti_disparity(p)
    assert disp.dtype == np.float32 and valid.dtype == bool
    np.testing.assert_array_equal(valid, [[0, 1, 1, 0], [0, 1, 1, 0]])
    np.testing.assert_allclose(disp[valid], [1.0, 2.5, 255.99609375, 255.99609375])
    assert read_disparity(p)[0].tolist() == disp.tolist()


def test_read_disparity_pfm_inf_invalid(tmp_path):
    d = np.array([[1.5, np.inf], [np.nan, 4.0]], np.float32)
    write_pfm(tmp_path / "d.pfm", d)
    disp, valid = read_disparity(tmp_path / "d.pfm")
    np.testing.assert_array_equal(valid, [[True, False], [False, True]])
    assert np.isfinite(disp).all()


def test_read_image_modes(tmp_path):
    rgb = np.random.default_rng(0).integers(0, 256, (5, 6, 3), dtype=np.uint8)
    cases = {
        "rgb.png": Image.fromarray(rgb),
        "grey.png": Image.fromarray(rgb[:, :, 0]),
        "rgba.png": Image.fromarray(np.dstack([rgb, np.zeros((5, 6), np.uint8)])),
        "pal.png": Image.fromarray(rgb).quantize(8),
        "g16.png": Image.fromarray((rgb[:, :, 0].astype(np.uint16) * 257)),
        "bw.png": Image.fromarray(rgb[:, :, 0] > 128),
    }
    for name, img in cases.items():
        img.save(tmp_path / name)
        out = read_image(tmp_path / name)
        assert out.shape == (5, 6, 3) and out.dtype == np.uint8, name
    np.testing.assert_array_equal(read_image(tmp_path / "rgb.png"), rgb)
    np.testing.assert_array_equal(read_image(tmp_path / "rgba.png"), rgb)  # alpha dropped
    np.testing.assert_array_equal(read_image(tmp_path / "grey.png")[:, :, 2], rgb[:, :, 0])
    np.testing.assert_array_equal(read_image(tmp_path / "g16.png")[:, :, 1], rgb[:, :, 0])


def test_read_image_errors(tmp_path):
    with pytest.raises(DeepPrunerInputError, match="left.png: file not found"):
        read_image(tmp_path / "left.png")
    (tmp_path / "text.png").write_text("hello")
    with pytest.raises(DeepPrunerInputError, match=r"text.png: not a readable image \(cannot "
                                                   r"identify image file\)"):
        read_image(tmp_path / "text.png")
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(DeepPrunerInputError, match="empty.png: not a readable image"):
        read_image(tmp_path / "empty.png")
    write_image(tmp_path / "ok.png", np.full((40, 40, 3), 7, np.uint8))
    data = (tmp_path / "ok.png").read_bytes()
    (tmp_path / "cut.png").write_bytes(data[: len(data) // 2])
    with pytest.raises(DeepPrunerInputError, match="cut.png: not a readable image") as info:
        read_image(tmp_path / "cut.png")
    assert "\n" not in str(info.value)
    with pytest.raises(DeepPrunerInputError, match="is a folder"):
        read_image(tmp_path)


def test_write_image_and_atomic_write(tmp_path):
    grey = np.arange(12, dtype=np.uint8).reshape(3, 4)
    write_image(tmp_path / "g.png", grey)
    np.testing.assert_array_equal(read_image(tmp_path / "g.png")[:, :, 0], grey)
    with pytest.raises(DeepPrunerInputError):
        write_image(tmp_path / "f.png", grey.astype(np.float32))
    target = tmp_path / "t.txt"
    with pytest.raises(RuntimeError):
        with atomic_write(target) as tmp:
            tmp.write_text("partial")
            raise RuntimeError("boom")
    assert list(tmp_path.glob("*t.txt*")) == []
    with atomic_write(target) as tmp:
        tmp.write_text("done")
    assert target.read_text() == "done"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.png", "t.txt"]


def test_atomic_write_modes(tmp_path):
    """One helper: ordinary outputs get open()'s 0666 & ~umask, checkpoints 0600."""
    import os

    from deeppruner import DeepPruner, DeepPrunerConfig
    from deeppruner.network.weights import save_weights

    old = os.umask(0o022)
    try:
        write_image(tmp_path / "a.png", np.zeros((4, 4, 3), np.uint8))
        with atomic_write(tmp_path / "b.bin", mode=0o640) as tmp:
            tmp.write_bytes(b"x")
        save_weights(DeepPruner(DeepPrunerConfig.preset("fast-kitti")), tmp_path / "w.pt")
    finally:
        os.umask(old)
    modes = {p.name: p.stat().st_mode & 0o777 for p in tmp_path.iterdir()}
    assert modes == {"a.png": 0o644, "b.bin": 0o640, "w.pt": 0o600}


def test_read_pair_names_both_files(tmp_path):
    from deeppruner.io import read_pair

    write_image(tmp_path / "l.png", np.zeros((4, 6, 3), np.uint8))
    write_image(tmp_path / "r.png", np.zeros((4, 5, 3), np.uint8))
    with pytest.raises(DeepPrunerInputError, match=r"l.png is 6x4 but .*r.png is 5x4"):
        read_pair(tmp_path / "l.png", tmp_path / "r.png")


def test_normalize_image_is_imagenet_and_accepts_float():
    from deeppruner.io import IMAGENET_MEAN, IMAGENET_STD, normalize_image

    img = np.array([[[0, 128, 255]]], np.uint8)
    out = normalize_image(img)
    expected = [(v / 255.0 - m) / s for v, m, s in zip((0, 128, 255), IMAGENET_MEAN, IMAGENET_STD)]
    assert out.shape == (3, 1, 1) and out.dtype.is_floating_point
    assert out.flatten().tolist() == pytest.approx(expected, rel=1e-6)
    assert normalize_image(img.astype(np.float32)).flatten().tolist() == out.flatten().tolist()


def test_eight_bit_png_is_not_a_kitti_disparity(tmp_path):
    """An 8-bit PNG / 256 would be a sub-pixel 'disparity' everywhere: refused, naming the file."""
    path = tmp_path / "gt8.png"
    Image.fromarray(np.full((4, 5), 200, np.uint8)).save(path)
    with pytest.raises(DeepPrunerInputError, match=r"gt8\.png: 8-bit image, not a KITTI disparity"):
        read_kitti_disparity(path)
    Image.fromarray(np.full((4, 5), 200 * 256, np.uint16)).save(path)
    disp, valid = read_kitti_disparity(path)
    assert valid.all() and np.allclose(disp, 200.0)


def test_depth_png_is_millimetres_and_never_saturates_silently(tmp_path):
    path = tmp_path / "depth.png"
    depth = np.array([[0.0, 1.234, 65.535], [70.0, np.inf, -1.0]], np.float32)
    with pytest.warns(OutputRangeWarning, match="1 pixel.*deeper than 65.535 written as 0"):
        assert write_depth_png(path, depth) == 1
    raw = np.asarray(Image.open(path))
    assert DEPTH_PNG_SCALE == 1000.0
    # 70 m does not fit: "no depth" (0), not a wrong 65.535 m.
    np.testing.assert_array_equal(raw, [[0, 1234, 65535], [0, 0, 0]])


def test_atomic_write_turns_disk_full_into_one_line_and_leaves_nothing(tmp_path):
    target = tmp_path / "x.png"

    def fill_disk(tmp):
        tmp.write_bytes(b"partial")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    with pytest.raises(DeepPrunerInputError) as info:
        with atomic_write(target) as tmp:
            fill_disk(tmp)
    assert str(info.value) == f"{target}: cannot write (No space left on device)"
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(DeepPrunerInputError, match="cannot write"):
        with atomic_write(tmp_path / "missing" / "x.png") as tmp:
            tmp.write_bytes(b"x")


def test_output_checks_refuse_files_missing_and_unwritable_folders(tmp_path, monkeypatch):
    a_file = tmp_path / "f.txt"
    a_file.write_text("x")
    with pytest.raises(DeepPrunerInputError, match="output folder is an existing file"):
        check_output_dir(a_file)
    with pytest.raises(DeepPrunerInputError, match="is a file"):
        check_output_dir(a_file / "sub")
    assert check_output_dir(tmp_path / "new" / "deeper") == tmp_path / "new" / "deeper"
    assert not (tmp_path / "new").exists()  # checking creates nothing
    with pytest.raises(DeepPrunerInputError, match="folder .*missing does not exist"):
        check_output_file(tmp_path / "missing" / "x.json", "--json")
    with pytest.raises(DeepPrunerInputError, match="must be a file name, not a folder"):
        check_output_file(tmp_path, "-o")
    import tempfile

    def read_only(*args, **kwargs):
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES))

    monkeypatch.setattr(tempfile, "mkstemp", read_only)
    with pytest.raises(DeepPrunerInputError, match="not writable .Permission denied."):
        check_output_dir(tmp_path)
    with pytest.raises(DeepPrunerInputError, match="not writable"):
        check_output_file(tmp_path / "x.json")
    assert list(tmp_path.iterdir()) == [a_file]
