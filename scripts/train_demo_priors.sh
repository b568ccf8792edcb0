#!/usr/bin/env bash
# Trains the demo priors checkpoint shipped in sginit_ros/models/ from scratch
# on this CPU (4 epochs, 1980 steps: 46 minutes measured while other work shared the CPU; 1.04 s/step idle).
# Training seeds 100 and 101 of every
# preset; benchmarks use seeds 1-3 and the demo seed 9001, never these.
# Usage: scripts/train_demo_priors.sh WORKDIR OUT.pt
set -euo pipefail
work=${1:?work folder}; out=${2:?output checkpoint}
sginit=${SGINIT:-sginit}
inputs=(); guides=()
for preset in urban turns fast dynamic lowtexture; do
  for seed in 100 101; do
    d=$work/train/${preset}_${seed}; z=$work/zs2/${preset}_${seed}
    [ -d "$d" ] || $sginit synth --out "$d" --preset $preset --seed $seed --frames 200 --size 96x320 >/dev/null
    [ -d "$z" ] || $sginit zero-shot-sim --input "$d" --out "$z" --seed 7 >/dev/null
    inputs+=("$d"); guides+=("$z")
  done
done
$sginit train --input "${inputs[@]}" --zero-shot "${guides[@]}" --size 96x320 --batch 4 \
  --epochs 4 --lr 1e-4 --si-weight 0.5 --seed 0 --half --out "$out" "${@:3}"
