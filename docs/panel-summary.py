#!/usr/bin/env python3
"""Means +- standard errors over the ten guard pairs of a run, from their panels.

Reads DIR/panel-TT-FROM.json (TT = 00..09, FROM = regions, arena), each the --json output of
`territory panel`, and prints one line per figure: the ratios to optimal against the Apollonius
and the straight invader (test start, 100 starts), against the worst learned invader, and the
robustness. Used by docs/exploitability.sh and docs/robust.sh.
Usage: docs/panel-summary.py DIR [LABEL]
"""
import json
import os
import statistics as st
import sys

run = sys.argv[1]
label = sys.argv[2] if len(sys.argv) > 2 else run
for frm in ["regions", "arena"]:
    rows = []
    for t in range(100):
        if not os.path.exists(f"{run}/panel-{t:02d}-{frm}.json"):
            break
        with open(f"{run}/panel-{t:02d}-{frm}.json") as f:
            p = json.load(f)
        r = {x["invader"]: x for x in p["rows"]}
        learned = [x["starts"]["ratio"] for x in p["rows"] if x["invader"].startswith("trial")]
        rows.append({"apollonius, test start": r["apollonius"]["test_ratio"],
                     "apollonius, 100 starts": r["apollonius"]["starts"]["ratio"],
                     "straight, test start": r["straight"]["test_ratio"],
                     "straight, 100 starts": r["straight"]["starts"]["ratio"],
                     "worst learned invader, 100 starts": min(learned) if learned else None,
                     "robustness": p["robustness"]})
    print(f"== {label}: starts from {frm}")
    for k in rows[0]:
        xs = [x[k] for x in rows if x[k] is not None]
        if len(xs) < 2:
            continue
        print(f"{k:36s} mean {st.mean(xs):.3f} +- {st.stdev(xs) / len(xs) ** 0.5:.3f} (SE), "
              f"range {min(xs):.3f} to {max(xs):.3f}")
