use super::*;
use crate::camshift::{TermCriteria, cam_shift};
use crate::hsv::{HsvImage, rgb_to_hsv};
use crate::model::MaskParams;

fn reference_value(model: &HueModel, rgb: [u8; 3]) -> u8 {
    let hsv = rgb_to_hsv(rgb);
    if model.mask().contains(hsv) {
        model.lut()[hsv[0] as usize]
    } else {
        0
    }
}

fn models() -> Vec<HueModel> {
    let mut out = Vec::new();
    for (mask, lo, hi, bins) in [
        (MaskParams::OPENCV_SAMPLE, 100u8, 130u8, 16usize),
        (MaskParams::new(0, 0, 255).unwrap(), 170, 25, 26),
        (MaskParams::new(255, 0, 255).unwrap(), 0, 90, 180),
        (MaskParams::new(30, 200, 210).unwrap(), 10, 170, 7),
    ] {
        out.push(HueModel::from_hue_range(lo, hi, bins, mask).unwrap());
    }
    out
}

#[test]
fn fused_equals_backproject_and_mask_on_all_colours() {
    for model in models() {
        let k = FusedKernel::new(&model);
        // All 2^24 in release; a 1-in-7 sample of (r, g) in debug builds keeps the
        // suite quick while still covering every b and every V.
        let step = if cfg!(debug_assertions) { 7 } else { 1 };
        for r in (0..=255u8).step_by(step).chain([255]) {
            for g in (0..=255u8).step_by(step).chain([255]) {
                for b in 0..=255u8 {
                    assert_eq!(
                        k.eval(r, g, b),
                        reference_value(&model, [r, g, b]),
                        "{r} {g} {b}"
                    );
                }
            }
        }
    }
}

/// Every wide path the CPU has, for `model`.
fn wide_kernels(model: &HueModel) -> Vec<FusedKernel> {
    Simd::available()
        .into_iter()
        .filter(|&s| s != Simd::Scalar)
        .map(|s| FusedKernel::new(model).with_simd(s))
        .collect()
}

#[test]
fn simd_rows_equal_scalar_on_all_colours() {
    for (model, k) in models()
        .into_iter()
        .flat_map(|m| wide_kernels(&m).into_iter().map(move |k| (m.clone(), k)))
    {
        assert_eq!(
            FusedKernel::new(&model).simd(),
            *Simd::available().last().unwrap()
        );
        let scalar = k.clone().with_simd(Simd::Scalar);
        // One row per (r, g): all 256 b values, then rows of other lengths to exercise
        // the overlapping last vector and the scalar tail. Every r in release builds,
        // every 5th in debug builds.
        let mut rgb = vec![0u8; 256 * 3];
        let mut a = vec![0u8; 256];
        let mut b = vec![0u8; 256];
        let step = if cfg!(debug_assertions) { 5 } else { 1 };
        for r in (0..=255u8).step_by(step) {
            for g in 0..=255u8 {
                for (i, p) in rgb.chunks_exact_mut(3).enumerate() {
                    p.copy_from_slice(&[r, g, i as u8]);
                }
                let len = match g % 4 {
                    0 => 256,
                    1 => 253 - (r as usize % 8),
                    2 => 15 + (r as usize % 20),
                    _ => 33 + (r as usize % 31),
                };
                a[..len].fill(0xAA);
                k.eval_row(&rgb[..3 * len], &mut a[..len]);
                scalar.eval_row(&rgb[..3 * len], &mut b[..len]);
                assert_eq!(a[..len], b[..len], "{:?} r {r} g {g} len {len}", k.simd());
            }
        }
    }
}

/// The wide kernels' mask (dmin as a line plus a two-bit correction) holds for every
/// smin and V range, on every (V, diff) pair.
#[test]
fn simd_mask_equals_scalar_for_every_smin() {
    let mut rgb = Vec::new();
    for v in 0..=255u8 {
        for diff in 0..=v {
            rgb.extend_from_slice(&[v, v - diff, v - diff / 2]);
        }
    }
    let n = rgb.len() / 3;
    let (mut a, mut b) = (vec![0u8; n], vec![0u8; n]);
    for smin in 0..=255u8 {
        for (vmin, vmax) in [(0u8, 255u8), (32, 255), (1, 200), (77, 78), (0, 0)] {
            let mask = MaskParams::new(smin, vmin, vmax).unwrap();
            let model = HueModel::from_histogram(vec![200.0; 4], mask).unwrap();
            let scalar = FusedKernel::new(&model).with_simd(Simd::Scalar);
            scalar.eval_row(&rgb, &mut b);
            let best = *Simd::available().last().unwrap();
            assert_eq!(FusedKernel::new(&model).simd(), best, "smin {smin}");
            for k in wide_kernels(&model) {
                k.eval_row(&rgb, &mut a);
                assert!(a == b, "smin {smin} v {vmin}..={vmax} {:?}", k.simd());
            }
        }
    }
}

fn random_frame(seed: u32, w: usize, h: usize) -> Vec<u8> {
    let mut s = seed;
    (0..w * h * 3)
        .map(|_| {
            s = s.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (s >> 24) as u8
        })
        .collect()
}

#[test]
fn full_frame_fused_equals_three_passes() {
    let (w, h) = (97, 61);
    let px = random_frame(7, w, h);
    let frame = RgbView::packed(&px, w, h).unwrap();
    for model in models() {
        let hsv = HsvImage::from_rgb(frame);
        let mut prob = model.back_project_hsv(&hsv);
        prob.and_assign(&hsv.in_range(model.mask().lower(), model.mask().upper()))
            .unwrap();
        let mut fused = GrayImage::new(1, 1).unwrap();
        FusedKernel::new(&model).back_project(frame, &mut fused);
        assert_eq!(fused, prob);
    }
}

#[test]
fn lazy_moments_equal_full_moments_and_evaluate_once() {
    let (w, h) = (120, 90);
    let px = random_frame(3, w, h);
    let frame = RgbView::packed(&px, w, h).unwrap();
    let model = &models()[1];
    let k = FusedKernel::new(model);
    let mut full = GrayImage::new(1, 1).unwrap();
    k.back_project(frame, &mut full);
    let mut scratch = FastBackProjection::new();
    let mut lazy = scratch.source(frame, &k);
    for r in [
        Rect::new(10, 10, 30, 20),
        Rect::new(5, 15, 30, 20),
        Rect::new(35, 12, 10, 40),
        Rect::new(0, 0, 120, 90),
    ] {
        assert_eq!(lazy.moments(r, true), full.view().moments(r, true));
    }
    assert_eq!(lazy.evaluated_pixels(), (w * h) as u64);
    // A new frame starts from nothing.
    let mut lazy = scratch.source(frame, &k);
    let r = Rect::new(1, 2, 3, 4);
    assert_eq!(
        lazy.moments(r, false).m00,
        full.view().moments(r, false).m00
    );
    assert_eq!(lazy.evaluated_pixels(), 12);
    let res = cam_shift(
        &mut lazy,
        Rect::new(40, 30, 20, 20),
        TermCriteria::OPENCV_SAMPLE,
    );
    let want = cam_shift(
        &mut full.view(),
        Rect::new(40, 30, 20, 20),
        TermCriteria::OPENCV_SAMPLE,
    );
    assert_eq!(res, want);
}
