"""Train the learned fusion of the embedded Best + Fast pair (``deeppruner.network.fusion``).

Two steps, each resumable (re-run the same command after an interruption)::

    python recipes/train_fusion.py maps --version 1 --seed 7001 --count 400 --out runs/fusion_data
    python recipes/train_fusion.py maps --version 2 --seed 7002 --count 400 --out runs/fusion_data \\
        --texture-dir /usr/share/backgrounds
    python recipes/train_fusion.py maps --version 1 --seed 7003 --count 200 --out runs/fusion_data
    python recipes/train_fusion.py maps --version 2 --seed 7004 --count 200 --out runs/fusion_data \\
        --texture-dir /usr/share/backgrounds
    python recipes/train_fusion.py maps --version 1 --seed 7005 --count 400 --out runs/fusion_data
    python recipes/train_fusion.py maps --version 2 --seed 7006 --count 400 --out runs/fusion_data \\
        --texture-dir /usr/share/backgrounds
    python recipes/train_fusion.py train --data runs/fusion_data --steps 3000 --scale 2 --candidates 4 \\
        --ncc-window 5 --out runs/fusion

``maps`` runs the embedded networks (``--precision auto`` by default, PatchMatch seed 0, no
filter; ``--best FILE --fast FILE`` run candidate files instead, for a fusion that is to ship with
them) on fresh
synthetic pairs — never the validation seed 1001 or the held-out seed 0 — and stores, per pair,
the images, the truth, both networks' maps, the default's filtered pick and the package's
semi-global matching map with its left-right difference (:func:`~deeppruner.inference.fusing.sgm_candidate`;
one ``.npz`` each, recording the two weights files' sha256 and the precision, so that one
folder never mixes two pairs' maps; several processes with different ``--version``/``--seed`` can fill one folder
side by side).  ``add-sgm --data DIR [--part I --parts N]`` adds the SGM map to pairs stored
before ``maps`` made it.
``train`` fits :class:`~deeppruner.network.fusion.FusionNet` to those maps (smooth-L1 on valid
pixels, random 128x256 crops, batch 4, AdamW with a one-cycle learning rate; ``--scale 2``:
residual blocks at half resolution; ``--candidates 4``: the SGM map as a fourth candidate, the
embedded file's shape with ``--ncc-window 5``: each candidate's 5x5 grey-patch correlation as
an input; the default, 3, fuses the networks' maps only) and writes
``fusion.pt`` (config and weights, read by :func:`~deeppruner.network.fusion.load_fusion`) and ``log.jsonl``; ``last.pt``
lets it resume.  The numbers it gave are in ``benchmarks/NOTES_train.md``.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from deeppruner.data import open_dataset
from deeppruner.errors import DeepPrunerInputError
from deeppruner.inference.fusing import FUSION_PARTS, sgm_candidate
from deeppruner.inference.loading import load_predictor
from deeppruner.inference.precision import PRECISIONS, resolve_precision
from deeppruner.network.fusion import FusionConfig, FusionNet, save_fusion
from deeppruner.network.model import weights_sha256

SIZE = (256, 512)
CROP = (128, 256)
MAPS = ("dm", "db", "df", "um", "ub", "uf")  # filtered pick, Best, Fast; then their range widths
SGM_MAPS = ("dsg", "usg")  # the SGM candidate and its left-right difference (--candidates 4)


def _models_of(path: Path) -> str | None:
    """The ``models`` record of a stored pair (None for pairs stored before it existed)."""
    with np.load(path) as z:
        return str(z["models"]) if "models" in z.files else None


def _record(models: str) -> tuple[list[dict], str] | None:
    """The parts (``{"spec", "sha256"}`` each) and the precision of a ``models`` record (JSON),
    or None for a record in another form."""
    try:
        record = json.loads(models)
        parts = [{"spec": str(part["spec"]), "sha256": str(part["sha256"])} for part in record["parts"]]
        return parts, str(record["precision"])
    except (ValueError, KeyError, TypeError):
        return None


def _identity(models: str) -> list[str] | None:
    """What a ``models`` record says of the maps: each weights file's hash and the precision,
    not the names the files were given; None for a record in another form."""
    record = _record(models)
    return None if record is None else [part["sha256"] for part in record[0]] + [record[1]]


def _described(models: str) -> str:
    """A ``models`` record for an error line: ``SPEC (sha256 12 hex) + SPEC (...), precision P``."""
    record = _record(models)
    if record is None:
        return models
    return " + ".join(f"{part['spec']} ({part['sha256'][:12]})" for part in record[0]) + f", precision {record[1]}"


def check_folder(out: Path, parts: tuple[str, str], precision: str = "auto") -> str:
    """The ``models`` record of ``parts`` run at ``precision``, after checking that the pairs
    already in ``out`` (if any) were made the same way: a fusion must learn one pair's maps only."""
    try:
        hashes = [weights_sha256(spec) for spec in parts]
    except DeepPrunerInputError as error:
        raise SystemExit(f"error: {error}") from None
    models = json.dumps({"parts": [{"spec": str(spec), "sha256": sha} for spec, sha in zip(parts, hashes)],
                         "precision": resolve_precision(precision)})
    stored = next((f for f in sorted(out.glob("*.npz")) if not f.name.endswith(".tmp.npz")), None)
    found = None if stored is None else _models_of(stored)
    # the hashes decide (one file may be named by two paths); a pair stored before the record
    # existed may come from any earlier embedded pair
    if stored is not None and (found is None or _identity(found) != _identity(models)):
        raise SystemExit(f"error: {stored}: made by {_described(found) if found else 'unrecorded weights'}, "
                         f"not by {_described(models)}; "
                         "use another --out")
    return models


