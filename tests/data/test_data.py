"""Tests of the dataset readers on tiny files written in each benchmark's layout."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from deeppruner.data import (ETH3D, KittiCombined, Kitti2012, Kitti2015, Middlebury, SceneFlow,
                             StereoTorchDataset, open_dataset)
from deeppruner.data.base import StereoDataset, StereoSample
from deeppruner.errors import DeepPrunerInputError
from deeppruner.io import write_image, write_kitti_disparity, write_pfm

H, W = 6, 8


def _img(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (H, W, 3), dtype=np.uint8)


def _disp(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(1, 20, (H, W)).astype(np.float32)


def _write(path: Path, kind: str, seed: int = 0, array=None) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if kind == "img":
        write_image(path, _img(seed) if array is None else array)
    elif kind == "pfm":
        write_pfm(path, _disp(seed) if array is None else array)
    else:
        write_kitti_disparity(path, np.round(_disp(seed) * 256) / 256 if array is None else array)


# --------------------------------------------------------------------------- SceneFlow

def _sceneflow(root: Path) -> None:
    scenes = {
        "FlyingThings3D": ["TRAIN/A/0000", "TRAIN/B/0001", "TEST/A/0000"],
        "Driving": ["15mm_focallength/scene_forwards/fast"],
        "Monkaa": ["eating_x2"],
    }
    for subset, rels in scenes.items():
        for k, rel in enumerate(rels):
            for frame in ("0006", "0007"):
                base = root / subset
                _write(base / "frames_cleanpass" / rel / "left" / f"{frame}.png", "img", k)
                _write(base / "frames_cleanpass" / rel / "right" / f"{frame}.png", "img", k + 1)
                _write(base / "frames_finalpass" / rel / "left" / f"{frame}.png", "img", k)
                _write(base / "frames_finalpass" / rel / "right" / f"{frame}.png", "img", k + 1)
                _write(base / "disparity" / rel / "left" / f"{frame}.pfm", "pfm", k)


def test_sceneflow_splits_and_samples(tmp_path):
    _sceneflow(tmp_path)
    all_ = SceneFlow(tmp_path)
    assert len(all_) == 10
    train, test = SceneFlow(tmp_path, "train"), SceneFlow(tmp_path, "test", pass_name="final")
    assert len(train) == 8 and len(test) == 2
    assert all("TEST" in test[i].name for i in range(len(test)))
    s = train[0]
    assert isinstance(s, StereoSample)
    assert s.left.shape == (H, W, 3) and s.left.dtype == np.uint8
    assert s.disparity.dtype == np.float32 and s.valid.all()
    np.testing.assert_array_equal(s.disparity, _disp(0))
    # one subset folder on its own works as a root too
    assert len(SceneFlow(tmp_path / "Monkaa")) == 2
    assert len(open_dataset("sceneflow", tmp_path, "test")) == 2
    with pytest.raises(DeepPrunerInputError, match="unknown split"):
        SceneFlow(tmp_path, "val")


def test_sceneflow_missing_and_corrupt(tmp_path):
    _sceneflow(tmp_path)
    rel = tmp_path / "Monkaa" / "frames_cleanpass" / "eating_x2"
    (rel / "right" / "0006.png").unlink()
    (rel / "left" / "0007.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    ds = SceneFlow(tmp_path / "Monkaa")
    with pytest.raises(DeepPrunerInputError, match="0006.png: file not found"):
        ds[0]
    with pytest.raises(DeepPrunerInputError, match="0007.png: not a readable image"):
        ds[1]
    with pytest.raises(DeepPrunerInputError, match="not a SceneFlow folder"):
        SceneFlow(tmp_path / "Monkaa" / "disparity")
    with pytest.raises(DeepPrunerInputError, match="folder not found"):
        SceneFlow(tmp_path / "nope")


# --------------------------------------------------------------------------- KITTI

def _kitti(root: Path, year: int, ids=(0, 1, 159, 160, 193)) -> None:
    names = (("colored_0", "colored_1", "disp_occ", "disp_noc") if year == 2012 else
             ("image_2", "image_3", "disp_occ_0", "disp_noc_0"))
    for i in ids:
        frame = f"{i:06d}_10.png"
        _write(root / "training" / names[0] / frame, "img", i)
        _write(root / "training" / names[1] / frame, "img", i + 1)
        occ = np.round(_disp(i) * 256) / 256
        occ[0, 0] = 0  # no ground truth here
        _write(root / "training" / names[2] / frame, "png", array=occ)
        noc = occ.copy()
        noc[1, :] = 0  # "occluded" row
        _write(root / "training" / names[3] / frame, "png", array=noc)
        # the _11 frame of the sequence is not a reference frame and must be ignored
        _write(root / "training" / names[0] / f"{i:06d}_11.png", "img", i)
        if year == 2015:
            obj = np.zeros((H, W), np.uint8)
            obj[:, :3] = 2
            _write(root / "training" / "obj_map" / frame, "img", array=obj)


def test_kitti2015_sample_and_split(tmp_path):
    _kitti(tmp_path, 2015, ids=(0, 1, 159, 160, 199))
    ds = Kitti2015(tmp_path)
    assert [ds.items[i] for i in range(len(ds))] == ["000000", "000001", "000159", "000160",
                                                    "000199"]
    assert Kitti2015(tmp_path, "train").items == ["000000", "000001", "000159"]
    assert Kitti2015(tmp_path / "training", "val").items == ["000160", "000199"]
    s = ds[2]
    assert s.name == "000159"
    assert not s.valid[0, 0] and s.valid.sum() == H * W - 1
    expect = np.round(_disp(159) * 256) / 256
    np.testing.assert_allclose(s.disparity[s.valid], expect[s.valid], atol=1e-6)
    assert s.extra["noc"].sum() == H * W - 1 - W
    assert s.extra["fg"][:, :3].all() and not s.extra["fg"][:, 3:].any()


def test_kitti2012_and_combined(tmp_path):
    _kitti(tmp_path / "kitti2012", 2012)
    _kitti(tmp_path / "kitti2015", 2015, ids=(5, 6))
    k12 = open_dataset("kitti2012", tmp_path / "kitti2012", "val")
    assert k12.items == ["000160", "000193"]
    assert "fg" not in k12[0].extra and "noc" in k12[0].extra
    combined = open_dataset("kitti2015", tmp_path, "combined")
    assert isinstance(combined, KittiCombined) and len(combined) == 7
    assert [combined[i].extra["year"] for i in range(7)] == [2012] * 5 + [2015] * 2
    with pytest.raises(DeepPrunerInputError, match="not a KITTI 2015 folder"):
        Kitti2015(tmp_path / "kitti2012")
    with pytest.raises(DeepPrunerInputError, match="KITTI 2012"):
        KittiCombined(tmp_path / "kitti2015")


def test_kitti_missing_disparity_and_corrupt(tmp_path):
    _kitti(tmp_path, 2012, ids=(0, 1))
    (tmp_path / "training" / "disp_occ" / "000000_10.png").unlink()
    (tmp_path / "training" / "colored_1" / "000001_10.png").write_bytes(b"")
    ds = Kitti2012(tmp_path)
    with pytest.raises(DeepPrunerInputError, match="000000_10.png: KITTI disparity not found"):
        ds[0]
    with pytest.raises(DeepPrunerInputError, match="000001_10.png: not a readable image"):
        ds[1]
    with pytest.raises(IndexError):
        ds[2]


# --------------------------------------------------------------------------- Middlebury/ETH3D

def test_middlebury(tmp_path):
    for k, scene in enumerate(("Adirondack-perfect", "Piano-perfect")):
        d = _disp(k)
        d[0, 0] = np.inf
        _write(tmp_path / scene / "im0.png", "img", k)
        _write(tmp_path / scene / "im1.png", "img", k + 1)
        _write(tmp_path / scene / "disp0.pfm", "pfm", array=d)
        (tmp_path / scene / "calib.txt").write_text(
            "cam0=[3997.684 0 1176.728; 0 3997.684 1011.728; 0 0 1]\ndoffs=131.111\n"
            "baseline=193.001\nwidth=8\nheight=6\nndisp=290\nisint=0\n")
    ds = open_dataset("middlebury", tmp_path)
    assert len(ds) == 2
    s = ds[0]
    assert s.name == "Adirondack-perfect" and s.extra["ndisp"] == 290
    assert s.extra["calib"]["baseline"] == "193.001"
    assert not s.valid[0, 0] and s.valid.sum() == H * W - 1
    assert np.isfinite(s.disparity).all()
    assert len(Middlebury(tmp_path / "Piano-perfect")) == 1  # a scene folder as root
    (tmp_path / "Piano-perfect" / "disp0.pfm").unlink()
    with pytest.raises(DeepPrunerInputError, match="disp0.pfm"):
        ds[1]
    (tmp_path / "empty").mkdir()
    with pytest.raises(DeepPrunerInputError, match="no Middlebury scene"):
        Middlebury(tmp_path / "empty")


def test_eth3d_separate_ground_truth(tmp_path):
    train, gt = tmp_path / "two_view_training", tmp_path / "two_view_training_gt"
    d = _disp(3)
    d[2, 2] = np.inf
    mask = np.full((H, W), 255, np.uint8)
    mask[0, :] = 128  # occluded
    mask[5, 0] = 0
    for scene in ("delivery_area_1l", "electro_1l"):
        _write(train / scene / "im0.png", "img", 1)
        _write(train / scene / "im1.png", "img", 2)
        _write(gt / scene / "disp0GT.pfm", "pfm", array=d)
        _write(gt / scene / "mask0nocc.png", "img", array=mask)
    ds = ETH3D(train)  # finds the sibling two_view_training_gt
    assert len(ds) == 2
    s = ds[1]
    assert s.name == "electro_1l" and s.valid.sum() == H * W - 1
    assert s.extra["noc"].sum() == H * W - 1 - W - 1
    assert len(open_dataset("eth3d", train, gt_root=gt)) == 2
    (gt / "electro_1l" / "disp0GT.pfm").write_bytes(b"Pf\n8 6\n-1.0\n")
    with pytest.raises(DeepPrunerInputError, match="truncated"):
        ds[1]


def test_open_dataset_errors(tmp_path):
    with pytest.raises(DeepPrunerInputError, match="unknown dataset"):
        open_dataset("nope", tmp_path)
    with pytest.raises(DeepPrunerInputError, match="root folder is required"):
        open_dataset("kitti2015", None)


# --------------------------------------------------------------------------- torch adapter

class _Tiny(StereoDataset):
    def __init__(self, h: int, w: int):
        super().__init__()
        self.items = [0]
        self.h, self.w = h, w

    def load(self, index: int) -> StereoSample:
        rng = np.random.default_rng(0)
        img = rng.integers(0, 256, (self.h, self.w, 3), dtype=np.uint8)
        disp = rng.uniform(0, 10, (self.h, self.w)).astype(np.float32)
        return StereoSample(img, img.copy(), disp, np.ones((self.h, self.w), bool), "t",
                            {"noc": np.ones((self.h, self.w), bool)})


def _window_offsets(source: np.ndarray, window: np.ndarray) -> list[tuple[int, int]]:
    """Every (y, x) at which ``window`` equals ``source[y:y + h, x:x + w]`` (h x w: its shape)."""
    h, w = window.shape
    return [(y, x) for y in range(source.shape[0] - h + 1) for x in range(source.shape[1] - w + 1)
            if np.array_equal(source[y:y + h, x:x + w], window)]


def test_torch_adapter_crop_normalise_and_pad():
    torch.manual_seed(0)
    source = _Tiny(40, 50)[0]
    ds = StereoTorchDataset(_Tiny(40, 50), crop_size=(16, 24), augment=False)
    seen = set()
    for _ in range(6):
        item = ds[0]
        assert item["left"].shape == (3, 16, 24) and item["valid"].dtype == torch.bool
        assert torch.equal(item["left"], item["right"])  # no augmentation: views identical
        # The crop is one window of the source, the same window for every array.
        disp = item["disparity"].numpy()
        where = _window_offsets(source.disparity, disp)
        assert len(where) == 1
        y, x = where[0]
        seen.add((y, x))
        window = np.s_[y:y + 16, x:x + 24]
        expected_left = (source.left[window] / 255.0 - np.array([0.485, 0.456, 0.406])) / np.array([0.229, 0.224, 0.225])
        np.testing.assert_allclose(item["left"].permute(1, 2, 0).numpy(), expected_left, atol=1e-5)
        assert item["valid"].all() and torch.equal(item["noc"], item["valid"])
    assert len(seen) > 1  # random crops, not always the corner
    full = StereoTorchDataset(_Tiny(40, 50), crop_size=None, augment=False)[0]
    np.testing.assert_array_equal(full["disparity"].numpy(), source.disparity)
    tiny = _Tiny(10, 12)[0]
    padded = StereoTorchDataset(_Tiny(10, 12), crop_size=(16, 24), augment=False)[0]
    assert padded["left"].shape == (3, 16, 24)
    # Bottom and right zero padding: data kept top-left, padded pixels invalid with disparity 0.
    np.testing.assert_array_equal(padded["disparity"][:10, :12].numpy(), tiny.disparity)
    assert not padded["disparity"][10:].any() and not padded["disparity"][:, 12:].any()
    assert not padded["valid"][10:].any() and not padded["valid"][:, 12:].any()
    assert padded["valid"][:10, :12].all()
    zero = torch.tensor([-0.485 / 0.229, -0.456 / 0.224, -0.406 / 0.225]).view(3, 1, 1)
    assert torch.allclose(padded["left"][:, 10:], zero.expand(3, 6, 24), atol=1e-6)


def test_torch_adapter_augmentation_and_loader():
    torch.manual_seed(1)
    ds = StereoTorchDataset(_Tiny(40, 50), crop_size=(32, 32), max_disp=5.0)
    items = [ds[0] for _ in range(4)]
    assert any(not torch.equal(i["left"], i["right"]) for i in items)  # jitter per view
    assert all(float(i["disparity"][i["valid"]].max()) < 5.0 for i in items)
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=1)))
    assert batch["left"].shape == (1, 3, 32, 32)


def test_combined_kitti_names_keep_their_source(tmp_path):
    """KITTI 2012 and 2015 both have 000000: the combined set's names must stay distinct."""
    _kitti(tmp_path / "kitti2012", 2012, ids=(0, 1))
    _kitti(tmp_path / "kitti2015", 2015, ids=(0, 1))
    combined = open_dataset("kitti2012", tmp_path, "combined")
    names = [combined[i].name for i in range(len(combined))]
    assert names == ["kitti2012/000000", "kitti2012/000001", "kitti2015/000000", "kitti2015/000001"]
    assert combined[0].name == "kitti2012/000000"  # reading twice does not prefix twice


