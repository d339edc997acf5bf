"""Dense nearest-neighbour fields: differentiable PatchMatch (deeppruner.nnf), the classic
reference (deeppruner.nnf.classic) and the ``deeppruner patchmatch`` command."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from PIL import Image

from deeppruner.cli import main
from deeppruner.cli.patchmatch import flow_to_color
from deeppruner.nnf.differentiable import (DEFAULT_FILTER_SIZE, DEFAULT_TEMPERATURES, SCORES, dot_ssd_feature_pair,
                                           grouped_hard_argmax, patch_features, patch_match_2d, psnr,
                                           sample_offsets_2d, search_radii, ssd_feature_pair)
from deeppruner.nnf.classic import classic_patch_match

SIZE = 64
SHIFT = (5, -3)  # (dx, dy) with A(x, y) = B(x + dx, y + dy)


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """These maps are tiny: a second thread only adds synchronisation (badly so on shared cores)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _texture(height: int, width: int, seed: int = 0) -> torch.Tensor:
    """(1, 3, H, W) random texture, lightly blurred so that nearby offsets score alike."""
    noise = torch.rand(1, 3, height + 12, width + 12, generator=torch.Generator().manual_seed(seed))
    taps = torch.exp(-torch.arange(-3.0, 4.0) ** 2 / 2)
    taps = (taps / taps.sum()).repeat(3, 1, 1, 1)
    blurred = F.conv2d(noise, taps.view(3, 1, 1, 7), groups=3)
    blurred = F.conv2d(blurred, taps.view(3, 1, 7, 1), groups=3)
    return blurred[:, :, 3:3 + height, 3:3 + width]


def _shifted_pair(dx: int = SHIFT[0], dy: int = SHIFT[1]) -> tuple[torch.Tensor, torch.Tensor]:
    canvas = _texture(SIZE + 20, SIZE + 20)
    x0 = y0 = 10
    a = canvas[:, :, y0:y0 + SIZE, x0:x0 + SIZE]
    b = canvas[:, :, y0 - dy:y0 - dy + SIZE, x0 - dx:x0 - dx + SIZE]
    return a, b


def _valid(dx: int, dy: int, margin: int = 3) -> torch.Tensor:
    """Pixels whose true match lies inside B, away from both images' borders."""
    y, x = torch.meshgrid(torch.arange(SIZE), torch.arange(SIZE), indexing="ij")
    inside = lambda v: (v >= margin) & (v < SIZE - margin)  # noqa: E731
    return inside(x) & inside(y) & inside(x + dx) & inside(y + dy)


def _fraction_correct(offsets: torch.Tensor, dx: int, dy: int) -> float:
    o = torch.round(offsets[0])
    hit = (o[0] == dx) & (o[1] == dy)
    return hit[_valid(dx, dy)].float().mean().item()


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


@pytest.mark.parametrize("mode", ["soft", "hard"])
def test_differentiable_recovers_known_shift(mode: str) -> None:
    a, b = _shifted_pair()
    result = patch_match_2d(patch_features(a, 3), patch_features(b, 3), iterations=6, samples=4,
                            mode=mode, image_b=b, generator=_gen())
    assert result.offsets.shape == (1, 2, SIZE, SIZE)
    assert result.reconstruction.shape == (1, 3, SIZE, SIZE)
    assert _fraction_correct(result.offsets, *SHIFT) > 0.95


def test_ssd_features_recover_known_shift() -> None:
    a, b = _shifted_pair()
    fa, fb = ssd_feature_pair(a, b, 3)
    result = patch_match_2d(fa, fb, iterations=6, samples=4, temperature=1000.0, image_b=b, generator=_gen())
    assert _fraction_correct(result.offsets, *SHIFT) > 0.95


