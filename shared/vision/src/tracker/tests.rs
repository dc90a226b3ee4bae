use super::*;
use crate::model::MaskParams;
use crate::opencv::opencv_step;

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u32 {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (self.0 >> 33) as u32
    }
    fn unit(&mut self) -> f64 {
        f64::from(self.next()) / f64::from(u32::MAX >> 1)
    }
}

#[derive(Clone, Copy)]
struct Blob {
    cx: f64,
    cy: f64,
    a: f64,
    b: f64,
    deg: f64,
    rgb: [u8; 3],
}

/// Grey background with per-channel noise of +-`noise` (strong noise passes the
/// saturation mask at random hues), then filled ellipses.
fn render(w: usize, h: usize, rng: &mut Rng, noise: u32, blobs: &[Blob]) -> Vec<u8> {
    let mut px = vec![0u8; w * h * 3];
    for (i, p) in px.chunks_exact_mut(3).enumerate() {
        let (x, y) = ((i % w) as f64, (i / w) as f64);
        let mut c = [110u8, 112, 108];
        for blob in blobs {
            let (s, co) = blob.deg.to_radians().sin_cos();
            let (dx, dy) = (x - blob.cx, y - blob.cy);
            let (u, t) = (dx * co + dy * s, -dx * s + dy * co);
            if (u / blob.a).powi(2) + (t / blob.b).powi(2) <= 1.0 {
                c = blob.rgb;
            }
        }
        for (o, ci) in p.iter_mut().zip(c) {
            let n = if noise > 0 {
                (rng.next() % (2 * noise + 1)) as i32 - noise as i32
            } else {
                0
            };
            *o = (i32::from(ci) + n).clamp(0, 255) as u8;
        }
    }
    px
}

const BLUE: [u8; 3] = [40, 90, 200];
const NEAR_BLUE: [u8; 3] = [60, 140, 200];

/// Random sequences: a target moving, turning and scaling, sometimes leaving the
/// image, sometimes absent, with a nearby-hue distractor and noise.
fn sequence(seed: u64, w: usize, h: usize, frames: usize) -> (Vec<Vec<u8>>, Rect) {
    let mut rng = Rng(seed);
    let (wf, hf) = (w as f64, h as f64);
    let start = (wf * (0.2 + 0.6 * rng.unit()), hf * (0.2 + 0.6 * rng.unit()));
    let vel = (
        (rng.unit() - 0.5) * wf * 0.06,
        (rng.unit() - 0.5) * hf * 0.06,
    );
    let size = (
        wf * (0.05 + 0.1 * rng.unit()),
        hf * (0.04 + 0.08 * rng.unit()),
    );
    let spin = (rng.unit() - 0.5) * 20.0;
    let noise = [0, 8, 25][(seed % 3) as usize];
    let absent = (frames / 2, frames / 2 + (seed % 4) as usize * 3);
    let distractor = seed.is_multiple_of(2);
    let mut out = Vec::new();
    for i in 0..frames {
        let t = i as f64;
        let mut blobs = Vec::new();
        if !(absent.0..absent.1).contains(&i) {
            let s = 1.0 + 0.3 * (t / 5.0).sin();
            blobs.push(Blob {
                cx: start.0 + vel.0 * t,
                cy: start.1 + vel.1 * t,
                a: size.0 * s,
                b: size.1 * s,
                deg: spin * t,
                rgb: BLUE,
            });
        }
        if distractor {
            blobs.push(Blob {
                cx: wf - t * wf / frames as f64,
                cy: hf * 0.5,
                a: size.0 * 0.7,
                b: size.0 * 0.7,
                deg: 0.0,
                rgb: NEAR_BLUE,
            });
        }
        out.push(render(w, h, &mut rng, noise, &blobs));
    }
    let r = (size.1 * 0.7) as i32;
    let roi = Rect::new(
        (start.0 as i32 - r).max(0),
        (start.1 as i32 - r).max(0),
        (2 * r).max(1),
        (2 * r).max(1),
    );
    (out, roi)
}

