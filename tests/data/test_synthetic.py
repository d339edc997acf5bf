"""Tests of the synthetic stereo generator: exact ground truth, occlusion, determinism,
generator versions and the version-2 scene features."""

from __future__ import annotations

import hashlib
import importlib.util

import numpy as np
import pytest

from deeppruner.data import SceneFlow, SyntheticStereo, generate_pair, open_dataset
from deeppruner.data import synthetic as synth
from deeppruner.data.synthetic import v2 as synth_v2
from deeppruner.data import textures
from deeppruner.data.synthetic import SyntheticConfig, write_sceneflow_layout
from deeppruner.data.synthetic.geometry import _Surface
from deeppruner.data.synthetic.v1 import _scene
from deeppruner.errors import DeepPrunerInputError

V1 = {"version": 1}


def _warp_right_to_left(right: np.ndarray, disp: np.ndarray) -> np.ndarray:
    h, w = disp.shape
    xr = np.arange(w)[None, :] - disp
    x0 = np.floor(xr).astype(int)
    f = (xr - x0)[..., None]
    rows = np.arange(h)[:, None]
    r = right.astype(np.float64)
    return (1 - f) * r[rows, np.clip(x0, 0, w - 1)] + f * r[rows, np.clip(x0 + 1, 0, w - 1)]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ground_truth_warps_right_onto_left(seed):
    s = generate_pair(seed, size=(96, 160), photometric=False, **V1)
    assert s.left.dtype == np.uint8 and s.left.shape == (96, 160, 3)
    assert s.disparity.dtype == np.float32 and s.valid.all()
    noc = s.extra["noc"]
    assert noc.mean() > 0.5 and s.extra["occluded"].any()
    err = np.abs(_warp_right_to_left(s.right, s.disparity) - s.left).mean(axis=2)
    assert err[noc].mean() < 1.5
    assert np.median(err[noc]) < 1.0
    # the same check with a disparity off by one pixel is far worse
    off = np.abs(_warp_right_to_left(s.right, s.disparity + 1.0) - s.left).mean(axis=2)
    assert off[noc].mean() > 3 * err[noc].mean()


def test_occluded_pixels_do_not_match():
    s = generate_pair(7, size=(96, 160), photometric=False, **V1)
    occ = s.extra["occluded"]
    h, w = s.disparity.shape
    inside = occ & (np.arange(w)[None, :] - s.disparity >= 0)  # covered, not out of view
    err = np.abs(_warp_right_to_left(s.right, s.disparity) - s.left).mean(axis=2)
    assert inside.any() and err[inside].mean() > 4 * err[s.extra["noc"]].mean()


def test_right_view_solution_is_exact():
    rng = np.random.default_rng(3)
    cfg = SyntheticConfig(height=64, width=128, curved_fraction=1.0, photo_textures=False)
    surfaces = _scene(rng, cfg)
    curved = [s for s in surfaces if isinstance(s, _Surface) and s.bump is not None]
    assert curved
    xr = rng.uniform(-20, 140, 500)
    y = rng.integers(0, 64, 500).astype(np.float64)
    for s in surfaces:
        x = s.source_x(xr, y)
        np.testing.assert_allclose(x - s.disparity(x, y), xr, atol=1e-6)


def test_determinism_and_photometric_switch():
    a = generate_pair(11, size=(48, 64), **V1)
    b = generate_pair(11, size=(48, 64), **V1)
    c = generate_pair(12, size=(48, 64), **V1)
    assert np.array_equal(a.left, b.left) and np.array_equal(a.right, b.right)
    assert np.array_equal(a.disparity, b.disparity)
    assert not np.array_equal(a.left, c.left)
    plain = generate_pair(11, size=(48, 64), photometric=False, **V1)
    assert np.array_equal(plain.disparity, a.disparity)  # geometry unchanged
    assert not np.array_equal(plain.right, a.right)
    ds = SyntheticStereo(3, (40, 56), seed=5)
    assert len(ds) == 3 and np.array_equal(ds[2].left, SyntheticStereo(3, (40, 56), 5)[2].left)