@pytest.mark.parametrize("which", ["disp_noc_0", "obj_map", "disp_occ_0"])
def test_kitti_ground_truth_of_another_size_is_one_line(tmp_path, which):
    _kitti(tmp_path, 2015, ids=(0,))
    path = tmp_path / "training" / which / "000000_10.png"
    if which == "obj_map":
        write_image(path, np.zeros((H + 1, W), np.uint8))
    else:
        write_kitti_disparity(path, np.ones((H + 1, W), np.float32))
    with pytest.raises(DeepPrunerInputError) as info:
        Kitti2015(tmp_path)[0]
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"{path}: ground truth is {W}x{H + 1} but its image 000000_10.png")


class _Given(StereoDataset):
    """One sample made of the arrays given (left == right unless ``right`` is passed)."""

    def __init__(self, left, disparity, valid, right=None):
        super().__init__()
        self.items = [0]
        self.arrays = (left, left.copy() if right is None else right, disparity, valid)

    def load(self, index: int) -> StereoSample:
        left, right, disp, valid = self.arrays
        return StereoSample(left, right, disp, valid, "given")


def test_torch_adapter_crop_reaches_every_offset_and_no_other():
    """A 18x26 image cropped to 16x24 has 3 x 3 windows: all of them are drawn, none past the edge."""
    torch.manual_seed(3)
    source = _Tiny(18, 26)[0]
    ds = StereoTorchDataset(_Tiny(18, 26), crop_size=(16, 24), augment=False)
    seen = set()
    for _ in range(80):
        item = ds[0]
        disp = item["disparity"].numpy()
        assert disp.shape == (16, 24) and item["valid"].all()  # never a padded (short) window
        where = _window_offsets(source.disparity, disp)  # 3 x 3 candidate offsets
        assert len(where) == 1
        seen.add(where[0])
    assert seen == {(y, x) for y in range(3) for x in range(3)}