#[test]
fn fast_path_is_identical_to_full_frame_path_on_sequences() {
    let mut frames_checked = 0;
    let mut tracked = 0;
    let cases: Vec<(u64, usize, usize, usize)> = (0..24)
        .map(|s| (s, 160, 120, 24))
        .chain([(100, 640, 480, 6), (101, 320, 240, 12), (102, 97, 61, 30)])
        .collect();
    for (seed, w, h, n) in cases {
        let (frames, roi) = sequence(seed, w, h, n);
        let first = RgbView::packed(&frames[0], w, h).unwrap();
        let bins = [16, 26, 180][(seed % 3) as usize];
        let model = HueModel::from_rgb_roi(first, roi, bins, MaskParams::OPENCV_SAMPLE).unwrap();
        let kernel = FusedKernel::new(&model);
        let mut scratch = FastBackProjection::new();
        let (mut win_ref, mut win_fast) = (roi, roi);
        for px in &frames {
            let frame = RgbView::packed(px, w, h).unwrap();
            let (wr, rr) =
                opencv_step(frame, &model, win_ref, TermCriteria::OPENCV_SAMPLE).unwrap();
            let cs = cam_shift(
                &mut scratch.source(frame, &kernel),
                win_fast,
                TermCriteria::OPENCV_SAMPLE,
            )
            .unwrap();
            assert_eq!((cs.window, cs.rect), (wr, rr), "seed {seed}");
            // Exact f32 equality, not just PartialEq on floats that could be NaN.
            assert_eq!(cs.rect.angle_deg.to_bits(), rr.angle_deg.to_bits());
            win_ref = wr;
            win_fast = cs.window;
            frames_checked += 1;
            tracked += usize::from(!rr.is_empty());
        }
    }
    // The sequences must exercise real tracking, not only empty frames.
    assert!(tracked > frames_checked / 2, "{tracked}/{frames_checked}");
}

fn blue_model() -> HueModel {
    let px = [BLUE; 16].concat();
    let frame = RgbView::packed(&px, 4, 4).unwrap();
    HueModel::from_rgb_roi(frame, Rect::new(0, 0, 4, 4), 16, MaskParams::OPENCV_SAMPLE).unwrap()
}

#[test]
fn tracks_loses_and_reacquires() {
    let (w, h) = (320, 240);
    let mut rng = Rng(5);
    let mut tr = Tracker::new(blue_model(), TrackerConfig::default()).unwrap();
    let blob = |cx: f64| Blob {
        cx,
        cy: 120.0,
        a: 30.0,
        b: 15.0,
        deg: 20.0,
        rgb: BLUE,
    };
    // Acquisition on the first frame, without any initial window.
    let px = render(w, h, &mut rng, 8, &[blob(100.0)]);
    let TrackOutcome::Tracked(t) = tr.step(RgbView::packed(&px, w, h).unwrap()) else {
        panic!("not acquired");
    };
    assert!(t.acquired);
    assert!((f64::from(t.rect.center.x) - 100.0).abs() < 3.0, "{t:?}");
    assert!((t.rect.size.height - 60.0).abs() < 6.0, "{t:?}");
    // Tracking steps are CamShift from the previous window, exactly.
    let mut window = t.window;
    for i in 1..8 {
        let px = render(w, h, &mut rng, 8, &[blob(100.0 + 5.0 * f64::from(i))]);
        let frame = RgbView::packed(&px, w, h).unwrap();
        let want = opencv_step(frame, tr.model(), window, TermCriteria::OPENCV_SAMPLE).unwrap();
        let TrackOutcome::Tracked(t) = tr.step(frame) else {
            panic!("lost at {i}");
        };
        assert!(!t.acquired);
        assert_eq!((t.window, t.rect), want);
        assert_eq!(t.major, t.rect.major_axis());
        window = t.window;
    }
    // Target gone: lost (never an ellipse), and it stays lost while absent.
    for _ in 0..3 {
        let px = render(w, h, &mut rng, 8, &[]);
        let out = tr.step(RgbView::packed(&px, w, h).unwrap());
        assert!(matches!(out, TrackOutcome::Lost(_)), "{out:?}");
        assert!(!tr.is_tracking());
    }
    // Back elsewhere: re-acquired by the full-frame search.
    let px = render(w, h, &mut rng, 8, &[blob(250.0)]);
    let TrackOutcome::Tracked(t) = tr.step(RgbView::packed(&px, w, h).unwrap()) else {
        panic!("not re-acquired");
    };
    assert!(
        t.acquired && (f64::from(t.rect.center.x) - 250.0).abs() < 3.0,
        "{t:?}"
    );
}

