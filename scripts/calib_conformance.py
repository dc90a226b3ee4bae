#!/usr/bin/env python3
"""Our head calibration (`grasp calibrate`) against OpenCV on the same correspondences.

Usage: scripts/.venv/bin/python scripts/calib_conformance.py PATH/TO/grasp

A two-unit head built off its design (focal lengths, principal points and barrel
distortion off, a 5 mm longer baseline, units a fraction of a degree off level, pan and
tilt encoder offsets up to a degree, optical centres and camera mounts off) sees a
marker the arm carries through a volume in front of it, at eight head poses, 150
sightings each, projected by cv2.projectPoints with 0.1 px of noise. The same sightings
go to
- ours: `grasp calibrate --sightings` (one Levenberg-Marquardt over every head pose);
- OpenCV: cv2.calibrateCamera over the head poses (intrinsics, k1, k2; non-planar
  points need the intrinsic guess) and cv2.calibrateRobotWorldHandEye (SHAH) for the
  chain, AX = ZB with A = camera_from_arm per head pose and B = gaze_from_ptu from the
  encoders; its base-to-world and gripper-to-camera carry the pan and tilt offsets,
  which are split off as ours are (the same world frame: midway between the units,
  z their mean pan axis, x from left to right square to it; the turn about the pan axis is the pan
  offset's, about the gaze x the tilt offset's).
Ours is checked against the truth and against OpenCV with the bounds of issue #17:
focal 0.5 %, principal point 1 px, T_wp and T_gc 1 mm and 0.1 deg, encoder offsets
0.1 deg, T_wm 2 mm and 0.2 deg; exits non-zero on any miss. OpenCV against the truth is
printed too but not gated: its two steps are not one solve over every sighting and
land a little wider (T_gc 1.2 mm, T_wp 0.10 deg on this data).
"""

import json
import math
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

import cv2
import numpy as np

NOISE_PX = 0.1
PER_POSE = 150
POSES_DEG = [
    [8.0, -15.0, -8.0, -15.0],
    [-10.0, -25.0, -24.0, -24.0],
    [30.0, -8.0, 14.0, -6.0],
    [2.0, -38.0, -12.0, -40.0],
    [-22.0, -12.0, -30.0, -10.0],
    [20.0, -32.0, 12.0, -30.0],
    [-2.0, 0.0, -6.0, -2.0],
    [14.0, -40.0, 2.0, -36.0],
]
NOMINAL_OFFSET = [0.0, 0.04, 0.03]  # config/camera.toml [head] optical_offset_m


def rot(rv):
    return cv2.Rodrigues(np.asarray(rv, dtype=np.float64).reshape(3, 1))[0]


def rvec(r):
    return cv2.Rodrigues(r)[0].ravel()


def iso(r, t):
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = t
    return m


def inv(m):
    r, t = m[:3, :3], m[:3, 3]
    return iso(r.T, -r.T @ t)


def rx(a):
    return rot([a, 0, 0])


def rz(a):
    return rot([0, 0, a])


GAZE_TO_CAMERA = rx(-math.pi / 2)


def pan_tilt(pan, tilt):
    return iso(rz(pan) @ rx(tilt), np.zeros(3))


def truth():
    def cam(s, lens, op, ot):
        return {
            "lens": lens,
            "wp": iso(rot([s * 0.005, -s * 0.0035, 0.0]), [s * 0.1625, 0.0, 0.0]),
            "pan_offset": math.radians(op),
            "tilt_offset": math.radians(ot),
            "gc": iso(rot([0.0, 0.007 * s, -0.005]) @ GAZE_TO_CAMERA, [0.002 * s, 0.045, 0.028]),
        }

    left = cam(-1.0, dict(fx=611.0, fy=613.5, cx=326.0, cy=236.5, k1=-0.12, k2=0.05), 0.8, 1.0)
    right = cam(1.0, dict(fx=596.0, fy=597.0, cx=312.0, cy=244.0, k1=-0.10, k2=0.03), -0.5, -0.7)
    # world_from_arm: the arm's base on the table beside the target area, turned.
    arm = iso(cv2.Rodrigues(np.array([0.004, -0.003, 2.6]))[0], [0.28, 1.60, -0.35])
    return [left, right], arm


def world_from_camera(c, pan, tilt):
    return c["wp"] @ pan_tilt(pan + c["pan_offset"], tilt + c["tilt_offset"]) @ c["gc"]


def project(c, cam_from_point, pts):
    l = c["lens"]
    k = np.array([[l["fx"], 0, l["cx"]], [0, l["fy"], l["cy"]], [0, 0, 1]])
    dist = np.array([l["k1"], l["k2"], 0.0, 0.0, 0.0])
    r, t = cam_from_point[:3, :3], cam_from_point[:3, 3]
    px, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), rvec(r), t, k, dist)
    return px.reshape(-1, 2)


