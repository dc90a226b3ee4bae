#!/usr/bin/env python3
"""Render a `grasp eval --json FILE` result as the Markdown table of docs/benchmarks.md.

Usage: scripts/eval_table.py FILE.json
"""
import json
import sys


def fingers(c):
    # Lying grasps only; older results have no column.
    f = c.get("fingers_error_deg_p90")
    return "–" if f is None or f != f else f"{f:.1f}°"


def row(c):
    runs = c["runs"]
    pct = 100.0 * c["succeeded"] / runs if runs else float("nan")
    return (
        f"| {c['name']} | {runs} | {pct:.0f} % | {c['false_converged']} "
        f"| {c['position_error_mm_p90']:.1f} mm | {c['angle_error_deg_p90']:.2f}° "
        f"| {fingers(c)} "
        f"| {c['target_axis_error_deg_p90']:.2f}° | {c['target_position_error_mm_p90']:.1f} mm "
        f"| {c['elapsed_s_p50']:.1f} s |"
    )


def main():
    if len(sys.argv) != 2:
        sys.exit("usage: eval_table.py FILE.json")
    path = sys.argv[1]
    try:
        with open(path) as f:
            d = json.load(f)
        s = d["summary"]
        rows = [row(c) for c in s["classes"]] + [row(s["all"])]
        # The partly hidden draws, apart (older results have none).
        if s.get("hidden"):
            rows.append(row(s["hidden"]))
    except (OSError, ValueError, KeyError, TypeError) as e:
        sys.exit(f"{path}: not a grasp eval result: {e}")
    print(f"seed {d.get('seed')}, first scene {d.get('first', 0)}, space {d.get('space')}")
    print()
    print("| class | runs | success | false-conv | final pos p90 | final angle p90 "
          "| fingers p90 | target axis p90 | target pos p90 | time p50 |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    first = d.get("first", 0)
    fails = [(first + i, r) for i, r in enumerate(d.get("runs", [])) if not r.get("success")]
    fails += [(r["params"]["index"], r) for r in d.get("hidden_runs", []) if not r.get("success")]
    if fails:
        print()
        for i, r in fails:
            seen = r.get("seen_fraction")
            seen = f", seen {100 * seen[0]:.0f}/{100 * seen[1]:.0f} %" if seen else ""
            print(f"- scene {i} ({r['params']['class']}{seen}): "
                  f"{r.get('failure')}")


if __name__ == "__main__":
    main()
