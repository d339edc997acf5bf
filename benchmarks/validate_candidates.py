"""Choose embedded files on the synthetic validation sets, every pairing from one network run each.

Each model file runs once per validation pair (exact kernels, PatchMatch seed 0, ``--filter
none``); its maps are cached in ``--cache`` (keyed by the file's sha256, so a changed file is run
again; pair i does not depend on the set's size, so a longer ``--count`` reuses a shorter set's
maps and runs only the new pairs, and a killed run goes on from its last save, every 25 pairs),
and every Best x Fast pairing is then scored the ways ``predict`` would filter it: the default
``median`` (:func:`~deeppruner.inference.combine.combine_by_uncertainty`, then
:func:`~deeppruner.inference.filtering.filter_disparity`) and the joint filter with Best's
candidates weighted ``exp(-w)`` for each ``--joint-weights`` w, and ``--fusion`` files after the
``median`` row (:func:`~deeppruner.inference.fusing.fuse_maps`, as ``--filter fusion`` runs them);
with ``--planes`` every filtered row is followed by the same maps after the plane stage
(:func:`~deeppruner.inference.planes.refine_with_planes`, as ``--planes auto`` runs it; the rows
without it are ``--planes off``).  The sets are the ones
``deeppruner evaluate --dataset synthetic --synthetic-version V --synthetic-seed 1001 --count N
--size 256 512 --precision exact`` reads (never the held-out seed 0; N = 100 by default, 300 for
v2 since the session of 2026-12-18 16:20 UTC), and the scores are its per-pair means, so a row
equals that command's numbers for the same files.

Usage (the shipped pair against two candidates; labels are free)::

    python benchmarks/validate_candidates.py --version 1 --cache /tmp/val \\
        --best shipped=best-kitti new=runs/best_mean.pt \\
        --fast shipped=fast-kitti new=runs/fast_mean.pt --json out.json

``--maps-only`` fills the cache and scores nothing, for any files named (one network is enough):
several such processes, one per file and set, use the cores in parallel before one scoring run.

The per-pair differences are taken from the first pairing's ``median`` row unless ``--reference``
names another row; ``--from-json`` prints the rows of a JSON this script wrote against any of its
rows, with no network run (e.g. the joint filter minus the default, as the README quotes it)::

    python benchmarks/validate_candidates.py --from-json out.json \\
        --reference "Best shipped + Fast shipped, median"
"""

from __future__ import annotations

import argparse
import hashlib
import inspect
import itertools
import json
import math
import time
from pathlib import Path

import numpy as np
import torch

from deeppruner.classical import sgm as sgm_module
from deeppruner.data import open_dataset
from deeppruner.evaluation.metrics import bad_pixel, d1, epe
from deeppruner.inference.combine import combine_by_uncertainty
from deeppruner.inference.filtering import MedianFilterConfig, filter_disparity
from deeppruner.inference.fusing import SGM_CANDIDATE, fuse_maps, sgm_candidate, with_sgm_candidate
from deeppruner.inference.loading import load_predictor
from deeppruner.inference.planes import refine_with_planes
from deeppruner.network.fusion import load_fusion
from deeppruner.network.model import weights_sha256

from _args import paired_difference

SIZE = (256, 512)
SEED = 1001  # the validation seed (benchmarks/NOTES_train.md); 0 is the held-out set


SAVE_EVERY = 25  # pairs between the saves that let a killed run go on from where it stopped


def _cached(cache: Path, sha: str, version: int) -> dict[Path, int]:
    """The cache files of one model file and set version, each with its pair count."""
    found = {f: f.stem.rsplit("_n", 1)[1] for f in cache.glob(f"{sha[:16]}_v{version}_s{SEED}_n*.npz")}
    return {f: int(n) for f, n in found.items() if n.isdigit()}


