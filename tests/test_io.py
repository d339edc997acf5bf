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


# --------------------------------------------------------------------------- found by mutation testing

def test_pfm_default_is_little_endian_and_positive_scale_is_big_endian(tmp_path):
    p = tmp_path / "d.pfm"
    write_pfm(p, np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]], np.float32))
    assert p.read_bytes() == b"Pf\n3 2\n-1.0\n" + struct.pack("<6f", 4, 5, 6, 1, 2, 3)
    # Any positive scale means big endian, not only 1.0.
    p.write_bytes(_handmade_pfm(b"Pf", 3, 2, b"0.5", [1, 2, 3, 4, 5, 6], ">6f"))
    np.testing.assert_array_equal(read_pfm(p), [[4, 5, 6], [1, 2, 3]])


@pytest.mark.parametrize("scale", [b"0", b"0.0", b"inf", b"-inf", b"nan"])
def test_pfm_zero_or_non_finite_scale_is_refused(tmp_path, scale):
    p = tmp_path / "s.pfm"
    p.write_bytes(_handmade_pfm(b"Pf", 3, 2, scale, [1, 2, 3, 4, 5, 6], "<6f"))
    with pytest.raises(DeepPrunerInputError, match="s.pfm: PFM scale must be a non-zero number"):
        read_pfm(p)


def test_pfm_sizes_zero_refused_one_accepted_and_truncation_counted(tmp_path):
    p = tmp_path / "z.pfm"
    for w, h in ((0, 2), (3, 0)):
        p.write_bytes(_handmade_pfm(b"Pf", w, h, b"-1.0", [], "<0f"))
        with pytest.raises(DeepPrunerInputError, match=rf"z.pfm: PFM has zero size \({w}x{h}\)"):
            read_pfm(p)
    for w, h in ((1, 1), (1, 3), (3, 1)):
        p.write_bytes(_handmade_pfm(b"Pf", w, h, b"-1.0", list(range(w * h)), f"<{w * h}f"))
        expected = np.arange(w * h, dtype=np.float32).reshape(h, w)[::-1]
        np.testing.assert_array_equal(read_pfm(p), expected)
    p.write_bytes(_handmade_pfm(b"PF", 2, 2, b"-1.0", list(range(12)), "<12f")[:-5])
    with pytest.raises(DeepPrunerInputError, match=r"z.pfm: PFM is truncated \(43 data bytes, expected 48\)"):
        read_pfm(p)


def test_write_pfm_squeezes_one_channel_refuses_empty_keeps_one_pixel(tmp_path):
    p = tmp_path / "c.pfm"
    one = np.arange(6, dtype=np.float32).reshape(2, 3, 1)
    write_pfm(p, one)
    assert p.read_bytes().startswith(b"Pf\n3 2\n")
    np.testing.assert_array_equal(read_pfm(p), one[:, :, 0])
    for empty in (np.zeros((0, 3), np.float32), np.zeros((2, 0, 3), np.float32)):
        with pytest.raises(DeepPrunerInputError, match=r"cannot write PFM from an array of shape"):
            write_pfm(p, empty)
    write_pfm(p, np.array([[7.5]], np.float32))
    assert read_pfm(p).tolist() == [[7.5]]


def test_read_disparity_of_a_colour_pfm_is_its_first_channel_and_invalid_is_zero(tmp_path):
    p = tmp_path / "c.pfm"
    colour = np.stack([np.array([[1.0, np.inf], [np.nan, 4.0]], np.float32),
                       np.full((2, 2), 20.0, np.float32), np.full((2, 2), 30.0, np.float32)], axis=2)
    write_pfm(p, colour)
    disp, valid = read_disparity(p)
    assert disp.shape == (2, 2) and disp.dtype == np.float32
    np.testing.assert_array_equal(valid, [[True, False], [False, True]])
    np.testing.assert_array_equal(disp, np.array([[1.0, 0.0], [0.0, 4.0]], np.float32))


def test_kitti_disparity_smallest_value_and_one_pixel(tmp_path):
    p = tmp_path / "k.png"
    Image.fromarray(np.array([[0, 1, 2]], np.uint16)).save(p)
    disp, valid = read_kitti_disparity(p)
    assert valid.tolist() == [[False, True, True]]  # 1/256 px is a disparity, 0 is none
    np.testing.assert_array_equal(disp, np.array([[0.0, 1 / 256, 2 / 256]], np.float32))
    write_kitti_disparity(p, np.array([[3.5]], np.float32))
    disp, valid = read_kitti_disparity(p)
    assert disp.tolist() == [[3.5]] and valid.tolist() == [[True]]


@pytest.mark.parametrize("shape", [(2, 3, 3), (0, 4), (3,)])
def test_16_bit_writers_refuse_what_is_not_hxw(tmp_path, shape):
    with pytest.raises(DeepPrunerInputError, match=rf"disparity must be HxW, got shape \({shape[0]},"):
        write_kitti_disparity(tmp_path / "k.png", np.ones(shape, np.float32))
    with pytest.raises(DeepPrunerInputError, match=rf"depth must be HxW, got shape \({shape[0]},"):
        write_depth_png(tmp_path / "d.png", np.ones(shape, np.float32))
    assert list(tmp_path.iterdir()) == []


