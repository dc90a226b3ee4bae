use super::*;
use crate::rng::XorShift64;
use crate::triangulate::project;

fn rig(joints: &[f64]) -> StereoViews {
    let Ok(v) = StereoViews::from_head(&HeadModel::ptu_default(), joints) else {
        panic!("valid joints")
    };
    v
}

fn px(view: &CameraView, x: &Point3<f64>) -> Point2<f64> {
    let Some(p) = view.project(x) else {
        panic!("in front")
    };
    p
}

fn segment_obs(views: &StereoViews, a: &Point3<f64>, b: &Point3<f64>) -> [EllipseObservation; 2] {
    [&views.left, &views.right].map(|v| EllipseObservation {
        major: [px(v, a), px(v, b)],
        minor: None,
    })
}

#[test]
fn noise_free_segment_and_pairing() {
    let views = rig(&[0.05, -0.25, -0.05, -0.25]);
    let a = Point3::new(0.05, 1.4, -0.30);
    let b = Point3::new(0.10, 1.5, -0.10);
    let [l, r] = segment_obs(&views, &a, &b);
    let cfg = AxisConfig::default();
    for (right, expect) in [
        (r, Pairing::Direct),
        (
            EllipseObservation {
                major: [r.major[1], r.major[0]],
                minor: None,
            },
            Pairing::Crossed,
        ),
    ] {
        let Ok(rec) = reconstruct_axis(&views, &l, &right, &cfg) else {
            panic!()
        };
        assert_eq!(rec.pairing, expect);
        assert!(rec.residual_px < 1e-6);
        assert!(rec.pairing_margin_px > 5.0, "{}", rec.pairing_margin_px);
        // b is higher, so with the "up" rule the axis points from a to b.
        assert!((rec.endpoints[0] - b).norm() < 1e-9 && (rec.endpoints[1] - a).norm() < 1e-9);
        let truth = (b - a).normalize();
        assert!((rec.axis.into_inner() - truth).norm() < 1e-9);
        assert!((rec.midpoint - nalgebra::center(&a, &b)).norm() < 1e-9);
        assert!((rec.length - (b - a).norm()).abs() < 1e-9);
        assert!(rec.stereo_plane_angle > 5f64.to_radians());
        assert_eq!(rec.minor, MinorAxisOutcome::NotObserved);
    }
    // Sign rule follows the reference: pointing down is requested, so a is endpoint 0.
    let down = AxisConfig {
        sign_reference: -Vector3::z(),
        ..cfg
    };
    let Ok(rec) = reconstruct_axis(&views, &l, &r, &down) else {
        panic!()
    };
    assert!(rec.axis.z < 0.0 && (rec.endpoints[0] - a).norm() < 1e-9);
    // Exactly horizontal: the +x tie-break applies.
    let h0 = Point3::new(0.1, 1.5, -0.2);
    let h1 = Point3::new(-0.05, 1.45, -0.2);
    let [l, r] = segment_obs(&views, &h0, &h1);
    let Ok(rec) = reconstruct_axis(&views, &l, &r, &cfg) else {
        panic!()
    };
    assert!(rec.axis.x > 0.0 && (rec.endpoints[0] - h0).norm() < 1e-6);
}

#[test]
fn axis_along_epipolar_lines_has_small_margin() {
    let views = rig(&[0.0; 4]);
    // Parallel to the baseline and at camera height: inside an epipolar plane.
    let a = Point3::new(-0.1, 1.5, 0.03);
    let b = Point3::new(0.1, 1.5, 0.03);
    let [l, r] = segment_obs(&views, &a, &b);
    let Ok(rec) = reconstruct_axis(&views, &l, &r, &AxisConfig::default()) else {
        panic!()
    };
    assert!(rec.stereo_plane_angle < 1e-6, "{}", rec.stereo_plane_angle);
    assert!(rec.pairing_margin_px < 1e-6 || rec.pairing_margin_px.is_infinite());
}

