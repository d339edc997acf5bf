#!/usr/bin/env bash
# Which parts of the version-2 synthetic world help?  One short DeepPruner-Fast run per world,
# all from PSMNet's released features (the rest random) with the same seeds, scored on the
# README's held-out set (version 1) and on a version-2 set of the same size.
#
#   bash recipes/synthetic_ablation.sh PSMNET_FILE [RUN_DIR]     (default RUN_DIR: runs/ablation)
#
# PSMNET_FILE: PSMNet's KITTI-2015 weights (recipes/default_model.sh step 1 fetches them).
# Each arm takes ~16 min on one core of the 2-core Xeon VM (bf16, 1 thread); every arm resumes.
# Environment knobs: STEPS (default 360), THREADS (default 1).  Results: RUN_DIR/table.md.
set -euo pipefail
psm=${1:?usage: synthetic_ablation.sh PSMNET_FILE [RUN_DIR]}
run=${2:-runs/ablation}
steps=${STEPS:-360}
threads=${THREADS:-1}
mkdir -p "$run"
textures=(--synthetic-textures matplotlib skimage)
[ -d /usr/share/backgrounds ] && textures+=(--synthetic-texture-dir /usr/share/backgrounds)
# More photographs for one arm: the 24 photos (not renders) of two Debian wallpaper packages,
# unpacked without installing them (apt-get download + dpkg -x; their licences allow this use).
extra="$run/extra_photos"
if [ ! -d "$extra" ] && command -v apt-get >/dev/null; then
  tmp=$(mktemp -d)
  (cd "$tmp" && apt-get download -qq mate-backgrounds plasma-workspace-wallpapers)
  for deb in "$tmp"/*.deb; do dpkg -x "$deb" "$tmp/x"; done
  mkdir -p "$extra.part"
  for f in "$tmp"/x/usr/share/backgrounds/mate/nature/*.jpg; do cp "$f" "$extra.part/mate_$(basename "$f")"; done
  for n in BytheWater ColdRipple ColorfulCups DarkestHour EveningGlow FallenLeaf Grey Kite OneStandsOut Path Volna summer_1am; do
    img="$tmp/x/usr/share/wallpapers/$n/contents/images"
    f="$img/1920x1080.jpg"; [ -f "$f" ] || f=$(ls -S "$img"/*.jpg | tail -1)   # else the smallest size
    cp "$f" "$extra.part/plasma_$n.jpg"
  done
  mv "$extra.part" "$extra"
  rm -rf "$tmp"
fi
common=(--config fast-kitti --dataset synthetic --max-steps "$steps" --batch-size 2 --schedule kitti --lr 3e-4
        --init-features "$psm" --freeze-feature-bn --bf16 --threads "$threads" --num-workers 1
        --synthetic-count 4000 "${textures[@]}" --checkpoint-every 40 --log-every 5 --quiet
        --snapshot-every 40 --resume)

arm() {  # NAME ARGS...: train (resumable), then score the last weights and the mean of the last 5 snapshots
  local name=$1; shift
  local dir="$run/$name"
  [ -f "$dir/model.pt" ] || deeppruner train "${common[@]}" --out "$dir" "$@"
  if [ ! -f "$dir/mean.pt" ]; then
    local snaps=()
    for s in $(seq $((steps - 160)) 40 "$steps"); do snaps+=("$dir/snapshots/step_$s.pt"); done
    deeppruner average "${snaps[@]}" -o "$dir/mean.pt"
  fi
  for w in model mean; do
    for v in 1 2; do
      [ -f "$dir/${w}_v$v.json" ] || deeppruner evaluate --dataset synthetic --count 20 --size 256 512 \
        --synthetic-version "$v" --model "$dir/$w.pt" --precision exact --filter none --quiet --json "$dir/${w}_v$v.json"
    done
  done
}

arm v2full          --synthetic-version 2 --synthetic-seed 11
arm v1              --synthetic-version 1 --synthetic-seed 11
arm v2_noappearance --synthetic-version 2 --synthetic-seed 11 --synthetic-option photometric=false \
                    --synthetic-option blur_sigma=0 --synthetic-option vertical_shift=0
arm v2_nostructures --synthetic-version 2 --synthetic-seed 11 --synthetic-option low_texture_planes=false \
                    --synthetic-option thin_structures=false --synthetic-option stacked_objects=false \
                    --synthetic-option repeated_patterns=false
arm v2_nophotos     --synthetic-version 2 --synthetic-seed 11 --synthetic-option photo_textures=false
arm v2full_seed12   --synthetic-version 2 --synthetic-seed 12   # a replicate: the noise between runs
arm v12mix          --synthetic-version 1 2 --synthetic-seed 11   # half the pairs from each world
[ -d "$extra" ] && arm v2_morephotos --synthetic-version 2 --synthetic-seed 11 --synthetic-texture-dir "$extra"

python - "$run" <<'PY'
import json, sys
from pathlib import Path
run = Path(sys.argv[1])
rows = ["| world | last v1 EPE / D1 | mean v1 EPE / D1 | last v2 EPE / D1 | mean v2 EPE / D1 |", "|---|---|---|---|---|"]
for d in sorted(p for p in run.iterdir() if (p / "mean_v2.json").is_file()):
    cells = []
    for w in ("model", "mean"):
        for v in (1, 2):
            m = json.loads((d / f"{w}_v{v}.json").read_text())["mean"]
            cells.append(f"{m['epe_all']:.3f} / {m['d1_all']:.2f}")
    rows.append(f"| {d.name} | " + " | ".join([cells[0], cells[2], cells[1], cells[3]]) + " |")
(run / "table.md").write_text("\n".join(rows) + "\n")
print("\n".join(rows))
PY
