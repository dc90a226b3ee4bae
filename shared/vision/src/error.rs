use crate::camshift::Rect;

/// Invalid inputs. Algorithm outcomes (a lost target) are not errors: see
/// [`crate::TrackOutcome`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum VisionError {
    #[error("image size {width}x{height}: width and height must be at least 1")]
    EmptyImage { width: usize, height: usize },
    #[error("image size {width}x{height} exceeds the supported maximum of {max} per side")]
    ImageTooLarge {
        width: usize,
        height: usize,
        max: usize,
    },
    #[error("stride {stride} bytes is shorter than one row of {width} pixels ({min} bytes)")]
    StrideTooSmall {
        stride: usize,
        width: usize,
        min: usize,
    },
    #[error(
        "buffer of {len} bytes is too small for {width}x{height} with stride {stride} \
         (needs {needed} bytes)"
    )]
    BufferTooSmall {
        len: usize,
        width: usize,
        height: usize,
        stride: usize,
        needed: usize,
    },
    #[error("image sizes differ: {a_width}x{a_height} vs {b_width}x{b_height}")]
    SizeMismatch {
        a_width: usize,
        a_height: usize,
        b_width: usize,
        b_height: usize,
    },
    #[error("histogram bins must be in 1..=256, got {0}")]
    BadBins(usize),
    #[error("hue {0} is outside 0..=179")]
    BadHue(u8),
    #[error("mask bounds: vmin {vmin} is greater than vmax {vmax}")]
    BadMask { vmin: u8, vmax: u8 },
    #[error("ROI {roi:?} is empty or not inside the {width}x{height} image")]
    RoiOutside {
        roi: Rect,
        width: usize,
        height: usize,
    },
    #[error("window {0:?} has a non-positive width or height")]
    EmptyWindow(Rect),
    #[error("the hue model back-projects every colour to 0, so it can never be tracked")]
    EmptyModel,
    #[error("tracker config: {0}")]
    BadConfig(&'static str),
}
