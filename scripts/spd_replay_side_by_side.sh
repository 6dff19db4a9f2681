#!/usr/bin/env bash
# Closed loop on exported SPD replays beside open loop (README, "Closed loop on SPD replays"):
# export the test episodes of intersection (generated maps) and sumo-intersection (signals,
# pedestrians) as V2X-Seq-SPD trees, then run map, univ2x-head, ad-mlp (with the expert and constant
# velocity) and log-replay closed loop on every test sequence in both agent modes, each also
# scored open loop on the same sequences (--openloop). Everything lands under OUT.
set -euo pipefail
OUT=${1:-runs/spd-side-by-side}
WORKERS=${WORKERS:-2}
run=(--executor process --workers "$WORKERS")
[ -e "$OUT/spd-intersection" ] || map-sim export-spd --scenario intersection --seed 200000 --episodes 20 --out "$OUT/spd-intersection" "${run[@]}"
[ -e "$OUT/spd-sumo" ] || map-sim export-spd --scenario sumo-intersection --seed 200000 --episodes 10 --out "$OUT/spd-sumo" "${run[@]}"
for tree in intersection sumo; do
  for agents in log reactive; do
    at="$OUT/$tree-$agents"
    map-sim bench --scenario spd-replay --spd "$OUT/spd-$tree" --agents "$agents" --policy map --openloop --out "$at/map" "${run[@]}"
    for policy in univ2x-head ad-mlp log-replay; do
      map-sim bench --scenario spd-replay --spd "$OUT/spd-$tree" --agents "$agents" --policy "$policy" --no-calibrate --openloop --out "$at/$policy" "${run[@]}"
    done
  done
done
