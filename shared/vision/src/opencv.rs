//! A plain replica of one frame of OpenCV's camshift sample (samples/python/camshift.py),
//! kept deliberately naive (three full-frame passes) as the conformance reference.

use crate::camshift::{Rect, RotatedRect, TermCriteria, cam_shift};
use crate::error::VisionError;
use crate::hsv::HsvImage;
use crate::image::RgbView;
use crate::model::{HueModel, MaskParams};

/// The sample's model: `hsv = cvtColor(frame)`, `mask = inRange(hsv, lo, hi)`,
/// `calcHist([hsv_roi], [0], mask_roi, [bins], [0, 180])`, `normalize(0, 255, MINMAX)`.
pub fn opencv_initial_model(
    frame: RgbView<'_>,
    roi: Rect,
    bins: usize,
    mask: MaskParams,
) -> Result<HueModel, VisionError> {
    let hsv = HsvImage::from_rgb(frame);
    HueModel::from_hsv_roi(&hsv, roi, bins, mask)
}

/// One frame of the sample: full-frame HSV, `inRange` mask, `calcBackProject`,
/// `prob &= mask`, `CamShift(prob, window, criteria)`. Returns the new window and box.
pub fn opencv_step(
    frame: RgbView<'_>,
    model: &HueModel,
    window: Rect,
    criteria: TermCriteria,
) -> Result<(Rect, RotatedRect), VisionError> {
    let hsv = HsvImage::from_rgb(frame);
    let mask = hsv.in_range(model.mask().lower(), model.mask().upper());
    let mut prob = model.back_project_hsv(&hsv);
    prob.and_assign(&mask)?;
    let r = cam_shift(&mut prob.view(), window, criteria)?;
    Ok((r.window, r.rect))
}