def sightings(rng):
    cams, world_from_arm = truth()
    arm_from_world = inv(world_from_arm)
    out = []
    for pose in POSES_DEG:
        j = [math.radians(v) for v in pose]
        got = 0
        while got < PER_POSE:
            w = np.array([rng.uniform(-0.35, 0.35), rng.uniform(0.9, 1.6), rng.uniform(-0.3, 0.15)])
            pix = []
            for ci, c in enumerate(cams):
                cam_from_world = inv(world_from_camera(c, j[2 * ci], j[2 * ci + 1]))
                pc = cam_from_world[:3, :3] @ w + cam_from_world[:3, 3]
                if pc[2] <= 0:
                    pix.append(None)
                    continue
                p = project(c, cam_from_world, w)[0]
                pix.append(p if 0 < p[0] < 640 and 0 < p[1] < 480 else None)
            if all(p is not None for p in pix):
                m = arm_from_world[:3, :3] @ w + arm_from_world[:3, 3]
                pix = [p + rng.normal(0.0, NOISE_PX, 2) for p in pix]
                out.append({"joints": j, "marker_m": m.tolist(), "left_px": pix[0].tolist(), "right_px": pix[1].tolist()})
                got += 1
    return out


def swing_twist(r, axis):
    """r = swing @ twist, twist a rotation about `axis`; returns (swing, angle)."""
    rv = rvec(r)
    ang = np.linalg.norm(rv)
    if ang < 1e-15:
        return r, 0.0
    ax = rv / ang
    w, v = math.cos(ang / 2), ax * math.sin(ang / 2)
    p = np.dot(v, axis) * np.asarray(axis)
    n = math.hypot(w, np.linalg.norm(p))
    twist = 2 * math.atan2(np.dot(v, axis), w) if n > 1e-15 else 0.0
    return r @ rot(np.asarray(axis) * -twist), twist


def canonical(arm_from_ptu, gaze_from_camera, pan_offsets, tilt_offsets):
    """The paper's world frame and the offsets split off, as `calib::ptu` does."""
    ol, orr = arm_from_ptu[0][:3, 3], arm_from_ptu[1][:3, 3]
    zm = arm_from_ptu[0][:3, 2] + arm_from_ptu[1][:3, 2]
    z = zm / np.linalg.norm(zm)
    b = orr - ol
    x = b - z * np.dot(b, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    world_from_arm = inv(iso(np.column_stack([x, y, z]), 0.5 * (ol + orr)))
    cams = []
    for c in range(2):
        wp = world_from_arm @ arm_from_ptu[c]
        swing, twist = swing_twist(wp[:3, :3], [0.0, 0.0, 1.0])
        pan = pan_offsets[c] + twist
        q = gaze_from_camera[c][:3, :3] @ GAZE_TO_CAMERA.T
        s2, t2 = swing_twist(q.T, [1.0, 0.0, 0.0])
        cams.append({
            "wp": iso(swing, wp[:3, 3]),
            "pan_offset": pan,
            "tilt_offset": tilt_offsets[c] - t2,
            "gc": iso(s2.T @ GAZE_TO_CAMERA, gaze_from_camera[c][:3, 3]),
        })
    return cams, world_from_arm


def ours(grasp, data, tmp):
    src = Path(tmp) / "sightings.json"
    out = Path(tmp) / "head-calibration.toml"
    src.write_text(json.dumps({"version": 1, "sightings": data}))
    run = subprocess.run([grasp, "calibrate", "--sightings", str(src), "--nominal", "config/camera.toml", "--out", str(out)],
                         capture_output=True, text=True)
    if run.returncode != 0:
        sys.exit(f"grasp calibrate failed:\n{run.stdout}{run.stderr}")
    print(run.stdout, end="")
    f = tomllib.loads(out.read_text())
    cams = []
    for side in ("left", "right"):
        c = f[side]
        cams.append({
            "lens": {k: c[k] for k in ("fx", "fy", "cx", "cy", "k1", "k2")},
            "wp": iso(rot(c["ptu_rotation_vector"]), c["ptu_translation_m"]),
            "pan_offset": math.radians(c["pan_offset_deg"]),
            "tilt_offset": math.radians(c["tilt_offset_deg"]),
            "gc": iso(rot(c["camera_rotation_vector"]), c["camera_translation_m"]),
        })
    a = f["arm"]
    return cams, iso(rot(a["world_from_arm_rotation_vector"]), a["world_from_arm_translation_m"])


def opencv(data):
    arm_from_ptu, gaze_from_camera, lenses = [], [], []
    for c, key in enumerate(("left_px", "right_px")):
        groups = {}
        for s in data:
            groups.setdefault(tuple(s["joints"][2 * c:2 * c + 2]), []).append(s)
        obj, img, b2g_r, b2g_t = [], [], [], []
        for (pan, tilt), ss in groups.items():
            obj.append(np.array([s["marker_m"] for s in ss], dtype=np.float32))
            img.append(np.array([s[key] for s in ss], dtype=np.float32))
            g = inv(pan_tilt(pan, tilt))  # gaze_from_ptu: base to gripper
            b2g_r.append(g[:3, :3].copy())
            b2g_t.append(g[:3, 3].reshape(3, 1).copy())
        k0 = np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]])
        flags = cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K3
        rms, k, dist, rvecs, tvecs = cv2.calibrateCamera(obj, img, (640, 480), k0, np.zeros(5), flags=flags)
        print(f"cv2.calibrateCamera {key[:-3]}: rms {rms:.3f} px")
        w2c_r = [rot(r) for r in rvecs]
        w2c_t = [np.asarray(t, dtype=np.float64).reshape(3, 1) for t in tvecs]
        b2w_r, b2w_t, g2c_r, g2c_t = cv2.calibrateRobotWorldHandEye(
            w2c_r, w2c_t, b2g_r, b2g_t, method=cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH)
        arm_from_ptu.append(iso(b2w_r, np.asarray(b2w_t).ravel()))
        gaze_from_camera.append(inv(iso(g2c_r, np.asarray(g2c_t).ravel())))
        lenses.append(dict(fx=k[0, 0], fy=k[1, 1], cx=k[0, 2], cy=k[1, 2], k1=dist.ravel()[0], k2=dist.ravel()[1]))
    cams, world_from_arm = canonical(arm_from_ptu, gaze_from_camera, [0.0, 0.0], [0.0, 0.0])
    for c in range(2):
        cams[c]["lens"] = lenses[c]
    return cams, world_from_arm


