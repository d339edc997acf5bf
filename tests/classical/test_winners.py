"""The disparity selection of semi-global matching (deeppruner.classical.winners)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from deeppruner.classical.winners import RunningWinners, fill_from_background, left_right_difference


def test_winners_packed_with_their_disparity_keep_the_first_of_equal_costs_across_shares():
    rng = np.random.default_rng(11)
    costs = torch.from_numpy(rng.integers(0, 4, (5, 9, 7)).astype(np.int16))  # many ties
    costs[0, :, 0] = torch.iinfo(torch.int16).max  # the largest cost still packs exactly
    want = costs.numpy().argmin(1)
    for shares in (1, 2, 4):
        parts = []
        for k in range(shares):  # interleaved disparities, as the workers take them
            winners = RunningWinners((5, 7), torch.int16, 9)
            for d in range(k, 9, shares):
                winners.offer(costs[:, d], d)
            parts.append(winners)
        for other in parts[1:]:
            parts[0].merge(other)
        np.testing.assert_array_equal(parts[0].index.numpy(), want)
    narrow = RunningWinners((5, 7), torch.int16, 9)
    narrow.offer(costs[:, 0], 0)
    narrow.offer(costs[:, 1, :3], 1)  # a plane over the first columns only
    np.testing.assert_array_equal(narrow.index[:, 3:].numpy(), 0)
    with pytest.raises(TypeError, match="integer"):
        RunningWinners((5, 7), torch.float32, 9)


def test_fill_from_background_takes_the_smaller_neighbour():
    disparity = torch.tensor([[5.0, 0.0, 0.0, 2.0], [0.0, 3.0, 0.0, 0.0], [1.0, 1.0, 1.0, 1.0]])
    invalid = torch.tensor([[False, True, True, False], [True, False, True, True], [True] * 4])
    out = fill_from_background(disparity, invalid)
    assert out.tolist() == [[5.0, 2.0, 2.0, 2.0], [3.0, 3.0, 3.0, 3.0], [0.0] * 4]


def test_left_right_difference_reads_the_right_view_winners_from_the_same_costs():
    h, d_count, w = 2, 4, 6
    total = torch.full((h, d_count, w), 10, dtype=torch.int16)
    total[:, 2, :] = 0  # every left pixel's winner is d = 2, and so every right pixel's
    disparity = torch.full((h, w), 2.0)
    diff = left_right_difference(total, disparity)
    assert diff[:, 2:].eq(0).all() and diff[:, :2].eq(d_count).all()
    disparity[0, 4] = 3.0  # a left pixel that disagrees with the right view by 1 px
    assert left_right_difference(total, disparity)[0, 4] == 1.0