#[test]
fn noisy_axis_orientation_error() {
    let views = rig(&[0.0, -0.25, 0.0, -0.25]);
    let mut rng = XorShift64::new(5);
    let mut errs = vec![];
    let mut wrong_pairing = 0;
    for _ in 0..500 {
        let c = Point3::new(
            rng.range(-0.1, 0.1),
            rng.range(1.3, 1.7),
            rng.range(-0.5, -0.3),
        );
        let dir = Vector3::new(
            rng.range(-1.0, 1.0),
            rng.range(-0.3, 0.3),
            rng.range(0.5, 1.0),
        )
        .normalize();
        let (a, b) = (c - dir * 0.08, c + dir * 0.08);
        let [mut l, mut r] = segment_obs(&views, &a, &b);
        for o in [&mut l, &mut r] {
            for p in &mut o.major {
                p.x += 0.5 * rng.normal();
                p.y += 0.5 * rng.normal();
            }
        }
        let Ok(rec) = reconstruct_axis(&views, &l, &r, &AxisConfig::default()) else {
            panic!()
        };
        let cos = rec.axis.dot(&dir).abs().min(1.0);
        errs.push(cos.acos().to_degrees());
        if rec.axis.dot(&dir) < 0.0 {
            wrong_pairing += 1;
        }
    }
    errs.sort_by(f64::total_cmp);
    let mean = errs.iter().sum::<f64>() / errs.len() as f64;
    let p95 = errs[(errs.len() as f64 * 0.95) as usize];
    println!(
        "16 cm axis at ~1.5 m, 0.5 px: orientation error mean {mean:.2} deg, p95 {p95:.2} deg"
    );
    assert_eq!(wrong_pairing, 0);
    assert!(mean < 8.0 && p95 < 20.0, "mean {mean} p95 {p95}");
}

/// Image ellipse of a conic: (centre, major endpoints, minor endpoints).
fn conic_ellipse(q: &Matrix3<f64>) -> ([Point2<f64>; 2], [Point2<f64>; 2]) {
    let m = q.fixed_view::<2, 2>(0, 0).into_owned();
    let v = Vector3::new(q[(0, 2)], q[(1, 2)], q[(2, 2)]);
    let Some(mi) = m.try_inverse() else {
        panic!("not central")
    };
    let c = -(mi * v.xy());
    let k = -(v.z + v.xy().dot(&c));
    let eig = m.symmetric_eigen();
    let mut axes: Vec<(f64, nalgebra::Vector2<f64>)> = (0..2)
        .map(|i| {
            (
                (k / eig.eigenvalues[i]).sqrt(),
                eig.eigenvectors.column(i).into_owned(),
            )
        })
        .collect();
    axes.sort_by(|a, b| b.0.total_cmp(&a.0));
    let c = Point2::from(c);
    let ends = |(len, dir): (f64, nalgebra::Vector2<f64>)| [c + dir * len, c - dir * len];
    (ends(axes[0]), ends(axes[1]))
}

fn disc_obs(
    views: &StereoViews,
    c: &Point3<f64>,
    l: &Vector3<f64>,
    m: &Vector3<f64>,
    a: f64,
    b: f64,
) -> [EllipseObservation; 2] {
    [&views.left, &views.right].map(|v| {
        let Some(q) = image_conic(&v.projection(), c, &(l * a), &(m * b)) else {
            panic!()
        };
        let (major, minor) = conic_ellipse(&q);
        EllipseObservation {
            major,
            minor: Some(minor),
        }
    })
}

fn frame(tilt_deg: f64) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
    // Major axis vertical-ish (perpendicular to the baseline), plane turned about it.
    let l = Vector3::new(0.1, 0.0, 1.0).normalize();
    let t = tilt_deg.to_radians();
    let facing = -Vector3::y();
    let side = l.cross(&facing).normalize();
    let n = (facing - l * l.dot(&facing)).normalize() * t.cos() + side * t.sin();
    let m = n.cross(&l);
    (l, m, n)
}