@pytest.mark.parametrize("size", [(10, 50), (40, 12)])
def test_torch_adapter_pads_an_image_short_in_one_direction(size):
    """Shorter than the crop in height only (or width only): cropped one way, padded the other."""
    h, w = size
    torch.manual_seed(0)
    source = _Tiny(h, w)[0]
    item = StereoTorchDataset(_Tiny(h, w), crop_size=(16, 24), augment=False)[0]
    assert item["left"].shape == (3, 16, 24) and item["disparity"].shape == (16, 24)
    assert item["valid"].shape == (16, 24) and item["noc"].shape == (16, 24)
    kh, kw = min(h, 16), min(w, 24)  # the part of the window that holds data
    assert item["valid"][:kh, :kw].all() and not item["valid"][kh:].any() and not item["valid"][:, kw:].any()
    disp = item["disparity"].numpy()
    assert len(_window_offsets(source.disparity, disp[:kh, :kw])) == 1
    assert not disp[kh:].any() and not disp[:, kw:].any()


def test_torch_adapter_valid_excludes_zero_non_finite_and_max_disp():
    """Ground truth 0, NaN, inf and >= max_disp is invalid (disparity 0) even where the reader says valid."""
    disp = np.array([[0.0, 0.5, np.nan, np.inf], [3.0, 4.999, 5.0, 7.0]], np.float32)
    left = np.zeros((2, 4, 3), np.uint8)
    base = _Given(left, disp, np.ones((2, 4), bool))
    item = StereoTorchDataset(base, crop_size=None, augment=False, max_disp=5.0)[0]
    assert item["valid"].tolist() == [[False, True, False, False], [True, True, False, False]]
    np.testing.assert_array_equal(item["disparity"].numpy(), np.array([[0, 0.5, 0, 0], [3.0, 4.999, 0, 0]], np.float32))
    no_cap = StereoTorchDataset(base, crop_size=None, augment=False)[0]
    assert no_cap["valid"].tolist() == [[False, True, False, False], [True, True, True, True]]