def _unfold(image: torch.Tensor, k: int = 3) -> torch.Tensor:
    """Plain ``F.unfold`` patches (zero padded), as a user would build them."""
    return F.unfold(image, k, padding=k // 2).view(image.shape[0], -1, *image.shape[-2:])


SCORE_CASES = {  # score -> features it is meant for
    "ssd": lambda a, b: (_unfold(a), _unfold(b)),
    "dot": lambda a, b: dot_ssd_feature_pair(a, b, 3),
    "dot-normalised": lambda a, b: (patch_features(a, 3), patch_features(b, 3)),
    "cosine": lambda a, b: (_unfold(a), _unfold(b)),
}


@pytest.mark.parametrize("case", sorted(SCORE_CASES))
def test_each_score_recovers_known_shift_with_default_settings(case: str) -> None:
    a, b = _shifted_pair()
    fa, fb = SCORE_CASES[case](a, b)
    result = patch_match_2d(fa, fb, iterations=6, image_b=b, generator=_gen(), score=case.split("-")[0])
    assert _fraction_correct(result.offsets, *SHIFT) > 0.95
    assert psnr(result.reconstruction, a) > 25


def test_dot_on_raw_patches_fails_where_the_ssd_default_works() -> None:
    """Why ``score`` exists: the inner product of raw patches prefers bright patches."""
    a, b = _shifted_pair()
    fa, fb = _unfold(a), _unfold(b)
    dot = patch_match_2d(fa, fb, iterations=6, image_b=b, generator=_gen(), score="dot")
    default = patch_match_2d(fa, fb, iterations=6, image_b=b, generator=_gen())
    assert _fraction_correct(dot.offsets, *SHIFT) < 0.5 < 0.95 < _fraction_correct(default.offsets, *SHIFT)


def test_score_values_and_defaults() -> None:
    import inspect

    a, b = _shifted_pair()
    fa, fb = ssd_feature_pair(a, b, 3)
    assert fa.shape == (1, 27, SIZE, SIZE)
    ys, xs = torch.meshgrid(torch.arange(SIZE), torch.arange(SIZE), indexing="ij")
    for score in SCORES:
        result = patch_match_2d(fa, fb, iterations=2, mode="hard", generator=_gen(), score=score)
        dx, dy = result.offsets[0].long()
        va, vb = fa[0], fb[0][:, ys + dy, xs + dx]
        expected = {"ssd": -0.5 * ((va - vb) ** 2).sum(0), "dot": (va * vb).sum(0),
                    "cosine": (va * vb).sum(0) / (va.norm(dim=0) + 1e-6) / (vb.norm(dim=0) + 1e-6)}[score]
        torch.testing.assert_close(result.score[0, 0], expected, rtol=1e-4, atol=1e-4)
    params = inspect.signature(patch_match_2d).parameters
    assert params["score"].default == "ssd" and params["filter_size"].default == DEFAULT_FILTER_SIZE
    assert params["temperature"].default is None and set(DEFAULT_TEMPERATURES) == set(SCORES)
    with pytest.raises(ValueError, match="score must be one of"):
        patch_match_2d(fa, fb, iterations=1, score="l1")
    with pytest.raises(ValueError, match="filter_size"):
        patch_match_2d(fa, fb, iterations=1, filter_size=4)


def test_classic_recovers_known_shift() -> None:
    a, b = _shifted_pair()
    result = classic_patch_match(a, b, iterations=3, patch_size=3, generator=_gen())
    assert _fraction_correct(result.offsets, *SHIFT) > 0.95
    assert psnr(result.reconstruction, a) > 25


@pytest.mark.parametrize("method", ["soft", "hard", "classic"])
def test_identical_images_give_identity_field(method: str) -> None:
    a = _texture(48, 48, seed=3)
    if method == "classic":
        result = classic_patch_match(a, a, iterations=2, patch_size=3, generator=_gen())
    else:
        result = patch_match_2d(patch_features(a, 3), patch_features(a, 3), iterations=5, samples=4,
                                mode=method, image_b=a, generator=_gen())
    zero = (torch.round(result.offsets[0]) == 0).all(dim=0)
    assert zero[3:-3, 3:-3].float().mean().item() > 0.95


def test_offsets_may_point_into_a_larger_b() -> None:
    canvas = _texture(80, 96)
    a = canvas[:, :, 10:58, 20:68]  # A(x, y) = canvas(x + 20, y + 10) = B(x + 20, y + 10)
    result = patch_match_2d(patch_features(a, 3), patch_features(canvas, 3), iterations=8, samples=4,
                            image_b=canvas, generator=_gen())
    assert result.offsets.shape == (1, 2, 48, 48)
    o = torch.round(result.offsets[0, :, 3:-3, 3:-3])
    assert ((o[0] == 20) & (o[1] == 10)).float().mean().item() > 0.95


def test_gradients_reach_both_feature_maps_through_the_soft_version() -> None:
    a, b = _shifted_pair()
    a, b = a[:, :, :32, :32], b[:, :, :32, :32]
    features_a = patch_features(a, 3).detach().requires_grad_(True)
    features_b = patch_features(b, 3).detach().requires_grad_(True)
    # A modest temperature keeps the softmax away from saturation, where gradients vanish.
    result = patch_match_2d(features_a, features_b, iterations=2, samples=4, temperature=10.0,
                            image_b=b, generator=_gen())
    torch.mean((result.reconstruction - a) ** 2).backward()
    for features in (features_a, features_b):
        assert features.grad is not None
        assert torch.isfinite(features.grad).all()
        assert features.grad.abs().sum() > 0


def test_reconstructing_the_features_carries_gradients_too() -> None:
    features_a = torch.randn(1, 8, 16, 16, generator=_gen(1), requires_grad=True)
    features_b = torch.randn(1, 8, 16, 16, generator=_gen(2), requires_grad=True)
    result = patch_match_2d(features_a, features_b, iterations=1, samples=2, temperature=1.0, generator=_gen())
    assert result.reconstruction.shape == features_a.shape
    result.reconstruction.sum().backward()
    assert features_a.grad.abs().sum() > 0 and features_b.grad.abs().sum() > 0


def test_grouped_hard_argmax_picks_the_best_of_each_group() -> None:
    scores = torch.randn(2, 6, 4, 5, generator=_gen())
    values = torch.randn(2, 6, 4, 5, generator=_gen(1))
    (picked,) = grouped_hard_argmax(scores, 3, values)
    best = scores.view(2, 2, 3, 4, 5).argmax(dim=2)
    expected = values.view(2, 2, 3, 4, 5).gather(2, best.unsqueeze(2)).squeeze(2)
    assert picked.shape == (2, 2, 4, 5)
    assert torch.equal(picked, expected)


def test_hard_mode_copies_b_at_integer_offsets_and_is_the_soft_limit() -> None:
    a, b = _shifted_pair()
    fa, fb = patch_features(a, 3), patch_features(b, 3)
    hard = patch_match_2d(fa, fb, iterations=2, samples=4, mode="hard", image_b=b, generator=_gen())
    assert torch.equal(hard.offsets, torch.round(hard.offsets))
    ys, xs = torch.meshgrid(torch.arange(SIZE), torch.arange(SIZE), indexing="ij")
    tx, ty = xs + hard.offsets[0, 0].long(), ys + hard.offsets[0, 1].long()
    assert ((tx >= 0) & (tx < SIZE) & (ty >= 0) & (ty < SIZE)).all()
    assert torch.equal(hard.reconstruction[0], b[0][:, ty, tx])
    # A saturated softmax is a one-hot arg-max: same random draws, the same field.
    soft = patch_match_2d(fa, fb, iterations=2, samples=4, temperature=1e5, image_b=b, generator=_gen())
    same = (torch.round(soft.offsets) == hard.offsets).all(dim=1)
    assert same.float().mean().item() > 0.99


def test_same_seed_same_field_and_other_seed_differs() -> None:
    a, b = _shifted_pair()
    fa, fb = patch_features(a, 3), patch_features(b, 3)
    first = patch_match_2d(fa, fb, iterations=1, samples=2, generator=_gen(7))
    again = patch_match_2d(fa, fb, iterations=1, samples=2, generator=_gen(7))
    other = patch_match_2d(fa, fb, iterations=1, samples=2, generator=_gen(8))
    assert torch.equal(first.offsets, again.offsets)
    assert not torch.equal(first.offsets, other.offsets)
    c1 = classic_patch_match(a, b, iterations=1, patch_size=3, generator=_gen(7))
    c2 = classic_patch_match(a, b, iterations=1, patch_size=3, generator=_gen(7))
    c3 = classic_patch_match(a, b, iterations=1, patch_size=3, generator=_gen(8))
    assert torch.equal(c1.offsets, c2.offsets)
    assert not torch.equal(c1.offsets, c3.offsets)


@pytest.mark.parametrize("schedule", ["scanline", "jacobi"])
def test_classic_never_worsens_a_match_and_scores_are_ssd(schedule: str) -> None:
    a, b = _shifted_pair()
    a, b = a[:, :, :32, :32], b[:, :, :32, :32]
    history: list[torch.Tensor] = []
    result = classic_patch_match(a, b, iterations=3, patch_size=3, schedule=schedule, generator=_gen(),
                                 callback=lambda _, r: history.append(r.score.clone()))
    assert len(history) == 3
    for before, after in zip(history, history[1:]):
        assert (after >= before - 1e-4).all()
    # score = -SSD of the 3 x 3 patches (replicated borders) at the kept offsets.
    pa, pb = patch_features(a, 3, normalize=False), patch_features(b, 3, normalize=False)
    dx, dy = result.offsets[0].long()
    ys, xs = torch.meshgrid(torch.arange(32), torch.arange(32), indexing="ij")
    ssd = torch.sum((pa[0] - pb[0][:, ys + dy, xs + dx]) ** 2, dim=0)
    assert torch.allclose(result.score[0, 0], -ssd, atol=1e-4)


def test_particles_are_a_latin_hypercube_inside_b() -> None:
    dx, dy = sample_offsets_2d(1, 6, 7, 20, 24, 4, generator=_gen())
    ys, xs = torch.meshgrid(torch.arange(6.0), torch.arange(7.0), indexing="ij")
    tx, ty = xs + dx[0], ys + dy[0]
    assert torch.equal(tx, torch.round(tx))
    assert ((tx >= 0) & (tx < 24) & (ty >= 0) & (ty < 20)).all()
    # One particle per quarter of B's columns and one per quarter of its rows.
    for band, size in ((tx, 24), (ty, 20)):
        bins = torch.sort((band // (size / 4)).long(), dim=0).values
        assert torch.equal(bins, torch.arange(4).view(4, 1, 1).expand_as(bins))


def test_search_radii_halve_down_to_one_pixel() -> None:
    assert search_radii(64) == [64, 32, 16, 8, 4, 2, 1]
    assert search_radii(0.5) == []


def test_flow_colours() -> None:
    field = np.zeros((2, 1, 4))
    field[:, 0, 1] = (3, 0)    # +x: red
    field[:, 0, 2] = (0, -3)   # up on screen: hue 1/4, yellow-green
    field[:, 0, 3] = (-3, 0)   # -x: cyan
    rgb = flow_to_color(field)
    assert rgb.dtype == np.uint8 and rgb.shape == (1, 4, 3)
    assert rgb[0, 0].tolist() == [255, 255, 255]
    assert rgb[0, 1].tolist() == [255, 0, 0]
    assert rgb[0, 2].tolist() == [128, 255, 0]
    assert rgb[0, 3].tolist() == [0, 255, 255]


def _write_png(path, image: torch.Tensor) -> None:
    Image.fromarray((image[0].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)).save(path)


def test_cli_end_to_end(tmp_path, capsys) -> None:
    a, b = _shifted_pair()
    _write_png(tmp_path / "a.png", a[:, :, :40, :40])
    _write_png(tmp_path / "b.png", b[:, :, :40, :40])
    out = tmp_path / "out"
    code = main(["patchmatch", str(tmp_path / "a.png"), str(tmp_path / "b.png"), "-o", str(out),
                 "--iterations", "2", "--patch", "3", "--samples", "2", "--seed", "1"])
    assert code == 0
    for name in ("reconstruction.png", "reconstruction_classic.png", "offsets.png", "offsets_classic.png"):
        with Image.open(out / name) as image:
            assert image.size == (40, 40)
    rows = (out / "psnr.csv").read_text().strip().splitlines()
    assert rows[0].startswith("iteration,") and len(rows) == 3
    assert "PSNR" in capsys.readouterr().out
    code = main(["patchmatch", str(tmp_path / "a.png"), str(tmp_path / "b.png"), "-o", str(out),
                 "--iterations", "1", "--patch", "3", "--samples", "2", "--score", "cosine"])
    assert code == 0 and "differentiable (soft, cosine)" in capsys.readouterr().out


@pytest.mark.parametrize("problem", ["missing", "not_an_image", "bad_patch", "bad_filter", "bad_score"])
def test_cli_bad_input_exits_2_with_one_line(tmp_path, capsys, problem: str) -> None:
    good = tmp_path / "good.png"
    _write_png(good, _texture(16, 16))
    bad = tmp_path / "bad.png"
    args = ["patchmatch", str(good), str(bad), "-o", str(tmp_path / "out")]
    if problem == "not_an_image":
        bad.write_text("this is not a PNG\n")
    elif problem.startswith("bad_"):
        option = {"bad_patch": ["--patch", "4"], "bad_filter": ["--filter-size", "4"],
                  "bad_score": ["--score", "l2"]}[problem]
        args = ["patchmatch", str(good), str(good), "-o", str(tmp_path / "out"), *option]
    if problem == "bad_score":  # argparse refuses an unknown choice (exit 2, usage + one error line)
        with pytest.raises(SystemExit) as info:
            main(args)
        assert info.value.code == 2 and "--score: invalid choice: 'l2'" in capsys.readouterr().err
        return
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    expected = {"bad_patch": "--patch", "bad_filter": "--filter-size"}.get(problem, "bad.png")
    assert expected in err



@pytest.mark.parametrize("size", ["0", "-3", "4"])
def test_cli_filter_size_must_be_positive_and_odd(tmp_path, capsys, size: str) -> None:
    good = tmp_path / "good.png"
    _write_png(good, _texture(16, 16))
    assert main(["patchmatch", str(good), str(good), "-o", str(tmp_path / "out"), f"--filter-size={size}"]) == 2
    err = capsys.readouterr().err
    assert err == f"deeppruner patchmatch: error: --filter-size must be a positive odd number, got {size}\n"
    assert not (tmp_path / "out").exists()
