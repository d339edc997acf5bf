"""Hostile files: decompression bombs and a seeded fuzz of every reader in :mod:`deeppruner.io`.

Every reader must return a valid result or raise :class:`DeepPrunerInputError` (one line naming
the file), never another exception; ``deeppruner predict`` must answer such a file with exit
code 2, one line on stderr and no output file.
"""

from __future__ import annotations

import io
import struct
import zlib
from pathlib import Path
from typing import Callable

import numpy as np
import pytest
from PIL import Image

from deeppruner import cli
from deeppruner.errors import DeepPrunerInputError
from deeppruner.io import (MAX_IMAGE_PIXELS, image_size, read_disparity, read_image, read_kitti_disparity,
                           read_pfm, read_raw_image, write_kitti_disparity, write_pfm)

READERS: dict[str, Callable[[Path], object]] = {
    "read_image": read_image, "read_kitti_disparity": read_kitti_disparity, "read_disparity": read_disparity,
    "read_pfm": read_pfm, "read_raw_image": read_raw_image, "image_size": image_size,
}


def _chunk(kind: bytes, payload: bytes) -> bytes:
    return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", zlib.crc32(kind + payload))


def png_with_header(width: int, height: int, bit_depth: int = 8, colour: int = 0,
                    rows: int = 1) -> bytes:
    """A PNG whose IHDR declares ``width x height`` (CRC correct) but whose IDAT holds only
    ``rows`` zero rows: what a decompression bomb's header looks like, without its payload."""
    row_bytes = 1 + (width * bit_depth * (3 if colour == 2 else 1) + 7) // 8
    ihdr = struct.pack(">IIBBBBB", width & 0xFFFFFFFF, height & 0xFFFFFFFF, bit_depth, colour, 0, 0, 0)
    idat = zlib.compress(bytes(max(0, min(row_bytes, 1 << 20)) * rows), 9)
    return b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", idat) + _chunk(b"IEND", b"")


