#!/usr/bin/env bash
# Reproduces the figures of docs/reproduction.md: the paper's two experiments at full size
# (10 trials x 500 epochs) for seeds 1..N, and the variants DESIGN.md asks to report.
# Usage: docs/reproduce.sh [OUT_DIR] [SEEDS]   (defaults: /tmp/territory-repro, 12)
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-/tmp/territory-repro}
seeds=${2:-12}
cargo build --release --locked --bins -q
bin=target/release/territory
mkdir -p "$out"
run() { # name scenario seed [extra args]
  local name=$1 scenario=$2 seed=$3; shift 3
  "$bin" train -s "$scenario" --trials 10 --epochs 500 --seed "$seed" --out "$out/$name-$seed" --json "$@" > "$out/$name-$seed.json"
}
for s in $(seq 1 "$seeds"); do
  run two paper-two-guards "$s"
  run one paper-one-guard "$s"
  run two-ends paper-two-guards "$s" --set facl.angle_partition=ends
  run two-slide paper-two-guards "$s" --set arena_rule=slide
  run one-ends paper-one-guard "$s" --set facl.angle_partition=ends
  run one-slide paper-one-guard "$s" --set arena_rule=slide
done
"$bin" eval -s paper-two-guards > "$out/optimal-two.json"
"$bin" eval -s paper-one-guard > "$out/optimal-one.json"
"$bin" eval -s paper-two-guards --set apollonius.boundary=circle > "$out/optimal-two-circle.json"
python3 - "$out" "$seeds" <<'PY'
import json, statistics as st, sys
out, seeds = sys.argv[1], int(sys.argv[2])
for name in ["two", "two-ends", "two-slide", "one", "one-ends", "one-slide"]:
    rows = [json.load(open(f"{out}/{name}-{s}.json")) for s in range(1, seeds + 1)]
    means = [r["final_mean_payoff"] for r in rows]
    ses = [r["final_stderr"] for r in rows]
    w = [r["window_outcomes"] for r in rows]
    tot = sum(sum(x.values()) for x in w)
    frac = lambda k: sum(x[k] for x in w) / tot
    print(f"{name:10s} final mean over seeds {st.mean(means):.3f} (sd {st.pstdev(means):.3f}, range {min(means):.2f}..{max(means):.2f}), "
          f"typical SE {st.median(ses):.2f}, last-100 outcomes: captured {frac('captured'):.1%} reached {frac('reached'):.1%} timeout {frac('timeout'):.1%}, "
          f"wrap disagreement {st.mean(r['wrap_disagreement'] for r in rows):.1%}, wall {st.median(r['wall_seconds'] for r in rows):.2f} s, optimal {rows[0]['optimal_payoff']:.3f}")
for f in ["optimal-two", "optimal-one", "optimal-two-circle"]:
    r = json.load(open(f"{out}/{f}.json"))
    print(f"{f}: {r['outcome']} at {r['payoff']:.4f} after {r['time']:.2f} s")
PY