def test_sizes_max_disp_and_procedural_only():
    s = generate_pair(0, size=(33, 75), max_disp=20.0, photo_textures=False, **V1)
    assert s.left.shape == (33, 75, 3)
    assert 0.5 <= s.disparity.min() and s.disparity.max() <= 20.0 + 1e-4
    with pytest.raises(DeepPrunerInputError):
        generate_pair(0, size=(4, 4))


def test_sceneflow_layout_round_trip(tmp_path):
    write_sceneflow_layout(tmp_path, 3, (40, 64), seed=2)
    ds = SceneFlow(tmp_path)
    assert len(ds) == 3 and len(SceneFlow(tmp_path, "train")) == 3
    src = SyntheticStereo(3, (40, 64), seed=2)
    for i in range(3):
        a, b = ds[i], src[i]
        assert np.array_equal(a.left, b.left) and np.array_equal(a.right, b.right)
        assert a.disparity.tobytes() == b.disparity.tobytes()
        assert np.array_equal(a.extra["noc"], b.extra["noc"])
    assert len(open_dataset("synthetic", tmp_path)) == 3
    assert len(open_dataset("synthetic", None, count=2, size=(32, 48))) == 2


# ------------------------------------------------------------------ versions, texture sources

def _md5(*arrays: np.ndarray) -> list[str]:
    return [hashlib.md5(np.ascontiguousarray(a).tobytes()).hexdigest() for a in arrays]


def _hide_matplotlib(monkeypatch) -> None:
    """Make matplotlib look uninstalled to the texture loader (cached photos are dropped)."""
    real = importlib.util.find_spec

    def fake(name, *args, **kwargs):
        return None if name.split(".")[0] == "matplotlib" else real(name, *args, **kwargs)

    monkeypatch.setattr(textures.importlib.util, "find_spec", fake)
    textures.photo_set.cache_clear()


@pytest.fixture
def no_matplotlib(monkeypatch):
    _hide_matplotlib(monkeypatch)
    yield
    textures.photo_set.cache_clear()


def test_version1_reproduces_earlier_data_bit_for_bit():
    # md5 of (left, right, disparity, occluded) made by the generator before versions existed
    # (commit 82c70fe, matplotlib installed); version 1 must keep producing exactly these.
    s = generate_pair(0, size=(96, 160), **V1)
    assert _md5(s.left, s.right, s.disparity, s.extra["occluded"]) == [
        "f8b94682857489869489a8426d91806d", "ea863073cffc883212ef73d962c942b5",
        "6d62cbef92a543be6b9843f7104cb28d", "710cc08212fe2fe1efa937e99b773f4c"]
    s = generate_pair(0, size=(96, 160), photo_textures=False, **V1)
    assert _md5(s.disparity)[0] == "dfa126cd269532732621498d9fba3f3e"


def test_missing_matplotlib_is_an_error_never_different_data(no_matplotlib):
    with pytest.raises(DeepPrunerInputError, match="pip install matplotlib") as err:
        generate_pair(0, size=(48, 64), **V1)
    assert "\n" not in str(err.value)
    with pytest.raises(DeepPrunerInputError, match="pip install matplotlib"):
        generate_pair(0, size=(48, 64))  # version 2 default sources include matplotlib
    # Procedural-only version 1 needs nothing and equals what it always gave.
    s = generate_pair(0, size=(96, 160), photo_textures=False, **V1)
    assert _md5(s.disparity)[0] == "dfa126cd269532732621498d9fba3f3e"


