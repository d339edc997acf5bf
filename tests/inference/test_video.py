"""Video input checks that happen before any frame is predicted."""

from __future__ import annotations

import numpy as np
import pytest

from deeppruner import cli


def test_videos_of_different_lengths_are_refused(tmp_path, capsys):
    iio = pytest.importorskip("imageio.v2", reason="video extra (imageio) not installed")
    pytest.importorskip("imageio_ffmpeg", reason="video extra (imageio-ffmpeg) not installed")
    rng = np.random.default_rng(0)
    for name, count in (("left.mp4", 3), ("right.mp4", 2)):
        with iio.get_writer(tmp_path / name, format="FFMPEG", fps=4, macro_block_size=1,
                            ffmpeg_log_level="error") as w:
            for _ in range(count):
                w.append_data(rng.integers(0, 256, (32, 48, 3), dtype=np.uint8))
    out = tmp_path / "o"
    rc = cli.main(["predict", "--video", str(tmp_path / "left.mp4"), str(tmp_path / "right.mp4"),
                   "-o", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1, err
    assert f"{tmp_path / 'left.mp4'} has 3 frames but {tmp_path / 'right.mp4'} has 2" in err, err
    assert not out.exists() or list(out.iterdir()) == []