def make_maps(version: int, seed: int, count: int, out: Path, texture_dirs: list[str],
              parts: tuple[str, str] = FUSION_PARTS, precision: str = "auto") -> None:
    """One ``.npz`` per synthetic pair with everything ``train`` needs (skips those already there),
    from the Best and Fast weights ``parts`` (presets or files) at ``precision``."""
    models = check_folder(out, parts, precision)
    out.mkdir(parents=True, exist_ok=True)
    extra = {"texture_dirs": tuple(texture_dirs)} if texture_dirs else {}
    data = open_dataset("synthetic", None, None, count=count, size=SIZE, version=version, seed=seed, **extra)
    # the default pair as ``--filter median --planes off`` runs it (the fusion's candidate 0: the
    # plane stage runs after the fusion, not before), and each network's own map from the same run
    pair = load_predictor("+".join(parts), precision=precision, filter="median", planes="off")
    start = time.perf_counter()
    for i in range(count):
        path = out / f"v{version}_s{seed}_{i:05d}.npz"
        if path.exists():
            continue
        sample = data[i]
        disparities, uncertainties = pair.base.predict_candidates(sample.left, sample.right, seed=0)
        dm, um = pair.filter_candidates(sample.left, disparities, uncertainties)
        (db, df), (ub, uf) = disparities, uncertainties
        dsg, usg = sgm_candidate(sample.left, sample.right)
        tmp = path.with_suffix(".tmp.npz")  # a killed run leaves no half-written pair
        np.savez(tmp, left=sample.left, right=sample.right, gt=sample.disparity.astype(np.float32),
                 valid=sample.valid, db=db, ub=ub, df=df, uf=uf, dm=dm, um=um, dsg=dsg, usg=usg,
                 models=np.array(models))
        tmp.replace(path)
        print(f"{path.name}: {i + 1}/{count}, {time.perf_counter() - start:.0f} s", flush=True)


def add_sgm(data: Path, part: int = 0, parts: int = 1) -> None:
    """Add the SGM candidate to the ``.npz`` pairs in ``data`` made before ``maps`` stored it
    (every ``parts``-th file from ``part``, so several processes can share a folder)."""
    files = sorted(f for f in data.glob("*.npz") if not f.name.endswith(".tmp.npz"))[part::parts]
    start = time.perf_counter()
    for i, path in enumerate(files):
        with np.load(path) as z:
            if all(k in z.files for k in SGM_MAPS):
                continue
            arrays = {k: z[k] for k in z.files}
        arrays["dsg"], arrays["usg"] = sgm_candidate(arrays["left"], arrays["right"])
        tmp = path.with_suffix(".tmp.npz")
        np.savez(tmp, **arrays)
        tmp.replace(path.resolve())  # a linked pair is rewritten where it lies
        print(f"{path.name}: {i + 1}/{len(files)}, {time.perf_counter() - start:.0f} s", flush=True)