def test_version2_geometry_does_not_depend_on_textures(monkeypatch):
    # The version-1 bug: a photo draw shifted the geometry stream, so the ground truth
    # depended on whether matplotlib was installed.  In version 2 the default pair (with
    # matplotlib photos) and a pair made with matplotlib "uninstalled" and another texture
    # source have bit-identical ground truth; the same config gives identical images.
    with_photos = generate_pair(3, size=(96, 160))
    plain = generate_pair(5, size=(64, 128), texture_sources=())
    _hide_matplotlib(monkeypatch)
    try:
        without = generate_pair(3, size=(96, 160), texture_sources=())
        plain_again = generate_pair(5, size=(64, 128), texture_sources=())
    finally:
        textures.photo_set.cache_clear()
    assert without.disparity.tobytes() == with_photos.disparity.tobytes()
    assert np.array_equal(without.extra["occluded"], with_photos.extra["occluded"])
    assert not np.array_equal(without.left, with_photos.left)  # textures did change
    assert np.array_equal(plain.left, plain_again.left)
    assert np.array_equal(plain.right, plain_again.right)
    assert plain.disparity.tobytes() == plain_again.disparity.tobytes()


def test_version2_ground_truth_independent_of_appearance_switches():
    base = generate_pair(3, size=(96, 160))
    for change in ({"photo_textures": False}, {"texture_sources": ()},
                   {"low_texture_planes": False}, {"repeated_patterns": False},
                   {"photometric": False}, {"blur_sigma": 0.0}, {"vertical_shift": 0.0},
                   {"photo_fraction": 1.0}):
        other = generate_pair(3, size=(96, 160), **change)
        assert other.disparity.tobytes() == base.disparity.tobytes(), change
        assert np.array_equal(other.extra["occluded"], base.extra["occluded"]), change


def test_version_field_and_dataset_plumbing():
    assert SyntheticConfig().version == synth.LATEST_VERSION == 2
    assert SyntheticStereo(2, (32, 48), seed=0, version=1).config.version == 1
    assert open_dataset("synthetic", None, count=2, size=(32, 48), version=1).config.version == 1
    v1 = SyntheticStereo(2, (48, 64), version=1)[0]
    assert v1.disparity.tobytes() == generate_pair((0, 0), (48, 64), **V1).disparity.tobytes()
    with pytest.raises(DeepPrunerInputError, match="version"):
        generate_pair(0, size=(32, 48), version=3)
    with pytest.raises(DeepPrunerInputError, match="unknown texture source"):
        generate_pair(0, size=(32, 48), texture_sources=("nope",))
    with pytest.raises(DeepPrunerInputError, match="unknown option"):
        generate_pair(0, size=(32, 48), colour="red")


def test_heldout_v1_set_still_generates():
    data = SyntheticStereo(count=20, size=(256, 512), seed=0, version=1)
    s = data[19]
    assert len(data) == 20 and s.left.shape == (256, 512, 3) and s.valid.all()
    assert 0.5 <= s.disparity.min() and s.disparity.max() <= 128 + 1e-3


def test_texture_dirs(tmp_path):
    from PIL import Image

    rng = np.random.default_rng(0)
    for i in range(2):
        Image.fromarray(rng.integers(0, 255, (80, 120, 3), dtype=np.uint8)).save(
            tmp_path / f"photo{i}.png")
    (tmp_path / "notes.txt").write_text("not an image")
    photos = textures.photo_set((), (str(tmp_path),))
    assert len(photos) == 2 and photos[0].shape == (80, 120, 3)
    s = generate_pair(1, size=(48, 64), texture_sources=(), texture_dirs=str(tmp_path),
                      photo_fraction=1.0)
    assert s.left.shape == (48, 64, 3)
    with pytest.raises(DeepPrunerInputError, match="does not exist"):
        generate_pair(1, size=(48, 64), texture_dirs=(str(tmp_path / "missing"),))
    (tmp_path / "empty").mkdir()
    with pytest.raises(DeepPrunerInputError, match="no images"):
        generate_pair(1, size=(48, 64), texture_dirs=(str(tmp_path / "empty"),))


@pytest.mark.skipif(importlib.util.find_spec("skimage") is None, reason="scikit-image absent")
def test_skimage_photos_load_offline():
    photos = textures.photo_set(("skimage",))
    assert len(photos) == len(textures.PHOTO_SOURCES["skimage"][2])
    assert all(p.ndim == 3 and p.shape[2] == 3 and min(p.shape[:2]) >= 64 for p in photos)
    s = generate_pair(2, size=(48, 64), texture_sources=("matplotlib", "skimage"))
    assert s.left.dtype == np.uint8


