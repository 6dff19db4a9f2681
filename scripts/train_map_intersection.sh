#!/usr/bin/env bash
# Reproduces the shipped MAP checkpoint (policies/map/checkpoints/MODEL_CARD.md):
# expert data, two DAgger rounds, then one training run on everything collected.
# Usage: scripts/train_map_intersection.sh [WORKDIR]   (about 1 h 10 min on 2 CPU cores)
set -euo pipefail
W=${1:-runs/train-map}
D=$W/data
mkdir -p "$W"

# 1. Expert demonstrations, and a first model trained on them alone.
map-sim collect --scenario intersection --episodes 200 --seed 1000 --out "$D/intersection-s1000-n200"
map-sim train --data "$D/intersection-s1000-n200" --config small --epochs 8 --lr 1e-3 --seed 0 --threads 1 \
              --out "$W/round0.safetensors"

# 2. DAgger round 1: round 0 drives, the expert labels the states it visits; retrain on both.
map-sim collect --scenario intersection --episodes 60 --seed 1400 --driver map --driver-checkpoint "$W/round0.safetensors" --out "$D/dagger-a"
map-sim collect --scenario intersection --episodes 60 --seed 1460 --driver map --driver-checkpoint "$W/round0.safetensors" --out "$D/dagger-b"
map-sim train --data "$D/intersection-s1000-n200" --data "$D/dagger-a" --data "$D/dagger-b" --config small \
              --epochs 8 --lr 1e-3 --seed 0 --threads 2 --out "$W/round1.safetensors"

# 3. DAgger round 2: round 1 drives; the final model trains on all four directories.
map-sim collect --scenario intersection --episodes 120 --seed 1520 --driver map --driver-checkpoint "$W/round1.safetensors" --out "$D/dagger-r2"
map-sim train --data "$D/intersection-s1000-n200" --data "$D/dagger-a" --data "$D/dagger-b" --data "$D/dagger-r2" \
              --config small --epochs 16 --lr 1e-3 --seed 0 --threads 2 --out "$W/map-small-intersection.safetensors"