def _save(cache: Path, sha: str, version: int, spec: str, ds: list, us: list) -> None:
    """Write the maps of the first ``len(ds)`` pairs atomically (a killed run leaves no half-written
    file), then drop the shorter files of the same model and set: they are prefixes of this one."""
    cache.mkdir(parents=True, exist_ok=True)
    path = cache / f"{sha[:16]}_v{version}_s{SEED}_n{len(ds)}.npz"
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, d=np.stack(ds), u=np.stack(us), spec=spec, sha256=sha)
    tmp.replace(path)
    for shorter, n in _cached(cache, sha, version).items():
        if n < len(ds):
            shorter.unlink()


def network_maps(spec: str, samples: list, version: int, cache: Path) -> tuple[np.ndarray, np.ndarray]:
    """(N, H, W) disparities and uncertainties of ``spec`` alone on ``samples`` (all N pairs of
    validation set ``version``), cached."""
    sha = weights_sha256(spec)
    # Pair i of a set does not depend on the set's count, so a cache of another count is a prefix
    # of this set or has it as a prefix: slice the longest one, or extend it.
    counts = _cached(cache, sha, version)
    ds, us = [], []
    if counts:
        with np.load(max(counts, key=counts.__getitem__)) as z:
            if len(z["d"]) >= len(samples):
                return z["d"][: len(samples)], z["u"][: len(samples)]
            ds, us = list(z["d"]), list(z["u"])
    network = load_predictor(spec, precision="exact", filter="none", scale=1.0)
    start = time.perf_counter()
    for i, sample in enumerate(samples):
        if i < len(ds):
            continue
        d, u = network.predict(sample.left, sample.right, seed=0)  # evaluate's default seed
        ds.append(np.asarray(d, np.float32))
        us.append(np.asarray(u, np.float32))
        print(f"  {spec} v{version}: pair {i + 1}/{len(samples)} ({time.perf_counter() - start:.0f} s)",
              end="\r", flush=True)
        if len(ds) % SAVE_EVERY == 0 and len(ds) < len(samples):
            _save(cache, sha, version, spec, ds, us)
    print()
    _save(cache, sha, version, spec, ds, us)
    return np.stack(ds), np.stack(us)


def sgm_maps(samples: list, version: int, cache: Path) -> tuple[np.ndarray, np.ndarray]:
    """The SGM candidate's maps and uncertainties (N, H, W) of the validation set ``version``
    (a four-candidate fusion's last candidate), cached under a hash of the SGM settings and of
    the SGM module's source, so that a change to either makes new maps."""
    source = Path(inspect.getsourcefile(sgm_module)).read_bytes()
    key = hashlib.sha256(repr(SGM_CANDIDATE).encode() + source).hexdigest()[:16]
    path = cache / f"sgm{key}_v{version}_s{SEED}_n{len(samples)}.npz"
    if path.is_file():
        with np.load(path) as z:
            return z["d"], z["u"]
    maps = [sgm_candidate(s.left, s.right) for s in samples]
    d, u = np.stack([m[0] for m in maps]), np.stack([m[1] for m in maps])
    cache.mkdir(parents=True, exist_ok=True)
    np.savez(path, d=d, u=u)
    return d, u


def score(maps: list[np.ndarray], truths: list[tuple[np.ndarray, np.ndarray]]) -> dict[str, np.ndarray]:
    """Per-pair EPE (px), D1 and bad-2 (%), as ``deeppruner evaluate`` computes them (it reports their means)."""
    rows = np.array([(epe(m, g, v), d1(m, g, v), bad_pixel(m, g, v, 2.0)) for m, (g, v) in zip(maps, truths)])
    return {"epe": rows[:, 0], "d1": rows[:, 1], "bad2": rows[:, 2]}


def reference_row(names: list[str], reference: str | None = None) -> str:
    """The row the differences are taken from: ``reference``, or by default the first ``median``
    row (the shipped pair by the usage's convention).  Raises ``ValueError`` when no row has it."""
    if reference is None:
        reference = next((n for n in names if n.endswith(", median")), names[0] if names else None)
    if reference not in names:
        raise ValueError(f"no row named {reference!r}; the rows are: " + "; ".join(names))
    return reference