def angle_deg(a, b):
    return math.degrees(np.linalg.norm(rvec(a[:3, :3] @ b[:3, :3].T)))


def compare(name, a, a_arm, b, b_arm):
    """Misses of a against b under the issue's bounds (strings)."""
    miss = []
    for c, side in enumerate(("left", "right")):
        la, lb = a[c]["lens"], b[c]["lens"]
        checks = [
            ("fx %", 100 * abs(la["fx"] / lb["fx"] - 1), 0.5),
            ("fy %", 100 * abs(la["fy"] / lb["fy"] - 1), 0.5),
            ("cx px", abs(la["cx"] - lb["cx"]), 1.0),
            ("cy px", abs(la["cy"] - lb["cy"]), 1.0),
            ("T_wp mm", 1e3 * np.linalg.norm(a[c]["wp"][:3, 3] - b[c]["wp"][:3, 3]), 1.0),
            ("T_wp deg", angle_deg(a[c]["wp"], b[c]["wp"]), 0.1),
            ("T_gc mm", 1e3 * np.linalg.norm(a[c]["gc"][:3, 3] - b[c]["gc"][:3, 3]), 1.0),
            ("T_gc deg", angle_deg(a[c]["gc"], b[c]["gc"]), 0.1),
            ("pan offset deg", abs(math.degrees(a[c]["pan_offset"] - b[c]["pan_offset"])), 0.1),
            ("tilt offset deg", abs(math.degrees(a[c]["tilt_offset"] - b[c]["tilt_offset"])), 0.1),
        ]
        line = ", ".join(f"{k} {v:.3f}" for k, v, _ in checks)
        print(f"  {name} {side}: {line}")
        miss += [f"{name} {side} {k} {v:.3f} > {bound}" for k, v, bound in checks if not v <= bound]
    wm_mm = 1e3 * np.linalg.norm(a_arm[:3, 3] - b_arm[:3, 3])
    wm_deg = angle_deg(a_arm, b_arm)
    print(f"  {name} T_wm: {wm_mm:.3f} mm, {wm_deg:.4f} deg")
    if not (wm_mm <= 2.0 and wm_deg <= 0.2):
        miss.append(f"{name} T_wm {wm_mm:.3f} mm {wm_deg:.4f} deg")
    return miss


def main():
    if len(sys.argv) != 2:
        sys.exit("usage: calib_conformance.py PATH/TO/grasp")
    rng = np.random.default_rng(17)
    data = sightings(rng)
    truth_cams, truth_arm = truth()
    with tempfile.TemporaryDirectory() as tmp:
        our_cams, our_arm = ours(sys.argv[1], data, tmp)
    cv_cams, cv_arm = opencv(data)
    miss = compare("ours vs truth", our_cams, our_arm, truth_cams, truth_arm)
    # OpenCV's two steps (extrinsics per head pose, then AX = ZB on them) are not one
    # solve over every sighting: its own misses are shown, not gated on.
    info = compare("cv2 vs truth", cv_cams, cv_arm, truth_cams, truth_arm)
    if info:
        print("  (cv2 vs truth, for information: " + "; ".join(info) + ")")
    miss += compare("ours vs cv2", our_cams, our_arm, cv_cams, cv_arm)
    if miss:
        print("calibration conformance FAILED:\n  " + "\n  ".join(miss))
        sys.exit(1)
    print("calibration conformance: ours within #17's bounds of the truth and of OpenCV")


if __name__ == "__main__":
    main()
