use crate::camshift::Rect;
use crate::error::VisionError;
use crate::hsv::{HsvImage, rgb_to_hsv};
use crate::image::{GrayImage, RgbView};

/// The hue range the histogram spans, as in the camshift sample's `[0, 180]` ranges.
const HUE_HI: f64 = 180.0;

/// Which pixels count: `cv2.inRange(hsv, (0, smin, vmin), (180, 255, vmax))`, inclusive.
/// Hue and the upper saturation bound never exclude anything (H <= 179, S <= 255).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MaskParams {
    pub smin: u8,
    pub vmin: u8,
    pub vmax: u8,
}

impl MaskParams {
    /// The camshift sample's `(0, 60, 32)`-`(180, 255, 255)`.
    pub const OPENCV_SAMPLE: Self = Self {
        smin: 60,
        vmin: 32,
        vmax: 255,
    };

    pub fn new(smin: u8, vmin: u8, vmax: u8) -> Result<Self, VisionError> {
        if vmin > vmax {
            return Err(VisionError::BadMask { vmin, vmax });
        }
        Ok(Self { smin, vmin, vmax })
    }

    pub fn lower(&self) -> [u8; 3] {
        [0, self.smin, self.vmin]
    }
    pub fn upper(&self) -> [u8; 3] {
        [180, 255, self.vmax]
    }

    #[inline]
    pub fn contains(&self, hsv: [u8; 3]) -> bool {
        hsv[1] >= self.smin && hsv[2] >= self.vmin && hsv[2] <= self.vmax
    }
}

/// calcHist's bin for hue value `j` (uniform range [0, 180)): floor(j * a + b) in double,
/// a = bins / 180, b = -a * 0, clamped to the last bin; `None` outside the range. For
/// some bin counts (26, 52, ...) this differs from `j * bins / 180`.
pub(crate) fn hue_bin(j: u32, bins: usize) -> Option<usize> {
    if f64::from(j) >= HUE_HI {
        return None;
    }
    let a = bins as f64 / HUE_HI;
    let b = -a * 0.0;
    let idx = (f64::from(j) * a + b).floor() as i64;
    Some(idx.clamp(0, bins as i64 - 1) as usize)
}

/// cv::normalize(NORM_MINMAX, 0, 255) on a CV_32F histogram: the scale and shift are
/// rounded to f32, the affine map is evaluated in double and rounded to f32 (pure f32
/// arithmetic gives different values). The smallest bin maps to (nearly) 0.
pub(crate) fn normalize_minmax(counts: &[f32]) -> Vec<f32> {
    let (mut smin, mut smax) = (f64::INFINITY, f64::NEG_INFINITY);
    for &c in counts {
        smin = smin.min(f64::from(c));
        smax = smax.max(f64::from(c));
    }
    let range = smax - smin;
    let inv = if range > f64::EPSILON {
        1.0 / range
    } else {
        0.0
    };
    let scale = f64::from((255.0 * inv) as f32);
    let shift = f64::from(0.0f32) - f64::from((smin * scale) as f32);
    counts
        .iter()
        .map(|&c| (f64::from(c) * scale + shift) as f32)
        .collect()
}

/// A CAMSHIFT colour model: a normalised hue histogram plus the S/V mask, and the
/// per-hue back-projection lookup table calcBackProject derives from it.
#[derive(Debug, Clone, PartialEq)]
pub struct HueModel {
    mask: MaskParams,
    hist: Vec<f32>,
    /// Back-projection value per hue value (0..=179; 180..=255 never occur and are 0).
    lut: [u8; 256],
}

fn check_bins(bins: usize) -> Result<(), VisionError> {
    if bins == 0 || bins > 256 {
        return Err(VisionError::BadBins(bins));
    }
    Ok(())
}

fn check_roi(roi: Rect, width: usize, height: usize) -> Result<(), VisionError> {
    let inside = roi.width > 0
        && roi.height > 0
        && roi.x >= 0
        && roi.y >= 0
        && (roi.x as i64 + roi.width as i64) <= width as i64
        && (roi.y as i64 + roi.height as i64) <= height as i64;
    if inside {
        Ok(())
    } else {
        Err(VisionError::RoiOutside { roi, width, height })
    }
}

impl HueModel {
    /// From an already normalised histogram (e.g. stored in config).
    pub fn from_histogram(hist: Vec<f32>, mask: MaskParams) -> Result<Self, VisionError> {
        check_bins(hist.len())?;
        let mut lut = [0u8; 256];
        for (j, l) in lut.iter_mut().enumerate() {
            if let Some(b) = hue_bin(j as u32, hist.len()) {
                // saturate_cast<uchar>(float): round half to even, then clamp.
                *l = (hist[b] * 1.0f32).round_ties_even().clamp(0.0, 255.0) as u8;
            }
        }
        Ok(Self { mask, hist, lut })
    }

