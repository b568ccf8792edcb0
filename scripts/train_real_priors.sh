#!/usr/bin/env bash
# Fine-tunes the shipped demo priors on real video (the Malaga extract in ../shared/data/malaga07)
# together with the synthetic drives they were trained on, in two stages like the demo recipe:
# Stage 1 (DepthNet + PoseNet, from sginit_ros/models/demo_priors.pt): 2 epochs over malaga07
#   (no guidance: nothing to make it from without downloads) and the ten synthetic training drives
#   (with their simulated zero-shot guidance), mixed in every batch.
# Stage 2 (a fresh PoseNet against stage 1's fixed DepthNet, so that its translation takes that
#   DepthNet's scale): 200 steps, then one more epoch from there.
# Malaga's 640x480 frames are cropped to the working aspect ratio (a 640x192 band centred at 0.64
# of the height, where the horizon is) and resized to 96x320; run the engine on malaga07 with the
# same crop: `sginit run --input ../shared/data/malaga07 --crop 0.64`. kitti_seq_a is never
# trained on; the synthetic seeds are 100 and 101 of every preset, as in the demo recipe.
# Usage: [THREADS=N] [MALAGA=DIR] scripts/train_real_priors.sh WORKDIR OUT.pt
set -euo pipefail
work=${1:?work folder}; out=${2:?output checkpoint}
sginit=${SGINIT:-sginit}
here=$(cd "$(dirname "$0")/.." && pwd)
malaga=${MALAGA:-$here/../shared/data/malaga07}
start=${START:-$here/sginit_ros/models/demo_priors.pt}
threads=(); [ -n "${THREADS:-}" ] && threads=(--threads "$THREADS")
[ -d "$malaga/images" ] || { echo "no Malaga frames at $malaga (set MALAGA=DIR)" >&2; exit 2; }
inputs=("$malaga"); guides=(none)
for preset in urban turns fast dynamic lowtexture; do
  for seed in 100 101; do
    d=$work/train/${preset}_${seed}; z=$work/zs2/${preset}_${seed}
    [ -d "$d" ] || $sginit synth --out "$d" --preset $preset --seed $seed --frames 200 --size 96x320 >/dev/null
    [ -d "$z" ] || $sginit zero-shot-sim --input "$d" --out "$z" --seed 7 >/dev/null
    inputs+=("$d"); guides+=("$z")
  done
done
stage1=$work/real_stage1.pt; stage2a=$work/real_stage2a.pt
common=(--input "${inputs[@]}" --size 96x320 --crop 0.64 --batch 4 --lr 1e-4 "${threads[@]}")
$sginit train "${common[@]}" --zero-shot "${guides[@]}" --si-weight 0.5 --epochs 2 --init-from "$start" \
  --seed 0 --half --out "$stage1"
$sginit train "${common[@]}" --epochs 1 --max-steps 200 --init-from "$stage1" --freeze-depth --new-pose \
  --seed 0 --out "$stage2a"
$sginit train "${common[@]}" --epochs 1 --init-from "$stage2a" --freeze-depth --seed 1 --half --out "$out"
