#!/usr/bin/env python3
"""Frame-by-frame conformance of `grasp track` with OpenCV's camshift sample (cv2).

Usage: scripts/.venv/bin/python scripts/camshift_conformance.py PATH/TO/grasp
       scripts/.venv/bin/python scripts/camshift_conformance.py --hsv-digest

Generates synthetic 640x480 sequences (moving / rotating / scaling ellipses, leaving
the image partly and wholly, empty frames, a nearby-hue distractor, noise and clutter,
hue gradients with 26 bins, a huge target with 180 bins) into a temp dir, runs cv2's
pipeline exactly like samples/python/camshift.py and `grasp track` (fast path, and
`--reference` three-pass path) on the same PNGs, and compares frame by frame:
identical integer windows, and on those frames box centre/size within 1e-3 px and angle
within 1e-3 deg (lost iff cv2 returns the all-zero box). Exits non-zero if fewer than
99% of frames have identical windows or any identical-window frame fails the box
tolerance. Every mismatching frame is printed.

IPP: cv2.setUseOptimized(False) for the strict comparison. With IPP on, cv2.moments'
central moments differ from the plain C++ path by a few ULP (OpenCV's own code, not a
different algorithm), which can flip a cvRound tie in the window update; the script
also reports the IPP-on agreement for information, without gating on it.
"""

import argparse
import json
import math
import subprocess
import sys
import tempfile

import numpy as np

import camshift_common as cc

TOL_PX = 1e-3
TOL_DEG = 1e-3


def hsv_digest():
    import cv2
    i = np.arange(1 << 24, dtype=np.uint64)
    r = (i >> np.uint64(16)).astype(np.uint8)
    g = ((i >> np.uint64(8)) & np.uint64(255)).astype(np.uint8)
    b = (i & np.uint64(255)).astype(np.uint8)
    bgr = np.stack([b, g, r], axis=-1).reshape(4096, 4096, 3)
    hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV).reshape(-1, 3).astype(np.uint64)
    w = i * np.uint64(2654435761) + np.uint64(1)
    val = ((hsv[:, 0] << np.uint64(16)) | (hsv[:, 1] << np.uint64(8)) | hsv[:, 2]) + np.uint64(1)
    print(int(np.sum(w * val, dtype=np.uint64)))


def simd_paths(grasp):
    """The row kernels this CPU runs, narrowest first, as `grasp track --list-simd` says."""
    p = subprocess.run([grasp, "track", "--list-simd"], capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"grasp track --list-simd failed: {p.stderr.strip()}")
    return json.loads(p.stdout)


def run_grasp(grasp, seq, directory, reference, simd=None):
    x, y, w, h = seq.roi
    cmd = [grasp, "track", "--frames", directory, "--roi", f"{x},{y},{w},{h}",
           "--bins", str(seq.bins), "--smin", str(seq.smin), "--vmin", str(seq.vmin),
           "--vmax", str(seq.vmax), "--iterations", "10", "--epsilon", "1"]
    if reference:
        cmd.append("--reference")
    if simd:
        cmd += ["--simd", simd]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"grasp track failed on {seq.name}: {p.stderr.strip()}")
    return [json.loads(line) for line in p.stdout.splitlines() if line.strip()]


def angle_diff(a, b):
    d = abs(a - b) % 180.0
    return min(d, 180.0 - d)