#[test]
fn loss_reasons() {
    let (w, h) = (200, 150);
    let mut rng = Rng(9);
    let cfg = TrackerConfig::default();
    // Whole frame of the target colour: the window covers the image.
    let mut tr = Tracker::new(blue_model(), cfg).unwrap();
    let px = render(
        w,
        h,
        &mut rng,
        0,
        &[Blob {
            cx: 100.0,
            cy: 75.0,
            a: 400.0,
            b: 400.0,
            deg: 0.0,
            rgb: BLUE,
        }],
    );
    assert!(matches!(
        tr.step(RgbView::packed(&px, w, h).unwrap()),
        TrackOutcome::Lost(LostReason::Runaway { .. })
    ));
    // A tiny speck: too little mass.
    let px = render(
        w,
        h,
        &mut rng,
        0,
        &[Blob {
            cx: 50.0,
            cy: 50.0,
            a: 1.5,
            b: 1.5,
            deg: 0.0,
            rgb: BLUE,
        }],
    );
    assert!(matches!(
        tr.step(RgbView::packed(&px, w, h).unwrap()),
        TrackOutcome::Lost(LostReason::TooLittleMass { .. })
    ));
    // Nothing at all.
    let px = render(w, h, &mut rng, 0, &[]);
    assert_eq!(
        tr.step(RgbView::packed(&px, w, h).unwrap()),
        TrackOutcome::Lost(LostReason::NoMass)
    );
    // A thin line of target colour: the box collapses to a minor axis < 2 px.
    let mut tr = Tracker::new(
        blue_model(),
        TrackerConfig {
            min_mass: 5.0,
            min_fill: 0.0,
            ..cfg
        },
    )
    .unwrap();
    let mut px = render(w, h, &mut rng, 0, &[]);
    for x in 40..120 {
        px[3 * (70 * w + x)..3 * (70 * w + x) + 3].copy_from_slice(&BLUE);
    }
    assert!(matches!(
        tr.step(RgbView::packed(&px, w, h).unwrap()),
        TrackOutcome::Lost(LostReason::Collapsed { .. })
    ));
    // Tracking window over sparse speckles of target colour: too sparse.
    let mut tr = Tracker::new(
        blue_model(),
        TrackerConfig {
            min_fill: 0.2,
            ..cfg
        },
    )
    .unwrap();
    let mut px = render(w, h, &mut rng, 0, &[]);
    for y in (20..130).step_by(4) {
        for x in (20..180).step_by(4) {
            px[3 * (y * w + x)..3 * (y * w + x) + 3].copy_from_slice(&BLUE);
        }
    }
    tr.set_window(Rect::new(60, 40, 80, 60)).unwrap();
    assert!(matches!(
        tr.step(RgbView::packed(&px, w, h).unwrap()),
        TrackOutcome::Lost(LostReason::TooSparse { .. })
    ));
    assert!(!tr.is_tracking());
}

#[test]
fn construction_checks() {
    let empty = HueModel::from_hue_range(0, 179, 180, MaskParams::OPENCV_SAMPLE).unwrap();
    assert_eq!(
        Tracker::new(empty, TrackerConfig::default()).unwrap_err(),
        VisionError::EmptyModel
    );
    let bad = TrackerConfig {
        min_fill: 2.0,
        ..TrackerConfig::default()
    };
    assert!(matches!(
        Tracker::new(blue_model(), bad),
        Err(VisionError::BadConfig(_))
    ));
    let mut tr = Tracker::new(blue_model(), TrackerConfig::default()).unwrap();
    assert!(tr.set_window(Rect::new(0, 0, 0, 3)).is_err());
}

#[test]
fn strongest_region_bounds_the_biggest_blob() {
    let mut prob = GrayImage::new(320, 240).unwrap();
    for y in 100..140 {
        for x in 50..130 {
            prob.row_mut(y)[x] = 255;
        }
    }
    for y in 10..20 {
        for x in 250..262 {
            prob.row_mut(y)[x] = 255;
        }
    }
    let r = strongest_region(&prob).unwrap();
    // Edge blocks holding under a quarter of the peak block's mass are left out, so
    // the bounds are within a block of the blob's.
    assert!(r.x <= 50 + 16 && r.x + r.width >= 130 - 16, "{r:?}");
    assert!(r.y <= 100 && r.y + r.height >= 140, "{r:?}");
    assert!(
        r.x >= 32 && r.x + r.width <= 144 && r.y >= 96 && r.y + r.height <= 144,
        "{r:?}"
    );
    assert_eq!(strongest_region(&GrayImage::new(10, 10).unwrap()), None);
}
