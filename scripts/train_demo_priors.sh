#!/usr/bin/env bash
# Trains the demo priors checkpoint shipped in sginit_ros/models/ on this CPU, in two stages.
# Stage 1 (DepthNet + PoseNet, guided): 4 epochs, 1980 steps, 46 minutes measured while other
#   work shared the CPU (1.04 s/step idle). Its DepthNet is the shipped one; its PoseNet had
#   collapsed to a constant output (docs/RESULTS.md) and is replaced in stage 2.
# Stage 2 (PoseNet only, fresh weights, against stage 1's fixed DepthNet, so that its translation
#   takes the DepthNet's scale): 200 steps, then one more epoch (495 steps) from there; about
#   1.2 s/step idle. The shipped file is the output of stage 2b.
# Training seeds 100 and 101 of every preset; benchmarks use seeds 1-3 and the demo seed 9001, never these.
# GUIDANCE=none trains the same schedule without the simulated zero-shot guidance (the ablation's
# unguided checkpoint): stage 1 learns from the photometric loss alone.
# THREADS=N caps torch's threads (default: torch's own choice).
# Usage: [GUIDANCE=none] [THREADS=N] scripts/train_demo_priors.sh WORKDIR OUT.pt
set -euo pipefail
work=${1:?work folder}; out=${2:?output checkpoint}
sginit=${SGINIT:-sginit}
guidance=${GUIDANCE:-simulated}
threads=(); [ -n "${THREADS:-}" ] && threads=(--threads "$THREADS")
case $guidance in simulated|none) ;; *) echo "GUIDANCE must be simulated or none, not $guidance" >&2; exit 2;; esac
inputs=(); guides=()
for preset in urban turns fast dynamic lowtexture; do
  for seed in 100 101; do
    d=$work/train/${preset}_${seed}; z=$work/zs2/${preset}_${seed}
    [ -d "$d" ] || $sginit synth --out "$d" --preset $preset --seed $seed --frames 200 --size 96x320 >/dev/null
    [ "$guidance" = none ] || [ -d "$z" ] || $sginit zero-shot-sim --input "$d" --out "$z" --seed 7 >/dev/null
    inputs+=("$d"); guides+=("$z")
  done
done
guide_args=(--zero-shot "${guides[@]}" --si-weight 0.5)
[ "$guidance" = none ] && guide_args=()
stage1=$work/stage1.pt; stage2a=$work/stage2a.pt
$sginit train --input "${inputs[@]}" "${guide_args[@]}" --size 96x320 --batch 4 \
  --epochs 4 --lr 1e-4 --seed 0 --half "${threads[@]}" --out "$stage1"
$sginit train --input "${inputs[@]}" --size 96x320 --batch 4 --lr 1e-4 --epochs 1 --max-steps 200 \
  --init-from "$stage1" --freeze-depth --new-pose --seed 0 "${threads[@]}" --out "$stage2a"
$sginit train --input "${inputs[@]}" --size 96x320 --batch 4 --lr 1e-4 --epochs 1 \
  --init-from "$stage2a" --freeze-depth --seed 1 --half "${threads[@]}" --out "$out"