def compare(seq, ref, ours):
    """Returns (n, same_window, box_ok, box_exact, box_checked, problems)."""
    problems = []
    same = box_ok = exact = checked = 0
    if len(ours) != len(ref):
        problems.append(f"  {seq.name}: {len(ours)} frames from grasp, {len(ref)} from cv2")
    for i, ((win, box), o) in enumerate(zip(ref, ours)):
        ow = tuple(o["window"])
        if ow != win:
            problems.append(f"  {seq.name} frame {i} ({o['frame']}): window cv2 {win} grasp {ow}")
            continue
        same += 1
        checked += 1
        cv_lost = cc.box_is_empty(box)
        if cv_lost or o["lost"]:
            if cv_lost and o["lost"]:
                box_ok += 1
                exact += 1
            else:
                problems.append(f"  {seq.name} frame {i}: lost cv2 {cv_lost} grasp {o['lost']}")
            continue
        (cx, cy), (bw, bh), ang = box
        errs = [abs(cx - o["center"][0]), abs(cy - o["center"][1]),
                abs(bw - o["size"][0]), abs(bh - o["size"][1])]
        p1, p2 = cc.major_axis(box)
        errs_p = [abs(p1[0] - o["p1"][0]), abs(p1[1] - o["p1"][1]),
                  abs(p2[0] - o["p2"][0]), abs(p2[1] - o["p2"][1])]
        da = angle_diff(ang, o["angle"])
        if max(errs + errs_p) <= TOL_PX and da <= TOL_DEG:
            box_ok += 1
            if (cx, cy, bw, bh, ang) == (o["center"][0], o["center"][1], o["size"][0],
                                         o["size"][1], o["angle"]):
                exact += 1
        else:
            problems.append(f"  {seq.name} frame {i}: box cv2 {box} grasp center {o['center']} "
                            f"size {o['size']} angle {o['angle']} (max err {max(errs + errs_p):.3g} px, "
                            f"{da:.3g} deg)")
    return len(ref), same, box_ok, exact, checked, problems


