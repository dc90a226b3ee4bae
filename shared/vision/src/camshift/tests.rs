use super::*;
use crate::image::GrayImage;

/// A filled ellipse of value `v` (pixel centres inside).
#[allow(clippy::too_many_arguments)]
fn ellipse(w: usize, h: usize, cx: f64, cy: f64, a: f64, b: f64, deg: f64, v: u8) -> GrayImage {
    let mut img = GrayImage::new(w, h).unwrap();
    let (s, c) = deg.to_radians().sin_cos();
    for y in 0..h {
        for x in 0..w {
            let (dx, dy) = (x as f64 - cx, y as f64 - cy);
            let (u, t) = (dx * c + dy * s, -dx * s + dy * c);
            if (u / a).powi(2) + (t / b).powi(2) <= 1.0 {
                img.row_mut(y)[x] = v;
            }
        }
    }
    img
}

/// Moments the slow, obvious way.
fn naive(img: &GrayImage, r: Rect) -> RawMoments {
    let mut m = RawMoments::default();
    for y in 0..r.height as u64 {
        for x in 0..r.width as u64 {
            let v = u64::from(img.get(r.x as usize + x as usize, r.y as usize + y as usize));
            m.m00 += v;
            m.m10 += x * v;
            m.m01 += y * v;
            m.m20 += x * x * v;
            m.m11 += x * y * v;
            m.m02 += y * y * v;
        }
    }
    m
}

#[test]
fn moments_match_naive_sums() {
    let img = ellipse(64, 48, 30.0, 20.0, 15.0, 6.0, 30.0, 200);
    let r = Rect::new(7, 3, 50, 40);
    assert_eq!(img.view().moments(r, true), naive(&img, r));
    // Widths around the chunk size, and all-255 rows of the largest width (the
    // u32 chunk sums are at their largest there).
    for w in [1, 15, 16, 17, 33, 63] {
        let r = Rect::new(1, 2, w, 30);
        assert_eq!(img.view().moments(r, true), naive(&img, r));
    }
    let full = GrayImage::from_vec(vec![255; 4096 * 2], 4096, 2).unwrap();
    let r = Rect::new(0, 0, 4096, 2);
    assert_eq!(full.view().moments(r, true), naive(&full, r));
    let m = full.view().moments(r, false);
    assert_eq!(
        (m.m00, m.m10, m.m01, m.m20),
        (255 * 8192, 255 * 4095 * 4096, 255 * 4096, 0)
    );
}

#[test]
fn shifted_moments_equal_direct_moments() {
    let img = ellipse(120, 90, 60.0, 40.0, 30.0, 15.0, 20.0, 255);
    let mut v = img.view();
    let old = Rect::new(30, 20, 50, 40);
    let om = AbsMoments::of(&mut v, old);
    for (dx, dy) in [
        (0, 0),
        (3, -2),
        (-7, 5),
        (20, 0),
        (0, -15),
        (40, 30),
        (-30, 25),
    ] {
        let new = Rect::new(old.x + dx, old.y + dy, old.width, old.height);
        let new = new.intersect(&Rect::new(0, 0, 120, 90));
        let want = AbsMoments::of(&mut v, new);
        assert_eq!(shifted_moments(&mut v, old, om, new), want, "{dx} {dy}");
        assert_eq!(want.local(new).m10, v.moments(new, false).m10);
    }
}

#[test]
fn intersect_is_opencv_and() {
    let img = Rect::new(0, 0, 640, 480);
    assert_eq!(
        Rect::new(-5, -5, 10, 10).intersect(&img),
        Rect::new(0, 0, 5, 5)
    );
    assert_eq!(Rect::new(700, 5, 10, 10).intersect(&img), Rect::default());
    assert_eq!(
        Rect::new(635, 475, 10, 10).intersect(&img),
        Rect::new(635, 475, 5, 5)
    );
}

#[test]
fn round_half_even() {
    assert_eq!(cv_round(0.5), 0);
    assert_eq!(cv_round(1.5), 2);
    assert_eq!(cv_round(-0.5), 0);
    assert_eq!(cv_round(-1.5), -2);
    assert_eq!(cv_round(2.5000001), 3);
}

#[test]
fn camshift_finds_a_rotated_ellipse() {
    let img = ellipse(640, 480, 300.0, 200.0, 60.0, 20.0, 30.0, 255);
    let mut win = Rect::new(250, 170, 60, 60);
    let mut last = None;
    for _ in 0..12 {
        let r = cam_shift(&mut img.view(), win, TermCriteria::OPENCV_SAMPLE).unwrap();
        win = r.window;
        last = Some(r);
    }
    let r = last.unwrap().rect;
    // Uniform ellipse: 4 sigma axes equal the true full axes (120 x 40) closely.
    assert!((r.size.height - 120.0).abs() < 1.5, "{r:?}");
    assert!((r.size.width - 40.0).abs() < 1.5, "{r:?}");
    // Major axis at +30 deg in image coordinates (y down) -> angle = 120.
    assert!((r.angle_deg - 120.0).abs() < 0.5, "{r:?}");
    assert!((r.center.x - 300.0).abs() <= 1.0 && (r.center.y - 200.0).abs() <= 1.0);
    let (p1, p2) = r.major_axis();
    let (dx, dy) = (p1.x - p2.x, p1.y - p2.y);
    assert!(((dx * dx + dy * dy).sqrt() - f64::from(r.size.height)).abs() < 1e-3);
    assert!(p1.x > p2.x && p1.y > p2.y); // +30 deg: down-right
    let (q1, q2) = r.minor_axis();
    let dot = (q1.x - q2.x) * dx + (q1.y - q2.y) * dy;
    assert!(dot.abs() < 1e-6);
}

