#!/usr/bin/env bash
# The shipped `map` checkpoint's recipe (policies/map/checkpoints/MODEL_CARD.md), recipe
# `dagger-8-consolidated` in map_sim/study/recipe.py, run by `map-sim chain`: expert data and a first
# model, then rounds in which the latest model drives 120 episodes, the expert labels every state it
# visits with its own plan, and the model is retrained (rounds 1-2) or fine-tuned (rounds 3-8) on
# everything collected so far; round 9 collects nothing and fine-tunes one epoch on the expert data
# and the last four collections. The last round's weights, WORKDIR/round9.safetensors, are the
# shipped file (RECIPE=dagger-8 stops at round 8, the recipe of the heads shipped before).
# Usage: [FUSION=adaptive|no_pom|no_ep|univ2x] [RECIPE=dagger-8-consolidated] [SCENARIO=intersection-v2] [WORKERS=2] [BEV_SIGNALS=1] scripts/train_map_intersection.sh [WORKDIR]
# BEV_SIGNALS=1 collects (and so trains and drives) with the BEV's signals channel, for SUMO's
# signalised junctions (SCENARIO=sumo-intersection); such a head is benched with --bev-signals.
# Every seed of the recipe is in SCENARIO's train split (collect refuses test episodes); on the
# generated intersection-v2 the train seeds drive train maps only, so no test map is ever seen in
# training. Collection runs on WORKERS processes; the data is identical on any executor and worker
# count. Measured here for FUSION=adaptive (2 threads, nothing else running): training 9.1 + 5.5 +
# 13.0 + 5.0 + 2.7 + 3.2 + 3.7 + 4.6 + 4.7 = 51.5 min for rounds 0-8 (dagger-8), collection 33.2 min; round 9
# about 5 min more. Each head drives its own
# chain: the shipped univ2x-head is FUSION=univ2x (model card).
# Rerunning the script resumes it: a collection marked COMPLETE is kept (an unfinished one is
# collected again from scratch; collection is deterministic), and every training resumes from its
# last finished epoch (a finished one is left as it is).
set -euo pipefail
declare -A HEAD=([adaptive]=map [no_pom]=map-no-pom [no_ep]=map-no-ep [univ2x]=univ2x-head)
exec map-sim chain --recipe "${RECIPE:-dagger-8-consolidated}" --head "${HEAD[${FUSION:-adaptive}]}" --scenario "${SCENARIO:-intersection-v2}" \
  --workers "${WORKERS:-2}" ${BEV_SIGNALS:+--bev-signals} --out "${1:-runs/train-map}"