def _load(path: Path, keys: tuple[str, ...] = MAPS) -> dict[str, torch.Tensor]:
    with np.load(path) as z:
        missing = [k for k in keys if k not in z.files]
        if missing:
            raise SystemExit(f"error: {path}: no {', '.join(missing)} maps (run add-sgm on its folder)")
        pair = {k: torch.from_numpy(z[k].astype(np.float32)) for k in keys + ("gt",)}
        pair["valid"] = torch.from_numpy(z["valid"].astype(bool))
        for k in ("left", "right"):
            pair[k] = torch.from_numpy(np.ascontiguousarray(z[k].transpose(2, 0, 1)))  # uint8 (3, H, W)
    return pair


def _batch(pairs: list[dict[str, torch.Tensor]], rng: np.random.Generator) -> dict[str, torch.Tensor]:
    """Random CROP windows of ``pairs``, stacked: images (B, 3, h, w), maps (B, 1, h, w)."""
    out: dict[str, list[torch.Tensor]] = {}
    for pair in pairs:
        h, w = pair["gt"].shape
        y, x = int(rng.integers(0, h - CROP[0] + 1)), int(rng.integers(0, w - CROP[1] + 1))
        for k, v in pair.items():
            window = v[..., y:y + CROP[0], x:x + CROP[1]]
            out.setdefault(k, []).append(window if v.dim() == 3 else window[None])
    return {k: torch.stack(v) for k, v in out.items()}


def _map_keys(config: FusionConfig) -> tuple[str, ...]:
    """The stored maps a fusion of ``config``'s shape reads: candidates, then uncertainties."""
    if config.candidates == 3:
        return MAPS
    if config.candidates == 4:
        return MAPS[:3] + SGM_MAPS[:1] + MAPS[3:] + SGM_MAPS[1:]
    raise SystemExit(f"error: --candidates {config.candidates}: 3 (filtered, Best, Fast) or 4 (and SGM)")


def fuse_batch(model: FusionNet, batch: dict[str, torch.Tensor]) -> torch.Tensor:
    """The model's (B, 1, h, w) disparity for a batch of stored maps."""
    keys, m = _map_keys(model.config), model.config.candidates
    return model(batch["left"], batch["right"], torch.cat([batch[k] for k in keys[:m]], 1),
                 torch.cat([batch[k] for k in keys[m:]], 1))


def train(data: Path, steps: int, out: Path, batch_size: int, lr: float, threads: int, seed: int,
          config: FusionConfig, bf16: bool = False) -> None:
    """Fit a fresh :class:`FusionNet` of shape ``config`` to the maps in ``data``; resumes from
    ``out/last.pt``.  With ``bf16`` the forward runs under CPU bfloat16 autocast: the convolutions
    in bfloat16 (about 2x faster with AMX), the warps, window means, blend and loss in float32
    (autocast keeps ``grid_sample`` and pooling there), the weights and optimiser in float32."""
    torch.set_num_threads(threads)
    files = sorted(data.glob("*.npz"))
    if not files:
        raise SystemExit(f"error: {data}: no .npz maps (run the maps step first)")
    out.mkdir(parents=True, exist_ok=True)
    pairs = [_load(f, _map_keys(config)) for f in files]
    torch.manual_seed(seed)
    model = FusionNet(config)
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=steps, pct_start=0.05)
    rng = np.random.default_rng(seed)
    step = 0
    last = out / "last.pt"
    if last.exists():
        state = torch.load(last, weights_only=True)
        saved = state.get("fusion_config", asdict(FusionConfig()))  # runs before --scale had the default shape
        if FusionConfig(**saved) != config:
            raise SystemExit(f"error: {last}: trained with {FusionConfig(**saved)}, not {config}; "
                             "resume with the same shape or use another --out")
        if bool(state.get("bf16", False)) != bf16:
            raise SystemExit(f"error: {last}: trained {'with' if state.get('bf16') else 'without'} --bf16; "
                             "resume the same way or use another --out")
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["opt"])
        sched.load_state_dict(state["sched"])
        rng.bit_generator.state = json.loads(state["rng"])
        step = int(state["step"])
        print(f"resumed at step {step}", flush=True)
    print(f"{len(pairs)} pairs, steps {step}-{steps}", flush=True)
    start, window = time.perf_counter(), []
    with (out / "log.jsonl").open("a") as log:
        while step < steps:
            batch = _batch([pairs[i] for i in rng.integers(0, len(pairs), batch_size)], rng)
            valid = batch["valid"]
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
                pred = fuse_batch(model, batch).float()
            loss = F.smooth_l1_loss(pred[valid], batch["gt"][valid])
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            step += 1
            window.append((loss.item(), (pred[valid] - batch["gt"][valid]).abs().mean().item(),
                           (batch["dm"][valid] - batch["gt"][valid]).abs().mean().item()))
            if step % 50 == 0 or step == steps:
                mean = np.mean(window, 0)
                window = []
                row = {"step": step, "loss": mean[0], "epe": mean[1], "epe_filtered": mean[2],
                       "lr": sched.get_last_lr()[0], "seconds": time.perf_counter() - start}
                log.write(json.dumps(row) + "\n")
                log.flush()
                print(json.dumps(row), flush=True)
            if step % 250 == 0 or step == steps:
                tmp = out / "last.tmp.pt"
                torch.save({"model": model.state_dict(), "opt": opt.state_dict(), "sched": sched.state_dict(),
                            "rng": json.dumps(rng.bit_generator.state), "step": step,
                            "fusion_config": asdict(config), "bf16": bf16}, tmp)
                tmp.replace(last)
    save_fusion(model, out / "fusion.pt")
    print(f"wrote {out / 'fusion.pt'}", flush=True)


