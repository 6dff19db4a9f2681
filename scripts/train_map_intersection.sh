#!/usr/bin/env bash
# The shipped `map` checkpoint's recipe (policies/map/checkpoints/MODEL_CARD.md, "Recipe"): a DAgger
# chain. Expert data and a first model, then rounds in which the latest model drives 120 episodes,
# the expert labels every state it visits with its own plan, and the model is retrained (rounds
# 1-2) or fine-tuned (rounds 3-8) on everything collected so far. The last round's weights,
# WORKDIR/round8.safetensors, are the shipped file.
# Usage: [FUSION=adaptive|no_pom|no_ep|univ2x] [SCENARIO=intersection-v2] [WORKERS=2] [BEV_SIGNALS=1] scripts/train_map_intersection.sh [WORKDIR]
# BEV_SIGNALS=1 collects (and so trains and drives) with the BEV's signals channel, for SUMO's
# signalised junctions (SCENARIO=sumo-intersection); such a head is benched with --bev-signals.
# Every seed below is in SCENARIO's train split (collect refuses test episodes); on the generated
# intersection-v2 the train seeds drive train maps only, so no test map is ever seen in training.
# Collection runs on WORKERS processes; the data is identical on any executor and worker count.
# Measured here for FUSION=adaptive (2 threads, nothing else running): training 9.1 + 5.5 + 13.0
# + 5.0 + 2.7 + 3.2 + 3.7 + 4.6 + 4.7 = 51.5 min, collection 33.2 min. The other heads drive their
# own chains (--driver is the head's policy): the shipped univ2x-head is FUSION=univ2x (model card);
# no_pom and no_ep have not been run yet.
# Rerunning the script resumes it: a collection marked COMPLETE is kept (an unfinished one is
# collected again from scratch; collection is deterministic), and every training resumes from its
# last finished epoch (map-sim train --resume; a finished one is left as it is).
set -euo pipefail
W=${1:-runs/train-map}
FUSION=${FUSION:-adaptive}
declare -A DRIVER=([adaptive]=map [no_pom]=map-no-pom [no_ep]=map-no-ep [univ2x]=univ2x-head)
D=$W/data
mkdir -p "$W"
SCENARIO=${SCENARIO:-intersection-v2}
WORKERS=${WORKERS:-2}
SIGNALS=()
if [ -n "${BEV_SIGNALS:-}" ]; then SIGNALS=(--bev-signals); fi
collect() { map-sim collect --scenario "$SCENARIO" --workers "$WORKERS" "${SIGNALS[@]}" "$@"; }
collect_to() {  # collect_to OUT ARGS...: collect ARGS into OUT unless OUT is already complete
  local out=$1; shift
  if [ -e "$out/COMPLETE" ]; then echo "kept $out (complete)"; return; fi
  rm -rf "$out"
  collect "$@" --out "$out"
  touch "$out/COMPLETE"
}
train() { map-sim train --config small --fusion "$FUSION" --seed 0 --threads 2 --resume "$@"; }
drive() { collect_to "$4" --episodes "$1" --seed "$2" --driver "${DRIVER[$FUSION]}" --driver-checkpoint "$3"; }

# Round 0: 200 expert episodes; a model trained on them alone.
collect_to "$D/expert" --episodes 200 --seed 1000
train --data "$D/expert" --epochs 8 --lr 1e-3 --out "$W/round0.safetensors"
ALL=(--data "$D/expert")

# Round 1: round 0 drives 120 episodes; a fresh model on expert + DAgger data (it only drives round 2).
drive 60 1400 "$W/round0.safetensors" "$D/dagger-1a"
drive 60 1460 "$W/round0.safetensors" "$D/dagger-1b"
ALL+=(--data "$D/dagger-1a" --data "$D/dagger-1b")
train "${ALL[@]}" --epochs 4 --lr 1e-3 --out "$W/round1.safetensors"

# Round 2: round 1 drives; a fresh model with lateral shift augmentation (the base of every fine-tune).
drive 120 1520 "$W/round1.safetensors" "$D/dagger-2"
ALL+=(--data "$D/dagger-2")
train "${ALL[@]}" --epochs 8 --lr 1e-3 --shift-px 3 --out "$W/round2.safetensors"

# Rounds 3-8: the previous round drives; fine-tune it on everything so far (2 epochs, then 1).
seed=1640
for round in 3 4 5 6 7 8; do
  prev=$W/round$((round - 1)).safetensors
  drive 120 "$seed" "$prev" "$D/dagger-$round"
  ALL+=(--data "$D/dagger-$round")
  epochs=$([ "$round" = 3 ] && echo 2 || echo 1)
  train "${ALL[@]}" --epochs "$epochs" --lr 3e-4 --shift-px 3 --init-from "$prev" --out "$W/round$round.safetensors"
  seed=$((seed + 120))
done