def real_bomb(width: int = 40000, height: int = 40000) -> bytes:
    """A complete, valid 1-bit PNG of ``width x height`` zeros: a few hundred kB on disk."""
    row = bytes(1 + (width + 7) // 8)
    packer = zlib.compressobj(9)
    block = row * 1000
    body = b"".join(packer.compress(block) for _ in range(height // 1000)) + packer.flush()
    ihdr = struct.pack(">IIBBBBB", width, height, 1, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", body) + _chunk(b"IEND", b"")


def _check_reader(name: str, path: Path) -> str:
    """Run reader ``name`` on ``path``: 'ok' or 'refused'; anything else fails the test."""
    try:
        result = READERS[name](path)
    except DeepPrunerInputError as exc:
        message = str(exc)
        assert "\n" not in message and str(path) in message, (name, path, message)
        return "refused"
    except Exception as exc:  # noqa: BLE001 - exactly what this test is looking for
        pytest.fail(f"{name}({path.name}) raised {type(exc).__name__}: {exc}")
    arrays = result if isinstance(result, tuple) else (result,)
    if name == "image_size":
        assert all(isinstance(v, int) and v > 0 for v in arrays)
    else:
        assert all(isinstance(a, np.ndarray) and a.size > 0 for a in arrays), (name, path.name)
    return "ok"


# --------------------------------------------------------------------------- decompression bombs

@pytest.fixture(scope="module")
def bomb(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("bomb") / "bomb.png"
    path.write_bytes(real_bomb())
    return path


def test_bomb_file_is_what_it_claims(bomb):
    # Guards the tests below: small on disk, 1.6 Gpixel declared, a valid PNG header.
    assert bomb.stat().st_size < 400_000
    with Image.open(io.BytesIO(png_with_header(100, 100))) as small:
        assert small.size == (100, 100)
    with pytest.raises(Image.DecompressionBombError):
        Image.open(bomb)


@pytest.mark.parametrize("reader", sorted(READERS))
def test_bomb_refused_from_header_by_every_reader(bomb, reader, monkeypatch):
    from PIL import ImageFile

    def no_decoding(self):
        raise AssertionError("pixels were decoded")

    monkeypatch.setattr(ImageFile.ImageFile, "load", no_decoding)
    with pytest.raises(DeepPrunerInputError) as info:
        READERS[reader](bomb)
    message = str(info.value)
    assert message.startswith(f"{bomb}: ") and "\n" not in message
    if reader != "read_pfm":
        assert "1600.0 Mpixel" in message and "refused before decoding" in message


@pytest.mark.parametrize("size", [(10000, 9000), (20000, 20000), (2 ** 31 - 1, 2)])
def test_huge_headers_refused(tmp_path, size):
    path = tmp_path / "huge.png"
    path.write_bytes(png_with_header(*size))
    assert size[0] * size[1] > MAX_IMAGE_PIXELS
    with pytest.raises(DeepPrunerInputError, match="refused before decoding"):
        read_image(path)


def test_predict_refuses_bomb_before_the_model_loads(bomb, tmp_path, capsys, monkeypatch):
    import deeppruner.inference.loading as loading

    def no_model(*args, **kwargs):
        raise AssertionError("the model was loaded")

    monkeypatch.setattr(loading, "load_predictor", no_model)
    good = tmp_path / "good.png"
    Image.fromarray(np.zeros((64, 64, 3), np.uint8)).save(good)
    out = tmp_path / "out"
    for left, right in ((bomb, good), (good, bomb)):
        assert cli.main(["predict", str(left), str(right), "-o", str(out)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "Traceback" not in err, err
        assert err.startswith(f"deeppruner predict: error: {bomb}: image declares 1600.0 Mpixel"), err
    assert not out.exists()


# --------------------------------------------------------------------------- fuzz

def _base_files() -> dict[str, bytes]:
    """Valid small files of each kind, as bytes."""
    rng = np.random.default_rng(0)
    buffers: dict[str, bytes] = {}
    rgb = io.BytesIO()
    Image.fromarray(rng.integers(0, 256, (12, 17, 3), dtype=np.uint8)).save(rgb, format="PNG")
    buffers["rgb.png"] = rgb.getvalue()
    kitti = io.BytesIO()
    Image.fromarray(rng.integers(0, 65535, (9, 14), dtype=np.uint16)).save(kitti, format="PNG")
    buffers["kitti.png"] = kitti.getvalue()
    values = rng.standard_normal((6, 5)).astype("<f4")
    buffers["grey.pfm"] = b"Pf\n5 6\n-1.0\n" + values[::-1].tobytes()
    colour = rng.standard_normal((4, 3, 3)).astype(">f4")
    buffers["colour.pfm"] = b"PF\n3 4\n1.0\n" + colour[::-1].tobytes()
    return buffers


def _mutants(seed: int = 11) -> list[tuple[str, bytes]]:
    """A few hundred seeded mutations: bit flips, cuts, absurd sizes, non-finite payloads."""
    rng = np.random.default_rng(seed)
    out: list[tuple[str, bytes]] = []
    for name, data in _base_files().items():
        suffix = name.rsplit(".", 1)[1]
        for i in range(40):  # bit flips, 1 to 16 bits anywhere (the PNG signature and IHDR included)
            raw = bytearray(data)
            for _ in range(int(rng.integers(1, 17))):
                pos = int(rng.integers(0, len(raw)))
                raw[pos] ^= 1 << int(rng.integers(0, 8))
            out.append((f"flip{i}_{name}", bytes(raw)))
        for i in range(15):  # cut anywhere, the empty file included
            out.append((f"cut{i}_{name}", data[: int(rng.integers(0, len(data)))]))
        if suffix == "png":
            for w, h in ((0, 5), (5, 0), (-1, 5), (-(2 ** 31), 3), (2 ** 31 - 1, 2 ** 31 - 1),
                         (40000, 40000), (1, 1), (3, 70000), (90000, 1000)):
                for bit_depth, colour in ((8, 0), (16, 0), (8, 2), (1, 0)):
                    out.append((f"size{w}x{h}_{bit_depth}_{colour}.png",
                                png_with_header(w, h, bit_depth, colour, rows=2)))
    for header in (b"Pf\n-5 6\n-1.0\n", b"Pf\n5 -6\n-1.0\n", b"Pf\n0 6\n-1.0\n", b"Pf\n99999999999 99999999999\n-1\n",
                   b"PF\n3 4\nnan\n", b"PF\n3 4\ninf\n", b"Pf\n5 6\n0\n", b"Pf\n5 6\n-1e400\n", b"Pf\n5 6\n",
                   b"Pf 5 6 -1.0 ", b"Pf\n5.5 6\n-1.0\n", b"Pf\n5 6\n--1\n", b"Pf\n5 6\n1\n"):
        out.append((f"header{len(out)}.pfm", header + bytes(120)))
    for fill in (np.nan, np.inf, -np.inf):  # non-finite payloads are data, not errors
        out.append((f"fill{fill}.pfm", b"Pf\n5 6\n-1.0\n" + np.full(30, fill, "<f4").tobytes()))
    return out


def test_fuzzed_files_through_every_reader(tmp_path):
    mutants = _mutants()
    assert len(mutants) >= 300
    outcomes: dict[str, int] = {"ok": 0, "refused": 0}
    for name, data in mutants:
        path = tmp_path / name
        path.write_bytes(data)
        for reader in READERS:
            outcomes[_check_reader(reader, path)] += 1
        path.unlink()
    # The fuzz must exercise both sides: files that still read and files that are refused.
    print(len(mutants), "files:", outcomes)
    assert outcomes["ok"] > 50 and outcomes["refused"] > 500, outcomes


def test_non_finite_pfm_disparity_is_invalid_not_an_error(tmp_path):
    path = tmp_path / "nan.pfm"
    write_pfm(path, np.array([[np.nan, 1.0], [np.inf, -np.inf]], np.float32))
    disp, valid = read_disparity(path)
    np.testing.assert_array_equal(valid, [[False, True], [False, False]])
    assert np.isfinite(disp).all()
    write_kitti_disparity(tmp_path / "k.png", np.array([[np.nan, 2.0]], np.float32))
    np.testing.assert_array_equal(read_kitti_disparity(tmp_path / "k.png")[0], [[0.0, 2.0]])


def test_fuzzed_files_through_predict(tmp_path, capsys):
    """A handful of mutants as the left image of ``deeppruner predict``: exit 0 or 2, never partial."""
    rng = np.random.default_rng(5)
    good = tmp_path / "good.png"
    Image.fromarray(rng.integers(0, 256, (32, 40, 3), dtype=np.uint8)).save(good)
    base = good.read_bytes()
    cases = [("cut.png", base[: len(base) // 2]), ("empty.png", b""),
             ("negative.png", png_with_header(-7, 32)), ("bomb.png", png_with_header(40000, 40000)),
             ("pfm.png", _base_files()["grey.pfm"])]
    for i in range(3):
        raw = bytearray(base)
        raw[int(rng.integers(8, len(raw)))] ^= 0x10
        cases.append((f"flip{i}.png", bytes(raw)))
    for name, data in cases:
        path = tmp_path / name
        path.write_bytes(data)
        out = tmp_path / f"out_{name}"
        rc = cli.main(["predict", str(path), str(good), "-o", str(out), "--format", "png16,pfm", "--quiet"])
        err = capsys.readouterr().err
        assert rc in (0, 2), (name, rc, err)
        if rc == 2:
            assert err.startswith(f"deeppruner predict: error: {path}") and err.count("\n") == 1, err
            assert not out.exists() or not any(out.iterdir()), name
        else:
            assert sorted(p.name for p in out.iterdir()) == [f"{path.stem}_disp.pfm", f"{path.stem}_disp.png"]
