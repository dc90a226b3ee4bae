//! The tracking state machine: fast-path CamShift while tracking, full-frame
//! acquisition while searching, and loss checks so a lost target is never reported as
//! an ellipse.

use crate::camshift::{CamShift, GraySource, Point2, Rect, RotatedRect, TermCriteria, cam_shift};
use crate::error::VisionError;
use crate::fast::{FastBackProjection, FusedKernel};
use crate::image::{GrayImage, RgbView};
use crate::model::HueModel;

/// Side of the blocks acquisition sums mass over to pick its starting window.
const ACQUIRE_BLOCK: usize = 16;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackerConfig {
    pub criteria: TermCriteria,
    /// Least mass behind the box, in full-probability pixels (m00 / 255) of the grown
    /// window.
    pub min_mass: f64,
    /// Least mean probability over the grown window, m00 / (255 * area), in 0..=1: a
    /// window spread over scattered background hits falls below it.
    pub min_fill: f64,
    /// Smallest minor axis (box width) in pixels: below it the box has collapsed.
    pub min_axis: f32,
    /// Largest window area as a fraction of the image: above it the window has run away
    /// over the background (or the target fills the view, where tracking is meaningless).
    pub max_window_fraction: f64,
    /// Most CamShift calls on one acquisition frame while its window settles (the
    /// starting window already bounds the region, so a few suffice).
    pub acquire_iterations: u32,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            criteria: TermCriteria::OPENCV_SAMPLE,
            min_mass: 20.0,
            min_fill: 0.05,
            min_axis: 2.0,
            max_window_fraction: 0.7,
            acquire_iterations: 2,
        }
    }
}

impl TrackerConfig {
    fn validate(&self) -> Result<(), VisionError> {
        if !(self.min_mass >= 0.0 && self.min_mass.is_finite()) {
            return Err(VisionError::BadConfig("min_mass must be finite and >= 0"));
        }
        if !(0.0..=1.0).contains(&self.min_fill) {
            return Err(VisionError::BadConfig("min_fill must be in 0..=1"));
        }
        if !(self.min_axis >= 0.0 && self.min_axis.is_finite()) {
            return Err(VisionError::BadConfig("min_axis must be finite and >= 0"));
        }
        if !(self.max_window_fraction > 0.0 && self.max_window_fraction <= 1.0) {
            return Err(VisionError::BadConfig(
                "max_window_fraction must be in (0, 1]",
            ));
        }
        if self.acquire_iterations == 0 {
            return Err(VisionError::BadConfig("acquire_iterations must be >= 1"));
        }
        Ok(())
    }
}

/// Why a frame produced no ellipse.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LostReason {
    /// The grown window held no mass at all (CamShift's all-zero box).
    NoMass,
    /// Some mass, less than `min_mass`.
    TooLittleMass { mass: f64 },
    /// Mean probability over the window below `min_fill`.
    TooSparse { fill: f64 },
    /// Minor axis below `min_axis`.
    Collapsed { minor_axis: f32 },
    /// Window area above `max_window_fraction` of the image.
    Runaway { fraction: f64 },
}