def test_torch_adapter_occludes_about_half_of_the_right_views_with_a_mean_rectangle():
    """occlusion_patch alone: about half the items get one rectangle of the right view set to its mean."""
    torch.manual_seed(4)
    rng = np.random.default_rng(7)
    img = rng.integers(0, 256, (32, 48, 3), dtype=np.uint8)
    base = _Given(img, np.ones((32, 48), np.float32), np.ones((32, 48), bool))
    ds = StereoTorchDataset(base, crop_size=None, color_jitter=False, occlusion_patch=True)
    mean = torch.from_numpy(img.reshape(-1, 3).mean(axis=0).astype(np.float32))
    expected = (mean / 255.0 - torch.tensor([0.485, 0.456, 0.406])) / torch.tensor([0.229, 0.224, 0.225])
    patched = 0
    for _ in range(40):
        item = ds[0]
        changed = (item["left"] != item["right"]).any(dim=0)
        if not changed.any():
            continue
        patched += 1
        rows, cols = torch.nonzero(changed.any(dim=1)), torch.nonzero(changed.any(dim=0))
        box = np.s_[:, int(rows.min()):int(rows.max()) + 1, int(cols.min()):int(cols.max()) + 1]
        inside = item["right"][box]
        # One rectangle of the mean colour (pixels already near the mean may not count as changed).
        assert torch.allclose(inside, expected.view(3, 1, 1).expand_as(inside), atol=1e-5)
    assert 10 <= patched <= 30, patched