def check_errors(grasp, good_dir):
    """Bad input must fail with a message naming the file, flag or value."""
    import os
    cases = []
    with tempfile.TemporaryDirectory() as t:
        empty = os.path.join(t, "empty")
        os.mkdir(empty)
        bad = os.path.join(t, "bad")
        os.mkdir(bad)
        with open(os.path.join(bad, "00000.png"), "wb") as f:
            f.write(b"not a png")
        mixed = os.path.join(t, "mixed")
        os.mkdir(mixed)
        import cv2
        cv2.imwrite(os.path.join(mixed, "a.png"), np.zeros((48, 64, 3), np.uint8))
        cv2.imwrite(os.path.join(mixed, "b.png"), np.zeros((48, 65, 3), np.uint8))
        cases = [
            (["--frames", os.path.join(t, "missing"), "--roi", "0,0,4,4"], "missing"),
            (["--frames", empty, "--roi", "0,0,4,4"], "no .png"),
            (["--frames", good_dir, "--roi", "600,0,100,10"], "--roi"),
            (["--frames", good_dir, "--roi", "0,0,10,10", "--bins", "0"], "--bins"),
            (["--frames", bad, "--roi", "0,0,4,4"], "00000.png"),
            (["--frames", mixed, "--roi", "0,0,4,4"], "b.png"),
            (["--frames", good_dir, "--roi", "0,0,4"], "X,Y,W,H"),
        ]
        failures = 0
        for args, needle in cases:
            p = subprocess.run([grasp, "track", *args], capture_output=True, text=True)
            ok = p.returncode != 0 and needle in p.stderr
            if not ok:
                failures += 1
                print(f"  error case {args}: rc {p.returncode}, stderr {p.stderr.strip()!r} "
                      f"(expected to mention {needle!r})")
        print(f"error handling: {len(cases) - failures}/{len(cases)} bad inputs rejected with a "
              f"message naming the culprit")
        return failures == 0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("grasp", nargs="?", help="path to the grasp binary")
    ap.add_argument("--hsv-digest", action="store_true",
                    help="print the digest of cv2's HSV over all 2^24 colours and exit")
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args()
    if args.hsv_digest:
        hsv_digest()
        return 0
    if not args.grasp:
        ap.error("the grasp binary path is required")

    import cv2
    cv2.setNumThreads(1)
    print(f"cv2 {cv2.__version__}, setUseOptimized(False) for the strict comparison")
    seqs = cc.make_sequences(args.seed)
    cpu = simd_paths(args.grasp)
    paths = cpu["paths"]
    flags = ", ".join(k for k, v in cpu["features"].items() if v)
    print(f"fast path checked once per row kernel this CPU runs: {', '.join(paths)} "
          f"(CPU features: {flags}); the table shows {paths[-1]}")
    per_path = {p: dict(same=0, ok=0, exact=0, equal_best=0) for p in paths}
    totals = dict(n=0, same=0, ok=0, exact=0, checked=0, same_ref=0, ipp_same=0, paths_equal=0)
    all_problems = []
    header = (f"{'sequence':<16}{'frames':>7}{'lost':>6}{'win fast':>10}{'box fast':>10}"
              f"{'exact':>7}{'win ref':>9}{'fast==ref':>10}{'win IPP':>9}")
    print(header)
    print("-" * len(header))
    good_dir = None
    with tempfile.TemporaryDirectory() as tmp:
        for seq in seqs:
            d = f"{tmp}/{seq.name}"
            import os
            os.mkdir(d)
            cc.write_pngs(seq, d)
            good_dir = good_dir or d
            ref = cc.cv2_track(seq, use_optimized=False)
            ipp = cc.cv2_track(seq, use_optimized=True)
            cv2.setUseOptimized(False)
            fast = run_grasp(args.grasp, seq, d, reference=False)
            slow = run_grasp(args.grasp, seq, d, reference=True)
            for path in paths:
                out = run_grasp(args.grasp, seq, d, reference=False, simd=path)
                _, p_same, p_ok, p_exact, _, p_problems = compare(seq, ref, out)
                per_path[path]["same"] += p_same
                per_path[path]["ok"] += p_ok
                per_path[path]["exact"] += p_exact
                per_path[path]["equal_best"] += sum(1 for a, b in zip(out, fast) if a == b)
                all_problems += [q.replace("  ", f"  [--simd {path}] ", 1) for q in p_problems]
            n, same, ok, exact, checked, problems = compare(seq, ref, fast)
            _, same_r, _, _, _, problems_r = compare(seq, ref, slow)
            equal = sum(1 for a, b in zip(fast, slow) if a == b)
            ipp_same = sum(1 for a, b in zip(ref, ipp) if a[0] == b[0])
            lost = sum(1 for w, b in ref if cc.box_is_empty(b))
            print(f"{seq.name:<16}{n:>7}{lost:>6}{same:>6}/{n:<3}{ok:>6}/{checked:<3}{exact:>7}"
                  f"{same_r:>5}/{n:<3}{equal:>6}/{n:<3}{ipp_same:>5}/{n:<3}")
            all_problems += problems + [p.replace("  ", "  [--reference] ", 1) for p in problems_r]
            for k, v in (("n", n), ("same", same), ("ok", ok), ("exact", exact),
                         ("checked", checked), ("same_ref", same_r), ("ipp_same", ipp_same),
                         ("paths_equal", equal)):
                totals[k] += v
        errors_ok = check_errors(args.grasp, good_dir)
    if all_problems:
        print("mismatching frames:")
        print("\n".join(all_problems))
    t = totals
    rate = t["same"] / t["n"] if t["n"] else 0.0
    box_pass = t["ok"] == t["checked"]
    paths_pass = all(v["same"] == t["n"] and v["ok"] == t["checked"] and v["equal_best"] == t["n"]
                     for v in per_path.values())
    for path, v in per_path.items():
        print(f"--simd {path}: identical windows {v['same']}/{t['n']}, boxes within tolerance "
              f"{v['ok']}/{t['checked']} ({v['exact']} bit-exact), output equal to the default "
              f"path {v['equal_best']}/{t['n']}")
    passed = (rate >= 0.99 and box_pass and t["same_ref"] >= 0.99 * t["n"] and errors_ok
              and paths_pass)
    print(f"SUMMARY: {'PASS' if passed else 'FAIL'}: {t['n']} frames in {len(seqs)} sequences; "
          f"identical windows {t['same']}/{t['n']} ({100 * rate:.2f}%) fast path, "
          f"{t['same_ref']}/{t['n']} reference path; boxes within tolerance {t['ok']}/{t['checked']} "
          f"({t['exact']} bit-exact); fast==reference output {t['paths_equal']}/{t['n']}; "
          f"cv2 with IPP on vs off: {t['ipp_same']}/{t['n']} identical windows")
    return 0 if passed else 1


if __name__ == "__main__":
    sys.exit(main())
