#!/bin/sh
# Regenerates the numbers of "Guards that hold" in docs/reproduction.md: for one training
# setting, the ten guard pairs of `train --trials 10 --epochs E --seed 1 ARGS...`, each against
# the panel (apollonius, straight, and the learned invaders of the paper's run, the same for
# every setting) from the test start and 100 starts (seed 1) from the training regions, then
# across the arena; prints means +- standard errors over the ten pairs.
# Usage: [SEED=S] [TRIALS=N] docs/robust.sh OUT_DIR NAME EPOCHS [TRAIN_ARGS...] (training seed
# S, default 1, and N trials, default 10; the binary: $TERRITORY, default
# `territory`). The paper's run is OUT_DIR/paper-500 (NAME paper, EPOCHS 500, no TRAIN_ARGS); make
# it first.
set -eu
bin=${TERRITORY:-territory}
seed=${SEED:-1} trials=${TRIALS:-10}
out=$1 name=$2 epochs=$3
shift 3
run="$out/$name-$epochs${SEED:+-s$seed}"
mkdir -p "$run"
"$bin" train --trials "$trials" --epochs "$epochs" --seed "$seed" "$@" --out "$run/train" --json > "$run/train.json"
# The panel plays the scenario the guards were trained in: the same `--set`s (an input the
# guards were given, such as facl.guard_inputs, must be there to load them).
sets=""
while [ $# -gt 0 ]; do
  if [ "$1" = --set ]; then sets="$sets --set $2"; shift; fi
  shift
done
for from in regions arena; do
  for t in $(seq -f %02g 0 $((trials - 1))); do
    # shellcheck disable=SC2086 # $sets is a list of words
    "$bin" panel --guards "frozen:$run/train/policies/trial-$t.json" --invaders-from "$out/paper-500/train" \
      --starts 100 --seed 1 --starts-from "$from" $sets --json > "$run/panel-$t-$from.json"
  done
done
python3 "$(dirname "$0")/panel-summary.py" "$run"
