#!/usr/bin/env python3
"""Side-by-side CamShift timing: OpenCV's per-frame pipeline (cv2, one thread) vs
`grasp track --bench` (the vision crate, timed in-process) on the same frames.

Usage: scripts/.venv/bin/python scripts/camshift_bench.py PATH/TO/grasp [--reps N] [--simd P]...

Every row kernel the CPU runs (`grasp track --list-simd`: scalar, sse4.1, avx2) is
measured in the same run against the same cv2 figures, unless --simd names some.

OpenCV per frame, as its camshift sample: cvtColor(BGR2HSV), inRange, calcBackProject
(histogram from calcHist once), prob &= mask, CamShift. Ours: the fast tracking path
(back-projection evaluated only inside the windows CamShift reads; same results) and a
full-frame acquisition (one fused pass + CamShift until the window settles). Ratios:
tracking = cv2 full pipeline / ours fast path; acquisition = cv2 front end (the three
passes plus &=) / ours acquisition, both over the sequence (each frame new, so read
from memory) and cache-hot (each frame 8 times in a row, median of single calls).
cv2 times include Python's per-call overhead (a few microseconds per frame). "frame
read" is the memory floor measured in the same process: one plain read of each frame.
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

import camshift_common as cc

SEQUENCES = ("translate", "distractor", "noise_clutter", "huge_180bins")
# A target covering half the frame: our cost grows with the window, OpenCV's does not.
# Reported on its own line rather than averaged into the typical figures.
WORST = "huge_180bins"


def cv2_times(cv2, np, seq, reps):
    lo = np.array((0.0, float(seq.smin), float(seq.vmin)))
    hi = np.array((180.0, 255.0, float(seq.vmax)))
    term = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 10, 1)
    x, y, w, h = seq.roi
    hsv0 = cv2.cvtColor(seq.frames[0], cv2.COLOR_BGR2HSV)
    mask0 = cv2.inRange(hsv0, lo, hi)
    hist = cv2.calcHist([hsv0[y:y + h, x:x + w]], [0], mask0[y:y + h, x:x + w], [seq.bins], [0, 180])
    cv2.normalize(hist, hist, 0, 255, cv2.NORM_MINMAX)
    hist = hist.reshape(-1)
    full, front = [], []
    n = len(seq.frames)
    for _ in range(reps):
        window = seq.roi
        t = time.perf_counter()
        for f in seq.frames:
            hsv = cv2.cvtColor(f, cv2.COLOR_BGR2HSV)
            mask = cv2.inRange(hsv, lo, hi)
            prob = cv2.calcBackProject([hsv], [0], hist, [0, 180], 1)
            prob &= mask
            _, window = cv2.CamShift(prob, window, term)
        full.append((time.perf_counter() - t) / n * 1e6)
        t = time.perf_counter()
        for f in seq.frames:
            hsv = cv2.cvtColor(f, cv2.COLOR_BGR2HSV)
            mask = cv2.inRange(hsv, lo, hi)
            prob = cv2.calcBackProject([hsv], [0], hist, [0, 180], 1)
            prob &= mask
        front.append((time.perf_counter() - t) / n * 1e6)
    hot = []
    for f in seq.frames:
        for _ in range(8):
            t = time.perf_counter()
            hsv = cv2.cvtColor(f, cv2.COLOR_BGR2HSV)
            mask = cv2.inRange(hsv, lo, hi)
            prob = cv2.calcBackProject([hsv], [0], hist, [0, 180], 1)
            prob &= mask
            hot.append((time.perf_counter() - t) * 1e6)
    return (statistics.median(full), min(full), statistics.median(front), min(front),
            statistics.median(hot))


def list_simd(grasp):
    p = subprocess.run([grasp, "track", "--list-simd"], capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit(f"grasp track --list-simd failed: {p.stderr}")
    return json.loads(p.stdout)


def ours_times(grasp, seq, d, reps, simd):
    x, y, w, h = seq.roi
    cmd = [grasp, "track", "--frames", d, "--roi", f"{x},{y},{w},{h}",
           "--bins", str(seq.bins), "--smin", str(seq.smin), "--vmin", str(seq.vmin),
           "--vmax", str(seq.vmax), "--bench", "--bench-reps", str(reps), "--simd", simd]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit(f"grasp track --bench --simd {simd} failed: {p.stderr}")
    return json.loads(p.stdout)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("grasp", help="path to the grasp binary (release build)")
    ap.add_argument("--reps", type=int, default=20, help="passes over each sequence")
    ap.add_argument("--simd", action="append",
                    help="row kernel(s) to measure (default: every one this CPU runs)")
    args = ap.parse_args()
    import cv2
    import numpy as np
    cv2.setNumThreads(1)
    cpu = list_simd(args.grasp)
    paths = args.simd or cpu["paths"]
    flags = ", ".join(k for k, v in cpu["features"].items() if v)
    print(f"cv2 {cv2.__version__}, setNumThreads(1), useOptimized={cv2.useOptimized()}; "
          f"640x480; {args.reps} passes per figure; times in microseconds per frame "
          f"(median, min in brackets)")
    print(f"CPU features: {flags}; paths measured: {', '.join(paths)} "
          f"(a CPU with AVX-512 runs the AVX2 kernels)")
    seqs = [s for s in cc.make_sequences() if s.name in SEQUENCES]
    head = (f"{'sequence':<15}{'frames':>7}{'cv2 full':>16}{'ours track':>16}{'ratio':>7}"
            f"{'cv2 3-pass':>16}{'ours acquire':>16}{'ratio':>7}{'ours fused bp':>16}{'px/frame':>10}"
            f"{'hot: cv2 3-pass':>16}{'ours acq':>9}{'ratio':>7}{'frame read':>11}")
    summaries = []
    with tempfile.TemporaryDirectory() as tmp:
        dirs, cv = {}, {}
        for seq in seqs:
            d = os.path.join(tmp, seq.name)
            os.mkdir(d)
            cc.write_pngs(seq, d)
            dirs[seq.name] = d
            cv[seq.name] = cv2_times(cv2, np, seq, args.reps)
        for simd in paths:
            print(f"\n--simd {simd}")
            print(head)
            print("-" * len(head))
            tot = {k: [] for k in ("cv_full", "ours_track", "cv_front", "ours_acq",
                                   "cv_front_hot", "ours_acq_hot")}
            for seq in seqs:
                ours = ours_times(args.grasp, seq, dirs[seq.name], args.reps, simd)
                full_med, full_min, front_med, front_min, front_hot = cv[seq.name]
                tr, acq, bp = ours["track_fast_us"], ours["acquire_us"], ours["backproject_fused_us"]
                hot = ours["acquire_hot_us"]["median"]
                print(f"{seq.name:<15}{len(seq.frames):>7}"
                      f"{full_med:>9.1f} [{full_min:>4.0f}]{tr['median']:>9.1f} [{tr['min']:>4.0f}]"
                      f"{full_med / tr['median']:>6.1f}x"
                      f"{front_med:>9.1f} [{front_min:>4.0f}]{acq['median']:>9.1f} [{acq['min']:>4.0f}]"
                      f"{front_med / acq['median']:>6.2f}x"
                      f"{bp['median']:>9.1f} [{bp['min']:>4.0f}]{ours['evaluated_pixels_per_frame']:>10.0f}"
                      f"{front_hot:>16.1f}{hot:>9.1f}{front_hot / hot:>6.2f}x"
                      f"{ours['frame_read_us']['median']:>11.1f}")
                if ours["simd"] != simd:
                    sys.exit(f"asked for --simd {simd}, grasp ran {ours['simd']}")
                if seq.name == WORST:
                    worst = (full_med / tr["median"], front_med / acq["median"], front_hot / hot)
                else:
                    tot["cv_full"].append(full_med)
                    tot["ours_track"].append(tr["median"])
                    tot["cv_front"].append(front_med)
                    tot["ours_acq"].append(acq["median"])
                    tot["cv_front_hot"].append(front_hot)
                    tot["ours_acq_hot"].append(hot)
            m = {k: statistics.mean(v) for k, v in tot.items()}
            typical = (m["cv_full"] / m["ours_track"], m["cv_front"] / m["ours_acq"])
            print(f"worst case {WORST} (target covers half the frame): tracking {worst[0]:.1f}x, "
                  f"acquisition {worst[1]:.2f}x (cache-hot {worst[2]:.2f}x)")
            print(f"typical sequences: tracking {m['cv_full']:.0f} us (cv2) vs {m['ours_track']:.1f} us "
                  f"(ours) = {typical[0]:.1f}x; acquisition {m['cv_front']:.0f} us (cv2 "
                  f"cvtColor+inRange+calcBackProject+&=) vs {m['ours_acq']:.0f} us (ours, incl. CamShift) "
                  f"= {typical[1]:.2f}x; cache-hot acquisition {m['cv_front_hot']:.0f} vs "
                  f"{m['ours_acq_hot']:.0f} us = {m['cv_front_hot'] / m['ours_acq_hot']:.2f}x "
                  f"(means of per-sequence medians)")
            summaries.append((simd, typical, worst))
    print("\nSUMMARY (ratio = cv2 / ours; goal: tracking >= 20x typical and >= 5x half-frame, "
          "acquisition >= 3x typical and >= 2x half-frame)")
    for simd, typical, worst in summaries:
        print(f"  {simd:<8} tracking {typical[0]:5.1f}x typical {worst[0]:5.1f}x half-frame; "
              f"acquisition {typical[1]:5.2f}x typical {worst[1]:5.2f}x half-frame")
    return 0


if __name__ == "__main__":
    sys.exit(main())