    /// From raw bin counts (calcHist output), normalised MINMAX to 0..255.
    pub fn from_counts(counts: &[f32], mask: MaskParams) -> Result<Self, VisionError> {
        check_bins(counts.len())?;
        Self::from_histogram(normalize_minmax(counts), mask)
    }

    /// The camshift sample's model: histogram of the ROI of an HSV image, counting only
    /// pixels inside the mask.
    pub fn from_hsv_roi(
        hsv: &HsvImage,
        roi: Rect,
        bins: usize,
        mask: MaskParams,
    ) -> Result<Self, VisionError> {
        check_bins(bins)?;
        check_roi(roi, hsv.width(), hsv.height())?;
        Self::from_pixels(roi, bins, mask, |x, y| hsv.pixel(x, y))
    }

    /// Same model straight from an RGB frame, converting only the ROI.
    pub fn from_rgb_roi(
        frame: RgbView<'_>,
        roi: Rect,
        bins: usize,
        mask: MaskParams,
    ) -> Result<Self, VisionError> {
        check_bins(bins)?;
        check_roi(roi, frame.width(), frame.height())?;
        Self::from_pixels(roi, bins, mask, |x, y| rgb_to_hsv(frame.pixel(x, y)))
    }

    fn from_pixels(
        roi: Rect,
        bins: usize,
        mask: MaskParams,
        hsv_at: impl Fn(usize, usize) -> [u8; 3],
    ) -> Result<Self, VisionError> {
        let mut counts = vec![0u32; bins];
        for y in roi.y as usize..(roi.y + roi.height) as usize {
            for x in roi.x as usize..(roi.x + roi.width) as usize {
                let p = hsv_at(x, y);
                if mask.contains(p)
                    && let Some(b) = hue_bin(u32::from(p[0]), bins)
                {
                    counts[b] += 1;
                }
            }
        }
        // calcHist accumulates integers and stores them as f32 (exact below 2^24).
        let counts: Vec<f32> = counts.iter().map(|&c| c as f32).collect();
        Self::from_counts(&counts, mask)
    }

    /// A config-driven model: the histogram of a uniform hue distribution over
    /// `lo..=hi` (wrapping through 0 when `lo > hi`, e.g. red 170..=10), i.e. one count
    /// per hue value, so bins only partly inside the range get proportionally less.
    pub fn from_hue_range(
        lo: u8,
        hi: u8,
        bins: usize,
        mask: MaskParams,
    ) -> Result<Self, VisionError> {
        check_bins(bins)?;
        for h in [lo, hi] {
            if h >= 180 {
                return Err(VisionError::BadHue(h));
            }
        }
        let mut counts = vec![0f32; bins];
        let hues: Vec<u8> = if lo <= hi {
            (lo..=hi).collect()
        } else {
            (lo..180).chain(0..=hi).collect()
        };
        for h in hues {
            if let Some(b) = hue_bin(u32::from(h), bins) {
                counts[b] += 1.0;
            }
        }
        Self::from_counts(&counts, mask)
    }

    pub fn bins(&self) -> usize {
        self.hist.len()
    }
    pub fn mask(&self) -> MaskParams {
        self.mask
    }
    /// The normalised histogram (0..=255 as f32), what cv2.normalize leaves in `hist`.
    pub fn histogram(&self) -> &[f32] {
        &self.hist
    }
    /// Back-projection value per hue value.
    pub fn lut(&self) -> &[u8; 256] {
        &self.lut
    }

    /// True when every hue back-projects to 0: such a model can never track anything
    /// (e.g. a ROI with no pixel inside the mask, or a histogram with all bins equal,
    /// which MINMAX normalisation maps to all zeros).
    pub fn is_empty(&self) -> bool {
        self.lut.iter().all(|&v| v == 0)
    }