/// One tracked frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Track {
    pub rect: RotatedRect,
    /// The window CamShift will start from on the next frame.
    pub window: Rect,
    /// Major-axis endpoints (p1, p2), see [`RotatedRect::major_axis`].
    pub major: (Point2, Point2),
    /// Minor-axis endpoints, see [`RotatedRect::minor_axis`].
    pub minor: (Point2, Point2),
    /// m00 / 255 of the grown window.
    pub mass: f64,
    /// Mean probability over the grown window, 0..=1.
    pub fill: f64,
    /// True when this frame was a full-frame acquisition rather than a tracking step.
    pub acquired: bool,
    /// Sub-pixel centroid of the back-projection in the grown window. OpenCV's box
    /// centre is the centre of an integer window (quantised to 0.5 px); stereo needs the
    /// unquantised first moment, which is the image of the blob's centre of mass.
    pub centroid: Point2,
    /// Major-axis endpoints about [`Track::centroid`], direction from the central
    /// moments in f64, half-length as OpenCV's box (2 sigma).
    pub major_at_centroid: (Point2, Point2),
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TrackOutcome {
    Tracked(Track),
    Lost(LostReason),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum State {
    Searching,
    Tracking(Rect),
}

/// A CAMSHIFT tracker for one target in one camera.
#[derive(Debug, Clone)]
pub struct Tracker {
    model: HueModel,
    kernel: FusedKernel,
    config: TrackerConfig,
    state: State,
    size: (usize, usize),
    scratch: FastBackProjection,
    full: GrayImage,
}

impl Tracker {
    /// Rejects a model that back-projects everything to 0 and an invalid config.
    pub fn new(model: HueModel, config: TrackerConfig) -> Result<Self, VisionError> {
        if model.is_empty() {
            return Err(VisionError::EmptyModel);
        }
        config.validate()?;
        Ok(Self {
            kernel: FusedKernel::new(&model),
            model,
            config,
            state: State::Searching,
            size: (0, 0),
            scratch: FastBackProjection::new(),
            full: GrayImage::new(1, 1)?,
        })
    }

    /// The same tracker with its row kernel restricted to `simd` (see
    /// [`FusedKernel::with_simd`]), for comparing the paths.
    pub fn with_simd(mut self, simd: crate::fast::Simd) -> Self {
        self.kernel = self.kernel.with_simd(simd);
        self
    }

    pub fn model(&self) -> &HueModel {
        &self.model
    }
    pub fn config(&self) -> &TrackerConfig {
        &self.config
    }
    pub fn is_tracking(&self) -> bool {
        matches!(self.state, State::Tracking(_))
    }
    /// The window the next frame starts from, while tracking.
    pub fn window(&self) -> Option<Rect> {
        match self.state {
            State::Tracking(w) => Some(w),
            State::Searching => None,
        }
    }

    /// Forget the target: the next frame does a full-frame acquisition.
    pub fn reset(&mut self) {
        self.state = State::Searching;
    }

    /// Start tracking from a known window (e.g. a user's selection) on the next frame.
    pub fn set_window(&mut self, window: Rect) -> Result<(), VisionError> {
        if window.is_empty() {
            return Err(VisionError::EmptyWindow(window));
        }
        self.state = State::Tracking(window);
        Ok(())
    }

    /// Processes one frame.
    pub fn step(&mut self, frame: RgbView<'_>) -> TrackOutcome {
        let size = (frame.width(), frame.height());
        if size != self.size {
            // A window from another frame size means nothing here.
            self.size = size;
            if let State::Tracking(w) = self.state {
                let inside = w.intersect(&Rect::new(0, 0, size.0 as i32, size.1 as i32));
                if inside.is_empty() {
                    self.state = State::Searching;
                }
            }
        }
        let outcome = match self.state {
            State::Tracking(window) => {
                let mut src = self.scratch.source(frame, &self.kernel);
                match cam_shift(&mut src, window, self.config.criteria) {
                    Ok(cs) => self.judge(&cs, size, false),
                    // set_window rejects empty windows and CamShift never produces one.
                    Err(_) => self.acquire(frame),
                }
            }
            State::Searching => self.acquire(frame),
        };
        self.state = match outcome {
            TrackOutcome::Tracked(t) => State::Tracking(t.window),
            TrackOutcome::Lost(_) => State::Searching,
        };
        outcome
    }

    /// Full-frame acquisition: one fused back-projection pass, the bounding window of
    /// the strongest connected region (see [`strongest_region`]) as the starting window,
    /// then CamShift on this frame until the window stops changing.
    fn acquire(&mut self, frame: RgbView<'_>) -> TrackOutcome {
        let size = (frame.width(), frame.height());
        self.kernel.back_project(frame, &mut self.full);
        let Some(start) = strongest_region(&self.full) else {
            return TrackOutcome::Lost(LostReason::NoMass);
        };
        let mut window = start;
        let mut last = None;
        for _ in 0..self.config.acquire_iterations {
            let mut src = GraySource::new(self.full.view(), self.kernel.simd());
            let Ok(cs) = cam_shift(&mut src, window, self.config.criteria) else {
                break;
            };
            let settled = cs.window == window;
            window = cs.window;
            let empty = cs.is_empty();
            last = Some(cs);
            if settled || empty {
                break;
            }
        }
        match last {
            Some(cs) => self.judge(&cs, size, true),
            None => TrackOutcome::Lost(LostReason::NoMass),
        }
    }

    fn judge(&self, cs: &CamShift, size: (usize, usize), acquired: bool) -> TrackOutcome {
        let c = &self.config;
        if cs.is_empty() {
            return TrackOutcome::Lost(LostReason::NoMass);
        }
        let mass = cs.moments.m00 as f64 / 255.0;
        if mass < c.min_mass {
            return TrackOutcome::Lost(LostReason::TooLittleMass { mass });
        }
        let fill = mass / cs.grown.area() as f64;
        if fill < c.min_fill {
            return TrackOutcome::Lost(LostReason::TooSparse { fill });
        }
        if cs.rect.size.width < c.min_axis {
            return TrackOutcome::Lost(LostReason::Collapsed {
                minor_axis: cs.rect.size.width,
            });
        }
        let fraction = cs.window.area() as f64 / (size.0 * size.1) as f64;
        if fraction > c.max_window_fraction {
            return TrackOutcome::Lost(LostReason::Runaway { fraction });
        }
        let (centroid, major_at_centroid) = centroid_axis(cs);
        TrackOutcome::Tracked(Track {
            rect: cs.rect,
            window: cs.window,
            major: cs.rect.major_axis(),
            minor: cs.rect.minor_axis(),
            mass,
            fill,
            acquired,
            centroid,
            major_at_centroid,
        })
    }
}

/// Centroid and major-axis endpoints from the grown window's raw moments (exact integer
/// sums), in f64 and image coordinates.
fn centroid_axis(cs: &CamShift) -> (Point2, (Point2, Point2)) {
    let m = &cs.moments;
    let m00 = m.m00 as f64;
    let (cx, cy) = (m.m10 as f64 / m00, m.m01 as f64 / m00);
    let mu20 = m.m20 as f64 / m00 - cx * cx;
    let mu02 = m.m02 as f64 / m00 - cy * cy;
    let mu11 = m.m11 as f64 / m00 - cx * cy;
    let phi = 0.5 * (2.0 * mu11).atan2(mu20 - mu02);
    let c = Point2 {
        x: cx + f64::from(cs.grown.x),
        y: cy + f64::from(cs.grown.y),
    };
    let half = f64::from(cs.rect.size.height) * 0.5;
    let (dx, dy) = (half * phi.cos(), half * phi.sin());
    (
        c,
        (
            Point2 {
                x: c.x + dx,
                y: c.y + dy,
            },
            Point2 {
                x: c.x - dx,
                y: c.y - dy,
            },
        ),
    )
}

/// Bounding window of the strongest connected region: the block with the most mass,
/// grown over 8-connected blocks holding at least a quarter of its mass. None if the
/// back-projection is all 0.
fn strongest_region(prob: &GrayImage) -> Option<Rect> {
    let (w, h) = (prob.width(), prob.height());
    let (bw, bh) = (w.div_ceil(ACQUIRE_BLOCK), h.div_ceil(ACQUIRE_BLOCK));
    // Column sums over each band of ACQUIRE_BLOCK rows (16 * 255 fits u16, and the
    // column loop vectorises), then per-block sums of those.
    let mut sums = vec![0u32; bw * bh];
    let mut cols = vec![0u16; w];
    for by in 0..bh {
        cols.fill(0);
        for y in by * ACQUIRE_BLOCK..((by + 1) * ACQUIRE_BLOCK).min(h) {
            for (c, &v) in cols.iter_mut().zip(&prob.as_slice()[y * w..(y + 1) * w]) {
                *c += u16::from(v);
            }
        }
        for (bx, chunk) in cols.chunks(ACQUIRE_BLOCK).enumerate() {
            sums[by * bw + bx] = chunk.iter().map(|&c| u32::from(c)).sum();
        }
    }
    // Ties go to the first block in raster order, so the result is deterministic.
    let (best, &mass) = sums
        .iter()
        .enumerate()
        .max_by_key(|&(i, &s)| (s, std::cmp::Reverse(i)))?;
    if mass == 0 {
        return None;
    }
    let threshold = (mass / 4).max(1);
    let (mut x0, mut y0, mut x1, mut y1) = (best % bw, best / bw, best % bw, best / bw);
    let mut seen = vec![false; bw * bh];
    let mut stack = vec![best];
    seen[best] = true;
    while let Some(i) = stack.pop() {
        let (bx, by) = (i % bw, i / bw);
        x0 = x0.min(bx);
        x1 = x1.max(bx);
        y0 = y0.min(by);
        y1 = y1.max(by);
        for ny in by.saturating_sub(1)..=(by + 1).min(bh - 1) {
            for nx in bx.saturating_sub(1)..=(bx + 1).min(bw - 1) {
                let j = ny * bw + nx;
                if !seen[j] && sums[j] >= threshold {
                    seen[j] = true;
                    stack.push(j);
                }
            }
        }
    }
    let px = |b: usize, limit: usize| (b * ACQUIRE_BLOCK).min(limit) as i32;
    let (rx0, ry0) = (px(x0, w), px(y0, h));
    let (rx1, ry1) = (px(x1 + 1, w), px(y1 + 1, h));
    Some(Rect::new(rx0, ry0, rx1 - rx0, ry1 - ry0))
}

#[cfg(test)]
mod tests;
