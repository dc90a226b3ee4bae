//! The calibration file: TOML, versioned, with when it was made, from what, and its
//! residuals and standard deviations beside every value.

use crate::pose_parts;
use calib::ptu::{CameraCalibration, CameraFit, HeadCalibration};
use geometry::head::{
    CALIBRATION_FORMAT, CALIBRATION_VERSION, CalibratedArm, CalibratedCamera, CalibrationFile,
    CalibrationHeldOut, CalibrationResiduals, CalibrationStd,
};
use std::path::Path;
use std::time::SystemTime;

fn camera(c: &CameraCalibration, f: &CameraFit) -> CalibratedCamera {
    let (pt, pr) = pose_parts(&c.world_from_ptu);
    let (ct, cr) = pose_parts(&c.gaze_from_camera);
    let s = &f.std;
    let deg = |v: f64| v.to_degrees();
    CalibratedCamera {
        fx: c.lens.fx,
        fy: c.lens.fy,
        cx: c.lens.cx,
        cy: c.lens.cy,
        k1: c.lens.k1,
        k2: c.lens.k2,
        ptu_translation_m: pt,
        ptu_rotation_vector: pr,
        pan_offset_deg: c.pan_offset.to_degrees(),
        tilt_offset_deg: c.tilt_offset.to_degrees(),
        camera_translation_m: ct,
        camera_rotation_vector: cr,
        residuals: CalibrationResiduals {
            rms_px: f.rms_px,
            max_px: f.max_px,
            sightings: f.sightings,
            rejected: f.rejected,
            head_poses: f.head_poses,
            iterations: f.iterations,
            converged: f.converged,
        },
        std: CalibrationStd {
            fx: s[0],
            fy: s[1],
            cx: s[2],
            cy: s[3],
            k1: s[4],
            k2: s[5],
            ptu_translation_m: [s[6], s[7], s[8]],
            ptu_tilt_deg: [deg(s[9]), deg(s[10])],
            pan_offset_deg: deg(s[11]),
            tilt_offset_deg: deg(s[12]),
            camera_translation_m: [s[13], s[14], s[15]],
            camera_tilt_deg: [deg(s[16]), deg(s[17])],
        },
    }
}

/// The file's text.
pub fn render(
    cal: &HeadCalibration,
    check: &calib::check::HeldOut,
    source: &Path,
    now: SystemTime,
) -> String {
    let (t, r) = pose_parts(&cal.world_from_arm);
    let out = CalibrationFile {
        format: CALIBRATION_FORMAT.to_string(),
        version: CALIBRATION_VERSION,
        created: iso_utc(now),
        source: source.display().to_string(),
        left: camera(&cal.cameras[0], &cal.fits[0]),
        right: camera(&cal.cameras[1], &cal.fits[1]),
        arm: CalibratedArm {
            world_from_arm_translation_m: t,
            world_from_arm_rotation_vector: r,
        },
        held_out: Some(CalibrationHeldOut {
            which: format!("every {}th sighting", crate::HELD_OUT_EVERY),
            pixels: check.pixels,
            rms_px: check.rms_px,
            max_px: check.max_px,
            points: check.points,
            rms_3d_m: check.rms_3d_m,
            max_3d_m: check.max_3d_m,
        }),
    };
    let body = toml::to_string(&out).unwrap_or_else(|e| format!("# cannot render: {e}\n"));
    format!(
        "# Head and arm-base calibration written by `grasp calibrate` (interactive-grasp\n\
         # paper §3.1-3.2). Per camera: world_from_camera = T_wp · Rz(pan + pan_offset) ·\n\
         # Rx(tilt + tilt_offset) · T_gc, the lens x_d = x (1 + k1 r² + k2 r⁴).\n{body}"
    )
}

/// `YYYY-MM-DDThh:mm:ssZ` of a system time (days to a civil date by the proleptic
/// Gregorian calendar's 400-year cycle; no crate in the workspace formats dates).
fn iso_utc(t: SystemTime) -> String {
    let secs = t
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let (days, rem) = ((secs / 86_400) as i64, secs % 86_400);
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem / 60 % 60,
        rem % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn dates_are_civil_utc() {
        let at = |s: u64| iso_utc(SystemTime::UNIX_EPOCH + Duration::from_secs(s));
        assert_eq!(at(0), "1970-01-01T00:00:00Z");
        assert_eq!(at(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(at(1_797_593_045), "2026-12-18T11:24:05Z");
        assert_eq!(at(4_107_542_399), "2100-02-28T23:59:59Z");
    }
}
