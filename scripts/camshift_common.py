"""Synthetic CamShift test sequences and OpenCV's camshift-sample pipeline, shared by
camshift_conformance.py and camshift_bench.py."""

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

W, H = 640, 480


@dataclass
class Seq:
    name: str
    frames: list  # BGR uint8 images
    roi: tuple  # x, y, w, h on frame 0
    bins: int = 16
    smin: int = 60
    vmin: int = 32
    vmax: int = 255
    note: str = ""
    opts: dict = field(default_factory=dict)


def _bg(rng, clutter=0):
    """Low-saturation textured background (outside the default S >= 60 mask) plus
    optional coloured clutter blobs."""
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    base = 90 + 40 * np.sin(xx / 97.0) * np.cos(yy / 71.0) + rng.normal(0, 3, (H, W))
    img = np.stack([base, base * 1.03, base * 0.97], axis=-1)
    img = np.clip(img, 0, 255).astype(np.uint8)
    for _ in range(clutter):
        c = tuple(int(v) for v in rng.integers(0, 256, 3))
        cv2.circle(img, (int(rng.integers(0, W)), int(rng.integers(0, H))),
                   int(rng.integers(3, 15)), c, -1, cv2.LINE_AA)
    return img


def _ellipse(img, cx, cy, a, b, ang, bgr, aa=True):
    s = 16  # 4 fractional bits
    cv2.ellipse(img, (int(round(cx * s)), int(round(cy * s))),
                (max(1, int(round(a * s))), max(1, int(round(b * s)))),
                float(ang), 0, 360, bgr, -1, cv2.LINE_AA if aa else cv2.LINE_8, 4)


def _hue_gradient_ellipse(img, cx, cy, a, b, ang, h0, h1):
    """Ellipse whose hue varies linearly along its major axis (h0..h1, OpenCV units)."""
    m = np.zeros((H, W), np.uint8)
    _ellipse(m, cx, cy, a, b, ang, 255, aa=False)
    yy, xx = np.nonzero(m)
    t = ((xx - cx) * math.cos(math.radians(ang)) + (yy - cy) * math.sin(math.radians(ang)))
    t = np.clip((t / max(a, 1) + 1) / 2, 0, 1)
    hsv = np.zeros((len(xx), 1, 3), np.uint8)
    hsv[:, 0, 0] = (h0 + (h1 - h0) * t).astype(np.uint8)
    hsv[:, 0, 1] = 200
    hsv[:, 0, 2] = 210
    img[yy, xx] = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[:, 0]


def _roi(cx, cy, a, b):
    r = int(min(a, b) * 0.7)
    return (int(cx - r), int(cy - r), 2 * r, 2 * r)


TARGET = (200, 90, 40)  # BGR: a saturated blue (hue ~110)
NEAR = (200, 140, 60)  # BGR: nearby hue (~103), same 16-bin bin


