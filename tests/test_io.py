"""Tests of deeppruner.io: PFM, KITTI PNG, images, atomic writes."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from PIL import Image

from deeppruner.errors import DeepPrunerInputError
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
