"""Vertical misalignment: the estimate, the row resampling and the correcting predictor."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from deeppruner import DeepPrunerInputError
from deeppruner.data import generate_pair
from deeppruner.inference.alignment import (AlignConfig, AlignedPredictor, MisalignmentWarning,
                                            estimate_vertical_misalignment, offset_field, resample_rows,
                                            with_alignment)
from deeppruner.inference.predictor import Predictor

SIZE = (128, 256)


@pytest.fixture(scope="module")
def pair():
    """A clean synthetic pair (no photometric change, no shift) and its true disparity."""
    s = generate_pair(3, size=SIZE, photometric=False, version=1)
    return s.left, s.right, np.where(s.valid, s.disparity, 0.0).astype(np.float32)


def _field(offset: float, slope_x: float = 0.0, slope_y: float = 0.0) -> np.ndarray:
    return offset_field(np.array([offset, slope_x, slope_y]), *SIZE)


def test_aligned_pair_reads_near_zero(pair):
    left, right, disparity = pair
    found = estimate_vertical_misalignment(left, right, disparity)
    assert found is not None and found.pixels > 10000
    assert found.max_abs < 0.1
    assert not found.significant(AlignConfig())


@pytest.mark.parametrize("offset", [-1.5, 0.7, 2.0])
def test_offset_recovered_with_the_true_disparity(pair, offset):
    left, right, disparity = pair
    # the right view's content moved down by `offset` rows: resampling at y - offset does that
    shifted = resample_rows(right, _field(-offset))
    found = estimate_vertical_misalignment(left, shifted, disparity, AlignConfig(model="offset"))
    assert found is not None
    assert found.offset == pytest.approx(offset, abs=0.08)
    assert found.slope_x == 0.0 and found.slope_y == 0.0
    assert found.significant(AlignConfig())


def test_rotation_recovered_by_the_affine_model(pair):
    left, right, disparity = pair
    shifted = resample_rows(right, _field(0.0, -2.0, 0.0))  # content +1 px at the right edge, -1 at the left
    found = estimate_vertical_misalignment(left, shifted, disparity)
    assert found is not None
    assert found.slope_x == pytest.approx(2.0, abs=0.2)
    assert abs(found.offset) < 0.1 and abs(found.slope_y) < 0.2
    assert found.max_abs == pytest.approx(1.0, abs=0.15)


def test_gain_and_offset_between_views_do_not_read_as_a_shift(pair):
    left, right, disparity = pair
    brighter = np.clip(right.astype(np.float32) * 1.25 + 15, 0, 255).astype(np.uint8)
    found = estimate_vertical_misalignment(left, brighter, disparity)
    assert found is not None and found.max_abs < 0.15


def test_flat_images_give_no_estimate():
    flat = np.full(SIZE + (3,), 128, np.uint8)
    assert estimate_vertical_misalignment(flat, flat, np.zeros(SIZE, np.float32)) is None


def test_estimate_refuses_mismatched_sizes(pair):
    left, right, disparity = pair
    with pytest.raises(ValueError, match="differ in size"):
        estimate_vertical_misalignment(left, right[:-1], disparity)


def test_resample_rows_identity_and_whole_rows(pair):
    _, right, _ = pair
    assert np.array_equal(resample_rows(right, np.zeros(SIZE, np.float32)), right)
    down = resample_rows(right, np.full(SIZE, 2.0, np.float32))  # row y takes row y + 2
    assert np.array_equal(down[:-2], right[2:])
    assert np.array_equal(down[-2:], np.repeat(right[-1:], 2, 0))  # border replicated


class _TruthPredictor(Predictor):
    """Returns the true disparity whatever the right image; records what it was given."""

    config = None

    def __init__(self, disparity: np.ndarray) -> None:
        self.disparity = disparity
        self.rights: list[np.ndarray] = []

    def predict(self, left_rgb, right_rgb, seed=0):
        self.rights.append(right_rgb)
        return self.disparity.copy(), np.ones_like(self.disparity)


def test_aligned_predictor_leaves_a_rectified_pair_alone(pair):
    left, right, disparity = pair
    base = _TruthPredictor(disparity)
    with warnings.catch_warnings():
        warnings.simplefilter("error", MisalignmentWarning)
        out, _ = AlignedPredictor(base).predict(left, right)
    assert len(base.rights) == 1 and np.array_equal(out, disparity)


def test_aligned_predictor_corrects_and_says_so(pair):
    left, right, disparity = pair
    shifted = resample_rows(right, _field(-1.2))
    base = _TruthPredictor(disparity)
    with pytest.warns(MisalignmentWarning, match=r"misaligned by 1\.\d px.*predicted again"):
        AlignedPredictor(base).predict(left, shifted)
    assert len(base.rights) >= 2
    # the second prediction saw the right image with its rows put back (up to rounding and borders)
    err_before = np.abs(shifted.astype(float) - right)[8:-8].mean()
    err_after = np.abs(base.rights[1].astype(float) - right)[8:-8].mean()
    assert err_after < 0.25 * err_before


def test_a_map_that_explains_nothing_is_left_alone():
    rng = np.random.default_rng(0)
    left, right = (rng.integers(0, 256, SIZE + (3,), dtype=np.uint8) for _ in range(2))  # unrelated views
    base = _TruthPredictor(rng.uniform(0, 40, SIZE).astype(np.float32))
    found = estimate_vertical_misalignment(left, right, base.disparity)
    assert found is not None and found.misfit > AlignConfig().max_misfit  # about sqrt(2)
    assert not found.significant(AlignConfig())
    with warnings.catch_warnings():
        warnings.simplefilter("error", MisalignmentWarning)
        out, _ = AlignedPredictor(base).predict(left, right)
    assert len(base.rights) == 1 and np.array_equal(out, base.disparity)


class _WorseAfterPredictor(_TruthPredictor):
    """The true map for the pair as given, then maps that explain nothing."""

    def predict(self, left_rgb, right_rgb, seed=0):
        out = super().predict(left_rgb, right_rgb, seed)
        return (out[0] if len(self.rights) == 1 else np.full_like(out[0], 7.0)), out[1]


def test_a_correction_that_matches_worse_is_not_kept(pair):
    left, right, disparity = pair
    shifted = resample_rows(right, _field(-1.5))
    base = _WorseAfterPredictor(disparity)
    with pytest.warns(MisalignmentWarning, match="did not make them match better"):
        out, _ = AlignedPredictor(base).predict(left, shifted)
    assert len(base.rights) >= 2 and np.array_equal(out, disparity)


def test_predictor_attributes_pass_through(pair):
    _, _, disparity = pair
    base = _TruthPredictor(disparity)
    base.precision = "fp32"
    wrapped = with_alignment(base, "auto")
    assert isinstance(wrapped, AlignedPredictor) and wrapped.precision == "fp32"
    assert with_alignment(base, "off") is base
    with pytest.raises(DeepPrunerInputError, match="--vertical-align: unknown mode"):
        with_alignment(base, "sideways")


@pytest.mark.parametrize("bad", [dict(threshold=0.0), dict(window=4), dict(model="cubic"), dict(max_passes=-1)])
def test_align_config_checks(bad):
    with pytest.raises(ValueError, match="AlignConfig"):
        AlignConfig(**bad)


def test_prediction_notes_collect_every_note_and_pass_other_warnings_on():
    from deeppruner.inference.notes import prediction_notes

    with warnings.catch_warnings(record=True) as outer:
        warnings.simplefilter("always")
        with prediction_notes() as notes:
            for k in range(2):
                warnings.warn(MisalignmentWarning(f"pair {k}"))
            warnings.warn("something else", RuntimeWarning)
        assert [str(n) for n in notes] == ["pair 0", "pair 1"]
        assert all(isinstance(n, MisalignmentWarning) for n in notes)
    assert [(w.category, str(w.message)) for w in outer] == [(RuntimeWarning, "something else")]
