#!/usr/bin/env bash
# The DAgger chain of policies/map/checkpoints/MODEL_CARD.md ("DAgger chain"), not the shipped recipe:
# expert data and a first model, then rounds in which the latest model drives, the expert
# labels every state it visits, and the model is retrained or fine-tuned on everything so far.
# Usage: scripts/train_map_intersection.sh [WORKDIR]
# Measured here (2 cores): collection ~3–5 min per step; training 15.6 + 11.3 + ~29 + 10.6 + 9.7 + 7.7 min
# (round 2 recorded 42.3 min, slowed by a parallel run). The model card's "shortened" chain
# replaces round 2 by: train ... --epochs 4 --lr 5e-4 --shift-px 3 --init-from round1.safetensors.
set -euo pipefail
W=${1:-runs/train-map}
D=$W/data
mkdir -p "$W"
collect() { map-sim collect --scenario intersection "$@"; }
train() { map-sim train --config small --fusion adaptive --seed 0 "$@"; }

# Round 0: 200 expert episodes; the model trained on them alone (= the shipped checkpoint's recipe).
collect --episodes 200 --seed 1000 --out "$D/expert"
train --data "$D/expert" --epochs 8 --lr 1e-3 --threads 2 --out "$W/round0.safetensors"
ALL=(--data "$D/expert")

# Round 1: round 0 drives 120 episodes; a fresh 4-epoch model on expert + DAgger data (it only
# has to drive round 2's collection).
collect --episodes 60 --seed 1400 --driver map --driver-checkpoint "$W/round0.safetensors" --out "$D/dagger-1a"
collect --episodes 60 --seed 1460 --driver map --driver-checkpoint "$W/round0.safetensors" --out "$D/dagger-1b"
ALL+=(--data "$D/dagger-1a" --data "$D/dagger-1b")
train "${ALL[@]}" --epochs 4 --lr 1e-3 --threads 2 --out "$W/round1.safetensors"

# Round 2: round 1 drives; a fresh 12-epoch model with lateral shift augmentation.
collect --episodes 120 --seed 1520 --driver map --driver-checkpoint "$W/round1.safetensors" --out "$D/dagger-2"
ALL+=(--data "$D/dagger-2")
train "${ALL[@]}" --epochs 12 --lr 1e-3 --threads 2 --shift-px 3 --out "$W/round2.safetensors"

# Rounds 3, 4 and 5: the previous round drives; fine-tune it on everything so far.
collect --episodes 120 --seed 1640 --driver map --driver-checkpoint "$W/round2.safetensors" --out "$D/dagger-3"
ALL+=(--data "$D/dagger-3")
train "${ALL[@]}" --epochs 4 --lr 3e-4 --threads 2 --shift-px 3 --init-from "$W/round2.safetensors" --out "$W/round3.safetensors"
collect --episodes 120 --seed 1760 --driver map --driver-checkpoint "$W/round3.safetensors" --out "$D/dagger-4"
ALL+=(--data "$D/dagger-4")
train "${ALL[@]}" --epochs 3 --lr 3e-4 --threads 2 --shift-px 3 --init-from "$W/round3.safetensors" --out "$W/round4.safetensors"
collect --episodes 120 --seed 1880 --driver map --driver-checkpoint "$W/round4.safetensors" --out "$D/dagger-5"
ALL+=(--data "$D/dagger-5")
train "${ALL[@]}" --epochs 2 --lr 3e-4 --threads 2 --shift-px 3 --init-from "$W/round4.safetensors" --out "$W/round5.safetensors"
