#!/usr/bin/env bash
# Fine-tunes the shipped demo priors on real video (the Malaga extract in ../shared/data/malaga07)
# together with the synthetic drives they were trained on: DepthNet + PoseNet from
# sginit_ros/models/demo_priors.pt, 2 epochs over malaga07 (no guidance: nothing to make it from
# without downloads) and the ten synthetic training drives (with their simulated zero-shot
# guidance), mixed in every batch; 2048 steps, about 50 min on 2 idle cores (1.4 s a step).
# No second stage: the demo recipe's fresh PoseNet against a fixed DepthNet was needed because its
# from-scratch PoseNet collapsed; this one starts from that trained PoseNet and keeps its scale.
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
common=(--input "${inputs[@]}" --size 96x320 --crop 0.64 --batch 4 --lr 1e-4 "${threads[@]}")
# an interrupted run continues from its .resume.pt
resume=(--init-from "$start"); [ -f "${out%.pt}.resume.pt" ] && resume=(--resume "${out%.pt}.resume.pt")
$sginit train "${common[@]}" --zero-shot "${guides[@]}" --si-weight 0.5 --epochs 2 "${resume[@]}" \
  --seed 0 --half --out "$out"
