#!/bin/sh
# Regenerates the numbers of "Guards that hold" in docs/reproduction.md: for one training
# setting, the ten guard pairs of `train --trials 10 --epochs E --seed 1 ARGS...`, each against
# the panel (apollonius, straight, and the learned invaders of the paper's run, the same for
# every setting) from the test start and 100 starts (seed 1) from the training regions, then
# across the arena; prints means +- standard errors over the ten pairs.
# Usage: docs/robust.sh OUT_DIR NAME EPOCHS [TRAIN_ARGS...] (the binary: $TERRITORY, default
# `territory`). The paper's run is OUT_DIR/paper-500 (NAME paper, EPOCHS 500, no TRAIN_ARGS); make
# it first.
set -eu
bin=${TERRITORY:-territory}
out=$1 name=$2 epochs=$3
shift 3
run="$out/$name-$epochs"
mkdir -p "$run"
"$bin" train --trials 10 --epochs "$epochs" --seed 1 "$@" --out "$run/train" --json > "$run/train.json"
for from in regions arena; do
  for t in 00 01 02 03 04 05 06 07 08 09; do
    "$bin" panel --guards "frozen:$run/train/policies/trial-$t.json" --invaders-from "$out/paper-500/train" \
      --starts 100 --seed 1 --starts-from "$from" --json > "$run/panel-$t-$from.json"
  done
done
python3 - "$run" <<'PY'
import json, statistics as st, sys
run = sys.argv[1]
for frm in ["regions", "arena"]:
    rows = []
    for t in range(10):
        p = json.load(open(f"{run}/panel-{t:02d}-{frm}.json"))
        r = {x["invader"]: x for x in p["rows"]}
        learned = [x["starts"]["ratio"] for x in p["rows"] if x["invader"].startswith("trial")]
        rows.append({"apollonius, test start": r["apollonius"]["test_ratio"],
                     "apollonius, 100 starts": r["apollonius"]["starts"]["ratio"],
                     "straight, test start": r["straight"]["test_ratio"],
                     "straight, 100 starts": r["straight"]["starts"]["ratio"],
                     "worst learned invader, 100 starts": min(learned),
                     "robustness": p["robustness"]})
    print(f"== {run}: starts from {frm}")
    for k in rows[0]:
        xs = [x[k] for x in rows]
        print(f"{k:36s} {st.mean(xs):.3f} +- {st.stdev(xs) / len(xs) ** 0.5:.3f} (range {min(xs):.2f} to {max(xs):.2f})")
PY