#[test]
fn minor_axis_orientation_of_a_tilted_disc() {
    let views = rig(&[0.0, -0.2, 0.0, -0.2]);
    let c = Point3::new(0.0, 1.2, -0.25);
    for tilt in [-50.0, -35.0, 35.0, 50.0] {
        let (l, m, n) = frame(tilt);
        let [ol, or] = disc_obs(&views, &c, &l, &m, 0.08, 0.035);
        let Ok(rec) = reconstruct_axis(&views, &ol, &or, &AxisConfig::default()) else {
            panic!()
        };
        let Some(minor) = rec.minor_axis() else {
            panic!("tilt {tilt}: {:?}", rec.minor)
        };
        let normal_err = minor.normal.dot(&n).abs().min(1.0).acos().to_degrees();
        let major_err = rec.axis.dot(&l).abs().min(1.0).acos().to_degrees();
        println!(
            "disc tilt {tilt}: normal error {normal_err:.2} deg, major {major_err:.2} deg, b {:.4} m, \
             fit {:.3} px, margin {:.2} px, tilt std {:.2} deg",
            minor.half_length,
            minor.residual_px,
            minor.ambiguity_margin_px,
            minor.tilt_std.to_degrees()
        );
        assert!(major_err < 3.0, "major {major_err}");
        assert!(
            normal_err < 0.5,
            "tilt {tilt}: normal off by {normal_err} deg"
        );
        let r = minor.orientation.matrix();
        assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-9);
        assert!((r.determinant() - 1.0).abs() < 1e-9);
        assert!((r.column(0) - minor.major.into_inner()).norm() < 1e-12);
        assert!(minor.major.dot(&rec.axis) > 0.99);
        let refined_err = minor.major.dot(&l).abs().min(1.0).acos().to_degrees();
        assert!(refined_err < 0.2, "refined major {refined_err}");
        assert!((minor.centre - c).norm() < 2e-3);
        let toward = nalgebra::center(&views.left.centre(), &views.right.centre()) - rec.midpoint;
        assert!(minor.normal.dot(&toward) > 0.0, "normal faces the cameras");
        assert!((minor.half_length - 0.035).abs() < 0.005);
    }
}

#[test]
fn minor_axis_rejections() {
    let views = rig(&[0.0, -0.2, 0.0, -0.2]);
    let c = Point3::new(0.0, 1.2, -0.25);
    let cfg = AxisConfig::default();
    // Face-on disc: to first order the widths do not change with the tilt, so the
    // predicted tilt uncertainty is larger than for a tilted disc; a strict bound rejects it.
    let std_of = |tilt: f64, cfg: &AxisConfig| {
        let (l, m, _) = frame(tilt);
        let [ol, or] = disc_obs(&views, &c, &l, &m, 0.08, 0.035);
        let Ok(rec) = reconstruct_axis(&views, &ol, &or, cfg) else {
            panic!()
        };
        rec.minor
    };
    let (MinorAxisOutcome::Estimated(face_on), MinorAxisOutcome::Estimated(tilted)) =
        (std_of(0.0, &cfg), std_of(50.0, &cfg))
    else {
        panic!("both fit with the default bounds")
    };
    assert!(face_on.tilt_std > 1.3 * tilted.tilt_std);
    let strict = AxisConfig {
        minor: MinorConfig {
            max_tilt_std: 5f64.to_radians(),
            ..cfg.minor
        },
        ..cfg
    };
    assert!(matches!(
        std_of(0.0, &strict),
        MinorAxisOutcome::Rejected(MinorRejection::Uncertain { .. })
    ));
    assert!(matches!(
        std_of(50.0, &strict),
        MinorAxisOutcome::Estimated(_)
    ));
    // Major axis parallel to the baseline: both stereo planes coincide.
    let l = Vector3::x();
    let m = Vector3::new(0.0, 0.6, 0.8);
    let c2 = Point3::new(0.0, 1.2, 0.2);
    let [ol, or] = disc_obs(&views, &c2, &l, &m, 0.08, 0.035);
    let Ok(rec) = reconstruct_axis(&views, &ol, &or, &cfg) else {
        panic!()
    };
    assert!(
        matches!(
            rec.minor,
            MinorAxisOutcome::Rejected(MinorRejection::StereoPlanesParallel { .. })
        ),
        "{:?}",
        rec.minor
    );
    // Nearly circular.
    let (l, m, _) = frame(20.0);
    let [ol, or] = disc_obs(&views, &c, &l, &m, 0.05, 0.049);
    let Ok(rec) = reconstruct_axis(&views, &ol, &or, &cfg) else {
        panic!()
    };
    assert!(
        matches!(
            rec.minor,
            MinorAxisOutcome::Rejected(MinorRejection::NearlyCircular { .. })
        ),
        "{:?}",
        rec.minor
    );
    // A rod: too thin.
    let (l, m, _) = frame(30.0);
    let [ol, or] = disc_obs(&views, &c, &l, &m, 0.08, 0.002);
    let Ok(rec) = reconstruct_axis(&views, &ol, &or, &cfg) else {
        panic!()
    };
    assert!(matches!(
        rec.minor,
        MinorAxisOutcome::Rejected(MinorRejection::TooThin { .. })
    ));
    // Views that no single flat ellipse explains (right image rotated by 25° about its
    // centre; any width ratio alone could be explained by a tilt) are not accepted. With
    // eight free parameters the fit can absorb much of it, so the rejection may come
    // from the ambiguity test rather than the residual.
    let (l, m, _) = frame(40.0);
    let [ol, mut or] = disc_obs(&views, &c, &l, &m, 0.08, 0.035);
    let mid = nalgebra::center(&or.major[0], &or.major[1]);
    let rot = nalgebra::Rotation2::new(25f64.to_radians());
    let turn = |p: &mut Point2<f64>| *p = mid + rot * (*p - mid);
    or.major.iter_mut().for_each(turn);
    if let Some(mn) = &mut or.minor {
        mn.iter_mut().for_each(turn);
    }
    let Ok(rec) = reconstruct_axis(&views, &ol, &or, &cfg) else {
        panic!()
    };
    assert!(
        matches!(rec.minor, MinorAxisOutcome::Rejected(_)),
        "{:?}",
        rec.minor
    );
}