# --------------------------------------------------------------------------- version 2 features

@pytest.mark.parametrize("seed", [0, 1, 2])
def test_version2_ground_truth_warps_right_onto_left(seed):
    cfg = SyntheticConfig().clean()
    s = generate_pair(seed, size=(128, 256), config=cfg)
    noc = s.extra["noc"]
    assert noc.mean() > 0.5 and s.extra["occluded"].any()
    err = np.abs(_warp_right_to_left(s.right, s.disparity) - s.left).mean(axis=2)
    assert err[noc].mean() < 1.5
    off = np.abs(_warp_right_to_left(s.right, s.disparity + 1.0) - s.left).mean(axis=2)
    assert off[noc].mean() > 2 * err[noc].mean()


def test_version2_determinism_and_ranges():
    a, b = generate_pair(4, size=(96, 160)), generate_pair(4, size=(96, 160))
    c = generate_pair(5, size=(96, 160))
    for key in ("left", "right", "disparity"):
        assert np.array_equal(getattr(a, key), getattr(b, key))
        assert not np.array_equal(getattr(a, key), getattr(c, key))
    assert a.extra["vertical_shift"] == b.extra["vertical_shift"]
    for s in (a, c):
        assert s.left.dtype == s.right.dtype == np.uint8 and s.valid.all()
        assert s.disparity.dtype == np.float32 and np.isfinite(s.disparity).all()
        assert 0.5 <= s.disparity.min() and s.disparity.max() <= 40 + 1e-3
        assert abs(s.extra["vertical_shift"]) <= 0.5
        for key in ("occluded", "noc", "thin", "low_texture"):
            assert s.extra[key].shape == s.disparity.shape and s.extra[key].dtype == bool


def test_indoor_disparity_distribution():
    disp = np.concatenate([generate_pair(i, size=(256, 512), photo_textures=False,
                                         photometric=False).disparity.ravel() for i in range(4)])
    share = ((disp >= 10) & (disp <= 120)).mean()
    assert share > 0.8, share
    assert np.percentile(disp, 99) > 60  # near objects exist


def test_thin_structures():
    on = [generate_pair(i, size=(128, 256)) for i in range(3)]
    assert all(s.extra["thin"].any() for s in on)
    assert all(s.extra["thin"].mean() < 0.1 for s in on)
    # Thin: a thin-mask pixel's horizontal or vertical run is a few pixels long.
    for s in on:
        mask = s.extra["thin"]
        eroded = mask[3:-3, 3:-3] & mask[:-6, 3:-3] & mask[6:, 3:-3] \
            & mask[3:-3, :-6] & mask[3:-3, 6:]
        assert eroded.mean() < 0.3 * mask.mean()
    for i, s in enumerate(on):
        off = generate_pair(i, size=(128, 256), thin_structures=False)
        assert not off.extra["thin"].any()
        keep = ~s.extra["thin"]  # removing them changes only the pixels they covered
        assert np.array_equal(off.disparity[keep], s.disparity[keep])


def test_low_texture_planes():
    def grad_energy(img: np.ndarray) -> np.ndarray:
        g = img.astype(np.float32).mean(axis=2)
        gx = np.zeros_like(g)
        gx[:, 1:-1] = np.abs(g[:, 2:] - g[:, :-2])
        return gx

    low_seen = False
    for i in range(4):
        s = generate_pair(i, size=(128, 256), config=SyntheticConfig().clean())
        low = s.extra["low_texture"]
        if low.sum() > 500 and (~low).sum() > 500:
            low_seen = True
            e = grad_energy(s.left)
            inner = low & np.roll(low, 2, 1) & np.roll(low, -2, 1)  # away from edges
            assert e[inner].mean() < 0.25 * e[~low].mean()
        off = generate_pair(i, size=(128, 256), low_texture_planes=False)
        assert not off.extra["low_texture"].any()
    assert low_seen


