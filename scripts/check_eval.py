"""Checks a short `grasp eval --json` run, the closed loop on one scene of every class
(the full evaluation is a benchmark, docs/benchmarks.md; this is its smoke run in the
test command):

- every scene ran to a run summary, and every class of the whole space was drawn;
- no scene reported success on the truth while its true final error exceeds the
  success bounds (1 cm, 3 degrees), and every success has both figures; a lying
  grasp's success also has its fingers judged, within 10 degrees of across the axis;
- every scene in the classes had its target in full view (each camera saw at least
  90 % of it), and every draw set apart as partly hidden did not;
- the success count is printed (not asserted: a handful of scenes is no rate).

Usage: check_eval.py EVAL.json SCENES   (exit status 0 when everything holds)
"""

import json
import math
import sys

CLASSES = {"upright", "leaning", "lying-near-baseline", "lying-other", "box"}
POSITION_M, ANGLE_DEG = 0.01, 3.0
# A lying grasp's fingers across the target's axis (messages::summary::FINGERS_ACROSS_DEG).
FINGERS_DEG = 10.0
FULL_VIEW = 0.9


def main():
    path, scenes = sys.argv[1], int(sys.argv[2])
    with open(path) as f:
        doc = json.load(f)
    runs = doc["runs"]
    problems = []
    if len(runs) != scenes:
        problems.append(f"{len(runs)} runs, expected {scenes}")
    drawn = {r["params"]["class"] for r in runs}
    if scenes >= len(CLASSES) and drawn != CLASSES:
        problems.append(f"classes drawn {sorted(drawn)}, expected {sorted(CLASSES)}")
    hidden = doc.get("hidden_runs", [])
    for i, r in enumerate(runs):
        if min(r["seen_fraction"]) < FULL_VIEW:
            problems.append(f"scene {i}: in the classes, seen {r['seen_fraction']}")
    for r in hidden:
        if min(r["seen_fraction"]) >= FULL_VIEW:
            problems.append(f"scene {r['params']['index']}: set apart, seen {r['seen_fraction']}")
    tagged = [(f"scene {i}", r) for i, r in enumerate(runs)]
    tagged += [(f"scene {r['params']['index']} (partly hidden draw)", r) for r in hidden]
    for tag, r in tagged:
        name = f"{tag} ({r['params']['class']})"
        if r["servo_outcome"] == "no-summary":
            problems.append(f"{name}: no run summary ({r['failure']})")
            continue
        if r["success"]:
            p, a = r["final_position_error_m"], r["final_angle_error_deg"]
            if p is None or a is None or not (math.isfinite(p) and math.isfinite(a)):
                problems.append(f"{name}: success without final errors")
            elif p > POSITION_M or a > ANGLE_DEG:
                problems.append(f"{name}: success at {p * 1e3:.1f} mm, {a:.2f} deg")
            f = r.get("fingers_error_deg")
            if r.get("grasp_class") == "lying" and f is None:
                problems.append(f"{name}: a lying grasp's success without the fingers judged")
            elif f is not None and f > FINGERS_DEG:
                problems.append(f"{name}: success with the fingers {f:.1f} deg from across")
    ok = sum(1 for r in runs if r["success"])
    print(f"short eval: {ok}/{len(runs)} scenes succeeded on the truth, classes {sorted(drawn)}")
    if hidden:
        hok = sum(1 for r in hidden if r["success"])
        print(f"  and {hok}/{len(hidden)} partly hidden draws (set apart)")
    for p in problems:
        print(f"  {p}")
    sys.exit(1 if problems else 0)


if __name__ == "__main__":
    main()