def main() -> None:
    """Command line: ``maps`` or ``train``."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    m = sub.add_parser("maps", help="run the embedded pair on fresh synthetic pairs")
    m.add_argument("--version", type=int, choices=(1, 2), required=True)
    m.add_argument("--seed", type=int, required=True)
    m.add_argument("--count", type=int, default=400)
    m.add_argument("--out", type=Path, required=True)
    m.add_argument("--texture-dir", action="append", default=[])
    m.add_argument("--threads", type=int, default=1)
    m.add_argument("--best", default=FUSION_PARTS[0], help="the Best weights (preset or file; default: embedded)")
    m.add_argument("--fast", default=FUSION_PARTS[1], help="the Fast weights (preset or file; default: embedded)")
    m.add_argument("--precision", default="auto", choices=PRECISIONS,
                   help="the networks' kernels (auto: bf16 where the CPU has it natively, else fp32)")
    a = sub.add_parser("add-sgm", help="add the SGM candidate to pairs stored without it")
    a.add_argument("--data", type=Path, required=True)
    a.add_argument("--part", type=int, default=0)
    a.add_argument("--parts", type=int, default=1)
    t = sub.add_parser("train", help="fit the fusion network to the stored maps")
    t.add_argument("--data", type=Path, required=True)
    t.add_argument("--out", type=Path, required=True)
    t.add_argument("--steps", type=int, default=4000)
    t.add_argument("--batch-size", type=int, default=4)
    t.add_argument("--lr", type=float, default=1e-3)
    t.add_argument("--threads", type=int, default=2)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--scale", type=int, default=2,
                   help="resolution divisor of the residual blocks (FusionConfig.scale)")
    t.add_argument("--channels", type=int, default=32)
    t.add_argument("--candidates", type=int, default=3, choices=(3, 4),
                   help="3: the filtered map, Best's and Fast's; 4: and the SGM map")
    t.add_argument("--ncc-window", type=int, default=0,
                   help="also feed each candidate's k x k patch correlation (odd k >= 3; 0: off)")
    t.add_argument("--bf16", action="store_true",
                   help="convolutions under CPU bfloat16 autocast (faster where the CPU has AMX / AVX512-BF16)")
    args = parser.parse_args()
    if args.command == "maps":
        if args.seed in (0, 1001):
            parser.error("--seed 0 is the held-out set and 1001 the validation set; use another")
        torch.set_num_threads(args.threads)
        make_maps(args.version, args.seed, args.count, args.out, args.texture_dir, (args.best, args.fast),
                  args.precision)
    elif args.command == "add-sgm":  # SGM sets its own thread count (one)
        add_sgm(args.data, args.part, args.parts)
    else:
        config = FusionConfig(candidates=args.candidates, channels=args.channels, scale=args.scale,
                              ncc_window=args.ncc_window)
        train(args.data, args.steps, args.out, args.batch_size, args.lr, args.threads, args.seed, config,
              args.bf16)


if __name__ == "__main__":
    main()