def test_16_bit_writers_limits_and_warning_points_at_the_caller(tmp_path):
    p = tmp_path / "k.png"
    with pytest.warns(OutputRangeWarning, match="1 pixel") as record:
        write_kitti_disparity(p, np.array([[255.99609375, 256.0]], np.float32))  # 65535 fits, 65536 not
    assert record[0].filename == __file__
    assert np.asarray(Image.open(p)).tolist() == [[65535, 65535]]
    d = tmp_path / "d.png"
    with pytest.warns(OutputRangeWarning, match="1 pixel") as record:
        assert write_depth_png(d, np.array([[0.5, 65.535, 65.536]], np.float32)) == 1
    assert record[0].filename == __file__
    assert np.asarray(Image.open(d)).tolist() == [[500, 65535, 0]]  # 0.5 m is depth, 65.536 m is not
    assert write_depth_png(d, np.array([[0.25]], np.float32)) == 0
    assert np.asarray(Image.open(d)).tolist() == [[250]]


def test_imagenet_statistics_are_the_published_ones():
    from deeppruner.io import IMAGENET_MEAN, IMAGENET_STD, normalize_image

    assert IMAGENET_MEAN == (0.485, 0.456, 0.406) and IMAGENET_STD == (0.229, 0.224, 0.225)
    out = normalize_image(np.array([[[255, 0, 51]]], np.uint8)).flatten().tolist()
    assert out == pytest.approx([(1 - 0.485) / 0.229, -0.456 / 0.224, (0.2 - 0.406) / 0.225], rel=1e-6)


def test_sixteen_bit_grey_maps_every_value_to_the_nearest_8_bit(tmp_path):
    values = np.arange(65536, dtype=np.uint16).reshape(256, 256)
    Image.fromarray(values).save(tmp_path / "all.png")
    grey = read_image(tmp_path / "all.png")[:, :, 0]
    np.testing.assert_array_equal(grey, np.round(values / 257.0).astype(np.uint8))  # never a half


def test_palette_with_per_entry_alpha_reads_without_a_warning(tmp_path):
    import warnings

    index = np.array([[0, 1, 2, 3]], np.uint8)
    img = Image.fromarray(index, mode="P")
    img.putpalette([10, 20, 30, 40, 50, 60, 70, 80, 90, 100, 110, 120] + [0] * 756)
    img.save(tmp_path / "p.png", transparency=bytes([0, 128, 255, 255]))
    assert Image.open(tmp_path / "p.png").info["transparency"] == bytes([0, 128, 255, 255])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # Pillow warns on a direct P -> RGB of such a palette
        out = read_image(tmp_path / "p.png")
    np.testing.assert_array_equal(out[0], [[10, 20, 30], [40, 50, 60], [70, 80, 90], [100, 110, 120]])


def _png_header_only(width: int, height: int) -> bytes:
    """A grey PNG whose IHDR declares width x height (CRCs right) and whose IDAT holds one row."""
    import zlib

    def chunk(kind: bytes, payload: bytes) -> bytes:
        return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", zlib.crc32(kind + payload))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    idat = zlib.compress(bytes(1 + width), 9)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def test_pixel_limit_is_pillows_and_holds_with_pillows_check_off(tmp_path, monkeypatch):
    from PIL import Image as PILImage

    from deeppruner.io import MAX_IMAGE_PIXELS, image_size

    assert MAX_IMAGE_PIXELS == 1024 * 1024 * 1024 // 4 // 3 == 89_478_485  # Pillow's default
    at, over, big = tmp_path / "at.png", tmp_path / "over.png", tmp_path / "big.png"
    at.write_bytes(_png_header_only(17_895_697, 5))  # exactly the limit
    over.write_bytes(_png_header_only(44_739_243, 2))  # one pixel more
    big.write_bytes(_png_header_only(1_790_501, 100))  # 179.0501 Mpixel, above twice the limit
    limit = "more than the 89.5 Mpixel limit; refused before decoding"
    assert image_size(at) == (5, 17_895_697)
    with pytest.raises(DeepPrunerInputError) as info:  # Pillow's refusal, reworded
        image_size(big)
    assert str(info.value) == f"{big}: image declares 179.1 Mpixel, {limit}"
    with pytest.raises(DeepPrunerInputError, match="over.png: image declares"):
        image_size(over)
    # Another library may switch Pillow's check off: the package's own limit still holds.
    monkeypatch.setattr(PILImage, "MAX_IMAGE_PIXELS", None)
    assert image_size(at) == (5, 17_895_697)
    with pytest.raises(DeepPrunerInputError) as info:
        image_size(over)
    assert str(info.value) == f"{over}: image is 44739243x2 (89.5 Mpixel), {limit}"
    with pytest.raises(DeepPrunerInputError) as info:
        image_size(big)
    assert str(info.value) == f"{big}: image is 1790501x100 (179.1 Mpixel), {limit}"
