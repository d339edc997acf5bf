"""``deeppruner average`` and :func:`deeppruner.network.weights.average_weights`."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from deeppruner import DeepPruner
from deeppruner.cli import main
from deeppruner.errors import DeepPrunerInputError
from deeppruner.network.config import DeepPrunerConfig
from deeppruner.network.weights import average_weights, load_weights, save_weights


def _snapshot(path: Path, seed: int, preset: str = "fast-kitti", half: bool = False) -> dict[str, torch.Tensor]:
    torch.manual_seed(seed)
    model = DeepPruner(DeepPrunerConfig.preset(preset))
    with torch.no_grad():  # batch-norm statistics differ between the files too
        for name, buf in model.named_buffers():
            if name.endswith("running_mean"):
                buf.normal_()
            elif name.endswith("num_batches_tracked"):
                buf.fill_(seed)
    save_weights(model, path, half=half)
    return {k: v.clone() for k, v in model.state_dict().items()}


def test_average_weights_is_the_elementwise_mean(tmp_path: Path) -> None:
    a = _snapshot(tmp_path / "a.pt", 1)
    b = _snapshot(tmp_path / "b.pt", 2)
    c = _snapshot(tmp_path / "c.pt", 3, half=True)  # float16 storage mixes in
    mean = average_weights([tmp_path / "a.pt", tmp_path / "b.pt", tmp_path / "c.pt"])
    assert mean.keys() == a.keys()
    for k, v in mean.items():
        if v.is_floating_point():
            want = (a[k].double() + b[k].double() + c[k].half().double()) / 3
            assert v.dtype == torch.float32 and torch.allclose(v.double(), want, atol=1e-6), k
        else:
            assert torch.equal(v, c[k]), k  # counters: the last file's
    assert any(not torch.equal(mean[k], a[k]) for k in a if a[k].is_floating_point())


def test_average_weights_refuses_other_networks_and_single_files(tmp_path: Path) -> None:
    _snapshot(tmp_path / "fast.pt", 1)
    _snapshot(tmp_path / "best.pt", 2, preset="best-kitti")
    with pytest.raises(DeepPrunerInputError, match=r"best\.pt: weights do not fit the weights of .*fast\.pt"):
        average_weights([tmp_path / "fast.pt", tmp_path / "best.pt"])
    with pytest.raises(DeepPrunerInputError, match="at least two checkpoint files, got 1"):
        average_weights([tmp_path / "fast.pt"])


def test_cli_writes_a_loadable_mean_and_refuses_bad_files_in_one_line(tmp_path: Path, capsys) -> None:
    _snapshot(tmp_path / "a.pt", 1)
    _snapshot(tmp_path / "b.pt", 2)
    out = tmp_path / "mean.pt"
    assert main(["average", str(tmp_path / "a.pt"), str(tmp_path / "b.pt"), "-o", str(out)]) == 0
    assert "mean of 2 checkpoints, DeepPruner-fast" in capsys.readouterr().out
    model = DeepPruner(DeepPrunerConfig.preset("fast-kitti"))
    load_weights(model, out)
    want = average_weights([tmp_path / "a.pt", tmp_path / "b.pt"])
    assert all(torch.equal(v, want[k].to(v.dtype)) for k, v in model.state_dict().items())

    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    bad = tmp_path / "bad.pt"
    rc = main(["average", str(tmp_path / "a.pt"), str(tmp_path / "junk.pt"), "-o", str(bad)])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "junk.pt" in err and "Traceback" not in err, err
    assert not bad.exists()  # no partial output