def difference_rows(scored: list[tuple[str, dict[str, np.ndarray]]], reference: str | None = None) -> list[dict]:
    """Print one line per scored row and return the rows (means, per-pair scores and each measure's
    paired difference from the row named ``reference``; by default the first ``median`` row, the
    shipped pair by the usage's convention).  Raises ``ValueError`` when no row has that name."""
    reference = reference_row([name for name, _ in scored], reference)
    # Differences are paired over the same pairs, so the scene-to-scene spread cancels out of them.
    ref = dict(scored)[reference]
    rows = []
    for name, per_pair in scored:
        row = {"name": name, **{k: float(np.mean(v)) for k, v in per_pair.items()}}
        diffs = {k: paired_difference(per_pair[k], ref[k]) for k in per_pair}
        row["minus_reference"] = {k: {"mean": m, "se": e} for k, (m, e) in diffs.items()}
        row["per_pair"] = {k: np.asarray(v).tolist() for k, v in per_pair.items()}
        rows.append(row)
        print(f"{name:48s} {row['epe']:.3f} / {row['d1']:.2f} / {row['bad2']:.2f}   "
              + ("(reference)" if name == reference else
                 ", ".join(f"{m:+.3f} +- {e:.3f}" for m, e in diffs.values())), flush=True)
    return rows


def rows_of_json(path: Path) -> list[tuple[str, dict[str, np.ndarray]]]:
    """The scored rows (name, per-pair EPE / D1 / bad-2) of a JSON written by ``--json``."""
    try:
        data = json.loads(path.read_text())
        return [(row["name"], {k: np.asarray(v, np.float64) for k, v in row["per_pair"].items()})
                for row in data["rows"]]
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise ValueError(f"{path}: not a validation JSON with per-pair rows ({error})") from None


def row_names(best: list[str], fast: list[str], joint_weights: list[float], fusions: list[str] = (),
              planes: bool = False) -> list[str]:
    """The rows ``main`` scores, in order, for the given Best and Fast labels, joint weights and
    fusion labels (with ``planes``, each filtered row followed by its ``+ planes`` row)."""
    names = [f"Best {label} alone, none" for label in best] + [f"Fast {label} alone, none" for label in fast]
    for bl, fl in itertools.product(best, fast):
        pair = f"Best {bl} + Fast {fl}"
        names.append(f"{pair}, none")
        for name in ["median"] + [f"joint exp(-{w:g})" for w in joint_weights] + [f"fusion {label}" for label in fusions]:
            names += [f"{pair}, {name}"] + ([f"{pair}, {name} + planes"] if planes else [])
    return names


def _labelled(items: list[str]) -> list[tuple[str, str]]:
    out = []
    for item in items:
        label, sep, spec = item.partition("=")
        out.append((label, spec) if sep else (item, item))
    return out


