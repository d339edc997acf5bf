"""Finding and checking stereo pairs: glob keys, partner errors, validation before any output."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from deeppruner import cli
from deeppruner.errors import DeepPrunerInputError
from deeppruner.inference.pairs import find_pairs, glob_key


def _image(path: Path, h: int = 40, w: int = 48, seed: int = 0) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    Image.fromarray(rng.integers(0, 256, (h, w, 3), dtype=np.uint8)).save(path)
    return path


def test_glob_key_is_the_text_the_wildcards_matched():
    assert glob_key("L/*_left.png", "L/0001_left.png") == ("0001",)
    assert glob_key("d/*/im?.png", "d/scene/im0.png") == ("scene", "0")
    assert glob_key("x/[ab]_*.png", "x/b_7.png") == ("b", "7")
    assert glob_key("x/[!a]_*.png", "x/c_7.png") == ("c", "7")
    with pytest.raises(DeepPrunerInputError, match="does not match"):
        glob_key("L/*_left.png", "L/0001_right.png")


def test_globs_pair_by_wildcard_text_not_file_name(tmp_path):
    for i in (2, 1):
        _image(tmp_path / "L" / f"{i:04d}_left.png")
        _image(tmp_path / "R" / f"{i:04d}_right.png")
    pairs = find_pairs(f"{tmp_path}/L/*_left.png", f"{tmp_path}/R/*_right.png")
    assert [(a.name, b.name) for a, b in pairs] == [("0001_left.png", "0001_right.png"),
                                                    ("0002_left.png", "0002_right.png")]
    with pytest.raises(DeepPrunerInputError, match="same number"):
        find_pairs(f"{tmp_path}/L/*_left.png", f"{tmp_path}/R/????_*.png")


def test_globs_skip_non_images_like_folders(tmp_path):
    _image(tmp_path / "L" / "a.png")
    _image(tmp_path / "R" / "a.png")
    for side in "LR":
        (tmp_path / side / "notes.txt").write_text("not an image")
    assert [a.name for a, _ in find_pairs(f"{tmp_path}/L/*", f"{tmp_path}/R/*")] == ["a.png"]
    assert [a.name for a, _ in find_pairs(tmp_path / "L", tmp_path / "R")] == ["a.png"]


@pytest.mark.parametrize("mode", ["folder", "glob"])
def test_missing_partner_error_names_the_side_searched(tmp_path, mode):
    left_dir, right_dir = tmp_path / "left_views", tmp_path / "right_views"
    _image(left_dir / "a.png")
    _image(right_dir / "a.png")
    only_left = _image(left_dir / "b.png")
    args = (left_dir, right_dir) if mode == "folder" else (f"{left_dir}/*.png", f"{right_dir}/*.png")
    with pytest.raises(DeepPrunerInputError) as info:
        find_pairs(*args)
    message = str(info.value)
    assert message.startswith(f"{only_left}: no right image") and message.endswith(f"in {args[1]}"), message
    only_left.unlink()
    only_right = _image(right_dir / "c.png")
    with pytest.raises(DeepPrunerInputError) as info:
        find_pairs(*args)
    message = str(info.value)
    assert message.startswith(f"{only_right}: no left image") and message.endswith(f"in {args[0]}"), message


def _files(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir()) if folder.exists() else []


@pytest.mark.parametrize("bad", ["text", "truncated"])
@pytest.mark.parametrize("mode", ["folder", "glob"])
def test_a_bad_third_image_stops_the_run_before_any_output(tmp_path, capsys, bad, mode):
    for i, name in enumerate(("a.png", "b.png", "c.png")):
        _image(tmp_path / "L" / name, seed=i)
        _image(tmp_path / "R" / name, seed=i + 10)
    broken = tmp_path / "R" / "c.png"
    if bad == "text":
        broken.write_text("this is not an image\n")
    else:  # header intact (size checks pass), pixel data cut short
        data = broken.read_bytes()
        broken.write_bytes(data[: len(data) // 2])
    args = (tmp_path / "L", tmp_path / "R") if mode == "folder" else \
        (f"{tmp_path}/L/*.png", f"{tmp_path}/R/*.png")
    rc = cli.main(["predict", *map(str, args), "-o", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1, err
    assert f"{broken}: not a readable image" in err, err
    assert _files(tmp_path / "out") == []
