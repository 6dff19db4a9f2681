#!/usr/bin/env bash
# The DAgger chain of policies/map/checkpoints/MODEL_CARD.md ("DAgger chain"), not the shipped recipe:
# expert data and a first model, then rounds in which the latest model drives, the expert
# labels every state it visits, and the model is retrained or fine-tuned on everything so far.
# Usage: [R1_EPOCHS=8] [R2_EPOCHS=16] scripts/train_map_intersection.sh [WORKDIR]
# The defaults are the card's full chain (second session; round 0 then ran with one thread):
# training 15.6 + 11.3 + ~29 + 10.6 + 9.7 + 7.7 min here. R1_EPOCHS=4 R2_EPOCHS=8 is the card's
# fourth-session chain (this script up to round 2's collection, then its remaining commands):
# 9.1 + 5.5 + 13.0 + 10.0 + 10.2 + 8.3 = 56.2 min of training, 23.7 min of collection.
# The card's "shortened" chain instead replaces round 2 by:
# train ... --epochs 4 --lr 5e-4 --shift-px 3 --init-from round1.safetensors.
set -euo pipefail
W=${1:-runs/train-map}
R1_EPOCHS=${R1_EPOCHS:-8}
R2_EPOCHS=${R2_EPOCHS:-16}
D=$W/data
mkdir -p "$W"
collect() { map-sim collect --scenario intersection "$@"; }
train() { map-sim train --config small --fusion adaptive --seed 0 "$@"; }

# Round 0: 200 expert episodes; the model trained on them alone (= the shipped checkpoint's recipe).
collect --episodes 200 --seed 1000 --out "$D/expert"
train --data "$D/expert" --epochs 8 --lr 1e-3 --threads 2 --out "$W/round0.safetensors"
ALL=(--data "$D/expert")

# Round 1: round 0 drives 120 episodes; a fresh model on expert + DAgger data.
collect --episodes 60 --seed 1400 --driver map --driver-checkpoint "$W/round0.safetensors" --out "$D/dagger-1a"
collect --episodes 60 --seed 1460 --driver map --driver-checkpoint "$W/round0.safetensors" --out "$D/dagger-1b"
ALL+=(--data "$D/dagger-1a" --data "$D/dagger-1b")
train "${ALL[@]}" --epochs "$R1_EPOCHS" --lr 1e-3 --threads 2 --out "$W/round1.safetensors"

# Round 2: round 1 drives; a fresh model with lateral shift augmentation.
collect --episodes 120 --seed 1520 --driver map --driver-checkpoint "$W/round1.safetensors" --out "$D/dagger-2"
ALL+=(--data "$D/dagger-2")
train "${ALL[@]}" --epochs "$R2_EPOCHS" --lr 1e-3 --threads 2 --shift-px 3 --out "$W/round2.safetensors"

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