def main() -> None:
    """Print and optionally write one row per pairing and filter."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--version", type=int, default=None, choices=(1, 2), help="generator version")
    parser.add_argument("--count", type=int, default=100)
    parser.add_argument("--best", nargs="+", default=[], metavar="LABEL=SPEC", help="Best files or presets")
    parser.add_argument("--fast", nargs="+", default=[], metavar="LABEL=SPEC", help="Fast files or presets")
    parser.add_argument("--maps-only", action="store_true",
                        help="only run the named files into --cache (none has to be a pair); no scores")
    parser.add_argument("--joint-weights", type=float, nargs="*", default=[0.25, 0.5, 0.75], metavar="W",
                        help="joint filter with Best's candidates weighted exp(-W), for every pairing")
    parser.add_argument("--fusion", nargs="*", default=[], metavar="LABEL=FILE",
                        help="learned fusions (deeppruner.network.fusion files, or 'embedded') run on "
                             "every pairing's median row, as --filter fusion does")
    parser.add_argument("--planes", action="store_true",
                        help="also score every filtered row after the plane stage (--planes auto)")
    parser.add_argument("--cache", type=Path, default=None, help="folder for the networks' cached maps")
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--reference", default=None, metavar="ROW",
                        help="the row the per-pair differences are taken from (default: the first median row)")
    parser.add_argument("--from-json", type=Path, default=None, metavar="FILE",
                        help="print a JSON written by --json against --reference; runs no network")
    args = parser.parse_args()
    if args.from_json is not None:
        try:
            difference_rows(rows_of_json(args.from_json), args.reference)
        except ValueError as error:
            parser.exit(2, f"error: {error}\n")
        return
    if args.version is None or args.cache is None:
        parser.error("--version and --cache are required (or pass --from-json)")
    if not args.maps_only and not (args.best and args.fast):
        parser.error("--best and --fast each need a file or preset (or pass --maps-only)")
    best_specs, fast_specs = _labelled(args.best), _labelled(args.fast)
    fusion_specs = _labelled(args.fusion)
    names = row_names([label for label, _ in best_specs], [label for label, _ in fast_specs], args.joint_weights,
                      [label for label, _ in fusion_specs], args.planes)
    if not args.maps_only:
        try:  # before any network runs: a typo should not cost the whole scoring pass
            reference = reference_row(names, args.reference)
        except ValueError as error:
            parser.exit(2, f"error: {error}\n")
    if args.threads:
        torch.set_num_threads(args.threads)
    data = open_dataset("synthetic", None, None, count=args.count, size=SIZE, version=args.version, seed=SEED)
    samples = [data[i] for i in range(len(data))]
    truths = [(s.disparity, s.valid) for s in samples]
    best = {label: network_maps(spec, samples, args.version, args.cache) for label, spec in best_specs}
    fast = {label: network_maps(spec, samples, args.version, args.cache) for label, spec in fast_specs}
    if args.maps_only:
        return
    config = MedianFilterConfig()
    fusions = [load_fusion(None if spec == "embedded" else spec) for _, spec in fusion_specs]
    sgm = sgm_maps(samples, args.version, args.cache) if any(f.config.candidates == 4 for f in fusions) else None
    # scored as they are made, so that only one row's maps are held at a time
    scores = [score(list(d), truths) for models in (best, fast) for d, _ in models.values()]

    def add_filtered(maps: list[np.ndarray]) -> None:
        scores.append(score(maps, truths))
        if args.planes:
            scores.append(score([refine_with_planes(m, s.left)[0] for m, s in zip(maps, samples)], truths))

    for (bd, bu), (fd, fu) in itertools.product(best.values(), fast.values()):
        picks = [combine_by_uncertainty([bd[i], fd[i]], [bu[i], fu[i]]) for i in range(len(samples))]
        scores.append(score([p[0] for p in picks], truths))
        medians = [filter_disparity(p[0], s.left, p[1], config) for p, s in zip(picks, samples)]
        add_filtered(medians)
        for w in args.joint_weights:
            joint = [filter_disparity(np.stack([bd[i], fd[i]]), s.left, np.stack([bu[i], fu[i]]), config,
                                      map_weights=(math.exp(-w), 1.0)) for i, s in enumerate(samples)]
            add_filtered(joint)
        for net in fusions:  # what --filter fusion returns, from the same median maps
            fused = [fuse_maps(net, s.left, s.right, *with_sgm_candidate(
                net.config.candidates, np.stack([medians[i], bd[i], fd[i]]), np.stack([picks[i][1], bu[i], fu[i]]),
                s.left, s.right, None if sgm is None else (sgm[0][i], sgm[1][i]))) for i, s in enumerate(samples)]
            add_filtered(fused)
    print(f"v{args.version}, {args.count} pairs, seed {SEED}: EPE px / D1 % / bad-2 %, then each minus the"
          " reference's, mean +- standard error over the pairs")
    scored = list(zip(names, scores, strict=True))
    rows = difference_rows(scored, reference)
    if args.json is not None:
        args.json.write_text(json.dumps({"version": args.version, "count": args.count, "seed": SEED,
                                         "best": dict(best_specs), "fast": dict(fast_specs),
                                         "fusion": dict(fusion_specs),
                                         "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