def make_sequences(seed=7, scale=1.0):
    """All sequences; `scale` multiplies frame counts (bench uses fewer)."""
    rng = np.random.default_rng(seed)
    n = lambda k: max(4, int(k * scale))  # noqa: E731
    seqs = []

    # 1. translation along a curve, fixed orientation
    frames, N = [], n(80)
    for i in range(N):
        img = _bg(rng)
        cx, cy = 120 + 400 * i / N, 240 + 120 * math.sin(i / 9)
        _ellipse(img, cx, cy, 55, 28, 20, TARGET)
        frames.append(img)
    seqs.append(Seq("translate", frames, _roi(120, 240, 55, 28)))

    # 2. rotation and scaling in place (with drift)
    frames, N = [], n(80)
    for i in range(N):
        img = _bg(rng)
        s = 0.6 + 0.8 * (0.5 - 0.5 * math.cos(i / N * 2 * math.pi))
        _ellipse(img, 320 + 30 * math.sin(i / 13), 240, 80 * s, 30 * s, 4.5 * i, TARGET)
        frames.append(img)
    seqs.append(Seq("rotate_scale", frames, _roi(320, 240, 48, 18)))

    # 3. leaving the image partly (past the right edge) and coming back
    frames, N = [], n(60)
    for i in range(N):
        img = _bg(rng)
        u = i / (N - 1)
        cx = 400 + 250 * math.sin(u * math.pi)
        _ellipse(img, cx, 200 + 60 * u, 60, 35, -30, TARGET)
        frames.append(img)
    seqs.append(Seq("leave_partly", frames, _roi(400, 200, 60, 35)))

    # 4. leaving wholly (empty frames: the window grows 20 px a frame), then re-entering
    frames, N = [], n(70)
    for i in range(N):
        img = _bg(rng)
        if i < N * 0.35:
            cx = 300 + 500 * i / (N * 0.35)
        elif i < N * 0.65:
            cx = None
        else:
            cx = -60 + 400 * (i - N * 0.65) / (N * 0.35)
        if cx is not None:
            _ellipse(img, cx, 300, 45, 30, 60, TARGET)
        frames.append(img)
    seqs.append(Seq("leave_wholly", frames, _roi(300, 300, 45, 30)))

    # 5. target vanishes for good: window growth and clipping to the whole frame
    frames, N = [], n(40)
    for i in range(N):
        img = _bg(rng)
        if i < 4:
            _ellipse(img, 500, 100, 40, 25, 0, TARGET)
        frames.append(img)
    seqs.append(Seq("vanish", frames, _roi(500, 100, 40, 25)))

    # 6. distractor of nearby hue crossing the target
    frames, N = [], n(80)
    for i in range(N):
        img = _bg(rng)
        _ellipse(img, 200 + 150 * i / N, 240, 50, 30, 10, TARGET)
        _ellipse(img, 560 - 380 * i / N, 200 + 40 * math.sin(i / 7), 35, 35, 0, NEAR)
        frames.append(img)
    seqs.append(Seq("distractor", frames, _roi(200, 240, 50, 30)))

    # 7. noise and coloured clutter everywhere
    frames, N = [], n(60)
    for i in range(N):
        img = _bg(rng, clutter=40).astype(np.int16)
        tmp = np.clip(img, 0, 255).astype(np.uint8)
        _ellipse(tmp, 320 + 100 * math.cos(i / 10), 240 + 80 * math.sin(i / 10), 50, 40, 3 * i, TARGET)
        noisy = tmp.astype(np.int16) + rng.normal(0, 14, tmp.shape).astype(np.int16)
        frames.append(np.clip(noisy, 0, 255).astype(np.uint8))
    seqs.append(Seq("noise_clutter", frames, _roi(420, 240, 50, 40)))

    # 8. hue-gradient target, 26 bins (calcHist's double bin rule differs from integer
    #    division there), tighter mask
    frames, N = [], n(60)
    for i in range(N):
        img = _bg(rng, clutter=10)
        _hue_gradient_ellipse(img, 250 + 3 * i, 200 + 2 * i, 70, 30, 2 * i, 80, 130)
        frames.append(img)
    seqs.append(Seq("gradient_26bins", frames, _roi(250, 200, 70, 30), bins=26, smin=80,
                    vmin=40, vmax=240))

    # 9. 180 bins, big target close to the camera (window clipped by the image)
    frames, N = [], n(40)
    for i in range(N):
        img = _bg(rng)
        _ellipse(img, 320 + 2 * i, 240, 250 + 2 * i, 170, 5 + i, TARGET)
        frames.append(img)
    seqs.append(Seq("huge_180bins", frames, (260, 180, 120, 120), bins=180))

    return seqs


def cv2_track(seq, use_optimized=False):
    """OpenCV's camshift sample, per frame. Returns [(window, box)]; box as cv2 gives it."""
    cv2.setUseOptimized(use_optimized)
    lo = np.array((0.0, float(seq.smin), float(seq.vmin)))
    hi = np.array((180.0, 255.0, float(seq.vmax)))
    term = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 10, 1)
    x, y, w, h = seq.roi
    window = seq.roi
    hist = None
    out = []
    for frame in seq.frames:
        hsv = cv2.cvtColor(frame, cv2.COLOR_BGR2HSV)
        mask = cv2.inRange(hsv, lo, hi)
        if hist is None:
            hist = cv2.calcHist([hsv[y:y + h, x:x + w]], [0], mask[y:y + h, x:x + w],
                                [seq.bins], [0, 180])
            cv2.normalize(hist, hist, 0, 255, cv2.NORM_MINMAX)
            hist = hist.reshape(-1)
        prob = cv2.calcBackProject([hsv], [0], hist, [0, 180], 1)
        prob &= mask
        box, window = cv2.CamShift(prob, window, term)
        out.append((tuple(int(v) for v in window), box))
    return out


def write_pngs(seq, directory):
    for i, f in enumerate(seq.frames):
        cv2.imwrite(f"{directory}/{i:05d}.png", f)


def major_axis(box):
    (cx, cy), (bw, bh), ang = box
    phi = math.radians(ang - 90.0)
    hh = bh / 2.0
    return (cx + hh * math.cos(phi), cy + hh * math.sin(phi)), (cx - hh * math.cos(phi), cy - hh * math.sin(phi))


def box_is_empty(box):
    (cx, cy), (bw, bh), ang = box
    return cx == 0 and cy == 0 and bw == 0 and bh == 0 and ang == 0
