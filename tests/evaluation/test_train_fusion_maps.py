"""The weights record of ``recipes/train_fusion.py maps`` (no network runs there) and the maps it stores."""

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from conftest import load_script

train_fusion = load_script("recipes/train_fusion.py")


def _weights(path: Path, payload: bytes) -> str:
    path.write_bytes(payload)
    return str(path)


def test_the_record_names_each_file_with_its_hash(tmp_path):
    best, fast = _weights(tmp_path / "my best.pt", b"best"), _weights(tmp_path / "f.pt", b"fast")
    models = train_fusion.check_folder(tmp_path / "empty", (best, fast), "fp32")  # no folder yet: no clash
    assert json.loads(models) == {"parts": [{"spec": best, "sha256": hashlib.sha256(b"best").hexdigest()},
                                            {"spec": fast, "sha256": hashlib.sha256(b"fast").hexdigest()}],
                                  "precision": "fp32"}
    # a space in a path does not split the record
    assert train_fusion._identity(models) == [hashlib.sha256(b).hexdigest() for b in (b"best", b"fast")] + ["fp32"]
    assert train_fusion._identity("b.pt:abc f.pt:def precision:fp32") is None  # not a record


def test_a_folder_of_another_pairs_maps_is_refused(tmp_path):
    best, fast = _weights(tmp_path / "b.pt", b"best"), _weights(tmp_path / "f.pt", b"fast")
    out = tmp_path / "maps"
    out.mkdir()
    np.savez(out / "v1_s7001_00000.npz", models=np.array(train_fusion.check_folder(out, (best, fast), "fp32")))
    with pytest.raises(SystemExit, match=r"v1_s7001_00000.npz: made by .*b.pt \(8f4375ec65c2\) \+ .*f.pt \(115dc3606fbf\), precision fp32, not by .*b.pt .* \+ .*o.pt \(d9298a10d1b0\)"):
        train_fusion.check_folder(out, (best, _weights(tmp_path / "o.pt", b"other")), "fp32")
    with pytest.raises(SystemExit, match="not by"):  # the same two files swapped are another pair
        train_fusion.check_folder(out, (fast, best), "fp32")
    with pytest.raises(SystemExit, match="precision exact; use another --out"):  # other kernels, other maps
        train_fusion.check_folder(out, (best, fast), "exact")
    # the same bytes under another name are the same weights
    assert train_fusion.check_folder(out, (_weights(tmp_path / "copy.pt", b"best"), fast), "fp32")


def test_pairs_stored_without_a_record_are_refused(tmp_path):
    out = tmp_path / "maps"
    out.mkdir()
    np.savez(out / "v2_s7002_00000.npz", gt=np.zeros((2, 2), np.float32))
    np.savez(out / "v2_s7002_00001.tmp.npz", gt=np.zeros((2, 2), np.float32))  # half-written: ignored
    with pytest.raises(SystemExit, match="v2_s7002_00000.npz: made by unrecorded weights"):
        train_fusion.check_folder(out, (_weights(tmp_path / "b.pt", b"b"), _weights(tmp_path / "f.pt", b"f")))


def test_a_record_in_another_form_is_refused(tmp_path):
    out = tmp_path / "maps"
    out.mkdir()
    np.savez(out / "v1_s7001_00000.npz", models=np.array("b.pt:abc f.pt:def precision:fp32"))
    with pytest.raises(SystemExit, match="made by b.pt:abc"):
        train_fusion.check_folder(out, (_weights(tmp_path / "b.pt", b"b"), _weights(tmp_path / "f.pt", b"f")))


def test_a_missing_weights_file_is_a_one_line_error(tmp_path):
    with pytest.raises(SystemExit, match=r"nope.pt: cannot read the weights \(No such file or directory\)"):
        train_fusion.check_folder(tmp_path, (str(tmp_path / "nope.pt"), "fast-kitti"), "fp32")


def test_the_stored_filtered_map_is_the_fusions_candidate_0(tmp_path):
    # the fusion takes the median-filtered pick; the plane stage runs after it, so the maps a
    # fusion learns from must not have been through it (predict's default has --planes auto)
    from deeppruner.inference.combine import combine_by_uncertainty
    from deeppruner.inference.filtering import filter_disparity

    train_fusion.make_maps(1, 5, 1, tmp_path, [], precision="fp32")
    (stored,) = sorted(tmp_path.glob("*.npz"))
    with np.load(stored) as z:
        pick, width = combine_by_uncertainty([z["db"], z["df"]], [z["ub"], z["uf"]])
        np.testing.assert_array_equal(z["dm"], filter_disparity(pick, z["left"], width))
        np.testing.assert_array_equal(z["um"], width)