/// Endpoint noise 0.5 px on a tilted disc: the predicted tilt std matches the scatter,
/// and how often the mirror solution wins is printed.
#[test]
fn minor_axis_under_noise() {
    let views = rig(&[0.0, -0.2, 0.0, -0.2]);
    let c = Point3::new(0.0, 1.2, -0.25);
    let (l, m, n) = frame(45.0);
    let clean = disc_obs(&views, &c, &l, &m, 0.08, 0.035);
    let mut rng = XorShift64::new(99);
    let (mut errs, mut predicted, mut gross, mut rejected) = (vec![], vec![], 0, 0);
    let trials = 30;
    for _ in 0..trials {
        let mut obs = clean;
        for o in &mut obs {
            let mut jitter = |p: &mut Point2<f64>| {
                p.x += 0.5 * rng.normal();
                p.y += 0.5 * rng.normal();
            };
            o.major.iter_mut().for_each(&mut jitter);
            if let Some(mn) = &mut o.minor {
                mn.iter_mut().for_each(&mut jitter);
            }
        }
        let Ok(rec) = reconstruct_axis(&views, &obs[0], &obs[1], &AxisConfig::default()) else {
            panic!()
        };
        match rec.minor {
            MinorAxisOutcome::Estimated(mi) => {
                let e = mi.normal.dot(&n).abs().min(1.0).acos().to_degrees();
                if e > 20.0 {
                    gross += 1;
                } else {
                    errs.push(e);
                    predicted.push(mi.tilt_std.to_degrees());
                }
            }
            _ => rejected += 1,
        }
    }
    let rms = (errs.iter().map(|e| e * e).sum::<f64>() / errs.len().max(1) as f64).sqrt();
    let pred = predicted.iter().sum::<f64>() / predicted.len().max(1) as f64;
    println!(
        "disc 45 deg, 0.5 px: {} estimated ({gross} mirror/gross > 20 deg), {rejected} rejected; \
         normal error rms {rms:.2} deg (good ones), predicted tilt std {pred:.2} deg",
        errs.len() + gross
    );
    assert!(errs.len() > trials / 3, "most fits are usable");
    assert!(
        rms < 2.0 * pred + 1.0 && rms > 0.3 * pred,
        "rms {rms} vs predicted {pred}"
    );
}

#[test]
fn invalid_inputs() {
    let views = rig(&[0.0; 4]);
    let bad = EllipseObservation {
        major: [Point2::new(f64::NAN, 0.0), Point2::new(1.0, 1.0)],
        minor: None,
    };
    assert!(reconstruct_axis(&views, &bad, &bad, &AxisConfig::default()).is_err());
    let a = Point3::new(0.0, 1.0, 0.0);
    let [l, r] = segment_obs(&views, &a, &a);
    assert!(matches!(
        reconstruct_axis(&views, &l, &r, &AxisConfig::default()),
        Err(GeometryError::DegenerateAxis)
    ));
    let _ = project(&views.left.projection(), &a);
}