#[test]
fn empty_image_grows_the_window_and_returns_zero_box() {
    let img = GrayImage::new(640, 480).unwrap();
    let r = cam_shift(
        &mut img.view(),
        Rect::new(100, 100, 50, 40),
        TermCriteria::OPENCV_SAMPLE,
    )
    .unwrap();
    assert!(r.is_empty() && r.rect.is_empty());
    assert_eq!(r.window, Rect::new(90, 90, 70, 60));
    // Origin clamped at 0: far side still grows by 20.
    let r = cam_shift(
        &mut img.view(),
        Rect::new(5, 0, 50, 40),
        TermCriteria::OPENCV_SAMPLE,
    )
    .unwrap();
    assert_eq!(r.window, Rect::new(0, 0, 70, 60));
    let r = cam_shift(
        &mut img.view(),
        Rect::new(600, 450, 40, 30),
        TermCriteria::OPENCV_SAMPLE,
    )
    .unwrap();
    assert_eq!(r.window, Rect::new(590, 440, 50, 40));
}

#[test]
fn mean_shift_moves_by_integer_steps_and_stops() {
    // A single bright pixel at (40, 30): a 11x11 window at (0,0) sees nothing.
    let mut img = GrayImage::new(100, 80).unwrap();
    img.row_mut(30)[40] = 255;
    let r = mean_shift(
        &mut img.view(),
        Rect::new(0, 0, 11, 11),
        TermCriteria::OPENCV_SAMPLE,
    )
    .unwrap();
    assert_eq!(
        r,
        MeanShift {
            window: Rect::new(0, 0, 11, 11),
            iterations: 0
        }
    );
    // Window containing it: centre moves onto it; dx = round(5 - 5.5) = round(-0.5) = 0.
    let r = mean_shift(
        &mut img.view(),
        Rect::new(35, 25, 11, 11),
        TermCriteria::OPENCV_SAMPLE,
    )
    .unwrap();
    assert_eq!(r.window, Rect::new(35, 25, 11, 11));
    let r = mean_shift(
        &mut img.view(),
        Rect::new(33, 22, 11, 11),
        TermCriteria::OPENCV_SAMPLE,
    )
    .unwrap();
    // dx = round(7 - 5.5) = 2 (1.5 -> 2), dy = round(8 - 5.5) = 2 (2.5 -> 2); then
    // dx = round(5 - 5.5) = 0, dy = round(6 - 5.5) = 0 (0.5 -> 0): stop.
    assert_eq!(r.window, Rect::new(35, 24, 11, 11));
    assert_eq!(r.iterations, 1);
    assert!(
        mean_shift(
            &mut img.view(),
            Rect::new(0, 0, 0, 5),
            TermCriteria::OPENCV_SAMPLE
        )
        .is_err()
    );
}

#[test]
fn mean_shift_recentres_an_outside_window() {
    let img = ellipse(100, 80, 50.0, 40.0, 3.0, 3.0, 0.0, 255);
    // Entirely outside: clipped to empty -> 1x1 at the centre, which is on the blob;
    // the centring uses the clipped window's size 0.
    let r = mean_shift(
        &mut img.view(),
        Rect::new(200, 200, 10, 10),
        TermCriteria::OPENCV_SAMPLE,
    )
    .unwrap();
    assert_eq!(r.window, Rect::new(50, 40, 1, 1));
}

/// The wide row sums equal the scalar ones on every path, first and second order, for
/// rows of every length up to 300 and for the widest image rows at full probability.
#[test]
fn row_sums_equal_on_every_path() {
    let mut s = 12345u32;
    let mut rows: Vec<Vec<u8>> = (0..300)
        .map(|len| {
            (0..len)
                .map(|_| {
                    s = s.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                    (s >> 24) as u8
                })
                .collect()
        })
        .collect();
    rows.push(vec![255; crate::MAX_DIMENSION]);
    rows.push(vec![255; 2048 + 37]);
    for row in &rows {
        // Independent of the chunked code: straight u64 sums.
        let mut want = (0u64, 0u64, 0u64);
        for (x, &v) in row.iter().enumerate() {
            let (x, v) = (x as u64, u64::from(v));
            want = (want.0 + v, want.1 + x * v, want.2 + x * x * v);
        }
        for simd in Simd::available() {
            assert_eq!(
                row_sums(row, true, simd),
                want,
                "{simd:?} len {}",
                row.len()
            );
            let first = (want.0, want.1, 0);
            assert_eq!(
                row_sums(row, false, simd),
                first,
                "{simd:?} len {}",
                row.len()
            );
        }
    }
}