    /// calcBackProject alone (no mask): `lut[H]` per pixel.
    pub fn back_project_hsv(&self, hsv: &HsvImage) -> GrayImage {
        let data = hsv
            .as_slice()
            .chunks_exact(3)
            .map(|p| self.lut[p[0] as usize])
            .collect();
        GrayImage::from_raw(data, hsv.width(), hsv.height())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bin_rule_uses_double_expression() {
        // 90 * (26/180) is 12.999999999999998 in double: bin 12, not 90*26/180 = 13.
        assert_eq!(hue_bin(90, 26), Some(12));
        assert_eq!(90 * 26 / 180, 13);
        for j in 0..180 {
            assert_eq!(hue_bin(j, 16), Some((j * 16 / 180) as usize));
            assert_eq!(hue_bin(j, 180), Some(j as usize));
        }
        assert_eq!(hue_bin(180, 16), None);
        assert_eq!(hue_bin(255, 16), None);
        assert_eq!(hue_bin(179, 256), Some(254));
    }

    #[test]
    fn normalize_matches_cv2_values() {
        // cv2.normalize(np.float32([[3],[10],[7],[3]]), None, 0, 255, NORM_MINMAX)
        // gives 3.8147e-6 for the minimum: shift is rounded to f32 separately from
        // scale and the sum is taken in double (pure f32 would give exactly 0).
        let n = normalize_minmax(&[3.0, 10.0, 7.0, 3.0]);
        assert_eq!(n, vec![3.814_697_3e-6, 255.0, 145.714_28, 3.814_697_3e-6]);
        // Equal bins: scale 0, everything maps to 0.
        assert_eq!(normalize_minmax(&[5.0, 5.0]), vec![0.0, 0.0]);
    }

    #[test]
    fn lut_rounds_half_to_even() {
        let mut hist = vec![0.0f32; 16];
        hist[0] = 0.5;
        hist[1] = 1.5;
        hist[2] = 2.5;
        hist[3] = 254.5;
        let m = HueModel::from_histogram(hist, MaskParams::OPENCV_SAMPLE).unwrap();
        // hue 0..11 -> bin 0, 12..22 -> bin 1, ...
        assert_eq!(m.lut()[0], 0);
        assert_eq!(m.lut()[12], 2);
        assert_eq!(m.lut()[23], 2);
        assert_eq!(m.lut()[34], 254);
        assert_eq!(m.lut()[180], 0);
    }

    #[test]
    fn rgb_and_hsv_roi_models_agree() {
        let (w, h) = (40usize, 30usize);
        let mut px = vec![0u8; w * h * 3];
        let mut s = 12345u32;
        for p in &mut px {
            s = s.wrapping_mul(1_103_515_245).wrapping_add(12345);
            *p = (s >> 16) as u8;
        }
        let frame = RgbView::packed(&px, w, h).unwrap();
        let hsv = HsvImage::from_rgb(frame);
        let roi = Rect::new(5, 4, 20, 15);
        for bins in [16, 26, 180] {
            let a = HueModel::from_rgb_roi(frame, roi, bins, MaskParams::OPENCV_SAMPLE).unwrap();
            let b = HueModel::from_hsv_roi(&hsv, roi, bins, MaskParams::OPENCV_SAMPLE).unwrap();
            assert_eq!(a, b);
            assert!(!a.is_empty());
            assert_eq!(a.histogram().iter().cloned().fold(0.0, f32::max), 255.0);
        }
        assert!(matches!(
            HueModel::from_rgb_roi(
                frame,
                Rect::new(30, 0, 11, 5),
                16,
                MaskParams::OPENCV_SAMPLE
            ),
            Err(VisionError::RoiOutside { .. })
        ));
        assert!(matches!(
            HueModel::from_rgb_roi(frame, roi, 0, MaskParams::OPENCV_SAMPLE),
            Err(VisionError::BadBins(0))
        ));
    }

    #[test]
    fn hue_range_model() {
        let m = HueModel::from_hue_range(100, 120, 180, MaskParams::OPENCV_SAMPLE).unwrap();
        assert_eq!(m.lut()[99], 0);
        assert_eq!(m.lut()[100], 255);
        assert_eq!(m.lut()[120], 255);
        assert_eq!(m.lut()[121], 0);
        // Wrapping red range, 16 bins of 11.25 hues: bin 0 (0..=11) fully inside
        // 170..=10 only for 0..=10 -> 11 counts; bin 15 (169..=179) has 10.
        let r = HueModel::from_hue_range(170, 10, 16, MaskParams::OPENCV_SAMPLE).unwrap();
        assert_eq!(r.lut()[0], 255);
        assert_eq!(r.lut()[175], (255.0f32 * 10.0 / 11.0).round() as u8);
        assert_eq!(r.lut()[90], 0);
        assert!(HueModel::from_hue_range(0, 180, 16, MaskParams::OPENCV_SAMPLE).is_err());
        // Every bin equal -> MINMAX maps all to 0 -> an empty model.
        assert!(
            HueModel::from_hue_range(0, 179, 180, MaskParams::OPENCV_SAMPLE)
                .unwrap()
                .is_empty()
        );
    }
}