def test_repeated_patterns(monkeypatch):
    rng = np.random.default_rng(0)
    for _ in range(4):
        tex = synth_v2._periodic_texture(rng, 64, 128).mean(axis=2)
        power = np.abs(np.fft.rfft2(tex - tex.mean())) ** 2
        assert power.max() > 0.04 * power.sum()  # energy concentrated at a few frequencies
    calls = []
    real = synth_v2._periodic_texture
    monkeypatch.setattr(synth_v2, "_periodic_texture",
                        lambda *a: calls.append(1) or real(*a))
    for i in range(4):
        generate_pair(i, size=(48, 64), repeated_patterns=False)
    assert not calls
    for i in range(4):
        generate_pair(i, size=(48, 64))
    assert calls


def test_vertical_shift_and_blur_degrade_only_the_images():
    clean = SyntheticConfig().clean()
    base = generate_pair(6, size=(96, 160), config=clean)
    shifted = generate_pair(6, size=(96, 160), config=clean, vertical_shift=0.5)
    dy = shifted.extra["vertical_shift"]
    assert 0 < abs(dy) <= 0.5 and base.extra["vertical_shift"] == 0.0
    assert np.array_equal(shifted.left, base.left)
    assert not np.array_equal(shifted.right, base.right)
    assert shifted.disparity.tobytes() == base.disparity.tobytes()
    expect = synth_v2._shift_rows(base.right.astype(np.float32), dy)
    assert np.abs(expect - shifted.right).max() <= 1.0  # a pure row resampling of the right view
    blurred = generate_pair(6, size=(96, 160), config=clean, blur_sigma=1.5)
    def energy(img):
        return np.abs(np.diff(img.astype(np.float32), axis=1)).mean()
    assert energy(blurred.left) + energy(blurred.right) < energy(base.left) + energy(base.right)
    assert blurred.disparity.tobytes() == base.disparity.tobytes()


def test_version2_photometric_differs_between_views():
    clean = SyntheticConfig().clean()
    base = generate_pair(8, size=(96, 160), config=clean)
    lit = generate_pair(8, size=(96, 160), config=clean, photometric=True)
    ratio_l = lit.left.astype(np.float32).mean() / base.left.astype(np.float32).mean()
    ratio_r = lit.right.astype(np.float32).mean() / base.right.astype(np.float32).mean()
    assert abs(ratio_l - ratio_r) > 1e-3  # different exposure per view
    assert not np.array_equal(lit.left, base.left)


def test_generator_options_are_typed_and_checked():
    from deeppruner.data.synthetic import check_options, parse_options

    opts = parse_options(["thin_structures=false", "blur_sigma=0", "max_objects= 5", "max_disp=none",
                          "photometric=ON"])
    assert opts == {"thin_structures": False, "blur_sigma": 0.0, "max_objects": 5, "max_disp": None,
                    "photometric": True}
    assert type(opts["blur_sigma"]) is float and type(opts["max_objects"]) is int
    assert check_options({"thin_structures": "off", "noise_std": 1}) == {"thin_structures": False, "noise_std": 1.0}
    # The dict applies to the generator as it is (no second conversion).
    assert SyntheticStereo(1, (64, 128), **opts).config.thin_structures is False
    for bad, message in [(["thin_structures=maybe"], "thin_structures: expected true or false"),
                         (["max_objects=2.5"], "max_objects: expected an integer"),
                         (["blur_sigma=nan"], "blur_sigma: expected a finite number"),
                         (["blur_sigma=-1"], "blur_sigma: must be >= 0"),
                         (["blur=1"], "unknown synthetic option 'blur'"),
                         (["version=1"], "version: set by its own option"),
                         (["thin_structures"], "expected KEY=VALUE")]:
        with pytest.raises(DeepPrunerInputError, match=message):
            parse_options(bad)
    with pytest.raises(DeepPrunerInputError, match="expected true or false"):
        check_options({"low_texture_planes": 1})
