//! `grasp track`: CamShift over a PNG sequence with the per-frame semantics of OpenCV's
//! camshift sample, so its output compares with `cv2` frame by frame
//! (scripts/camshift_conformance.py), or, with `--bench`, timings of the fast path and of
//! full-frame acquisition measured in-process (scripts/camshift_bench.py).
//!
//! Per frame the histogram from the first frame's ROI is back-projected and CamShift runs
//! from the previous window, exactly as the sample does; by default through the
//! `vision` fast path (back-projection evaluated only inside the windows CamShift reads,
//! bit-identical to the full-frame pipeline), with `--reference` through
//! `vision::opencv_step` (three full-frame passes).
//!
//! Output: one JSON object per frame: `frame` (file name), `window` [x,y,w,h] (the window
//! CamShift returns, which the next frame starts from), `lost`, and `center` [x,y],
//! `size` [w,h] (w = minor, h = major axis), `angle` (degrees, [0,180)), `p1`, `p2`
//! (major-axis endpoints). `lost` is true exactly when CamShift returns its all-zero box
//! (no mass in the window grown by 10 px); the ellipse fields are then `null` rather than
//! zeros, and `window` is the grown window OpenCV keeps. Floats are the f32 values OpenCV
//! would hold, printed as f64 so they compare exactly.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use serde_json::{Value, json};
use vision::{
    FastBackProjection, FusedKernel, HueModel, MaskParams, Rect, RgbView, RotatedRect, Simd,
    TermCriteria, Tracker, TrackerConfig, cam_shift, opencv_step,
};

#[derive(clap::Args, Debug)]
pub struct TrackArgs {
    /// Directory of PNG frames, tracked in file-name order.
    #[arg(long, required_unless_present = "list_simd")]
    pub frames: Option<PathBuf>,
    /// Initial window and histogram ROI on the first frame, X,Y,W,H in pixels.
    #[arg(long, value_parser = parse_roi, required_unless_present = "list_simd")]
    pub roi: Option<Rect>,
    /// Hue histogram bins over [0, 180).
    #[arg(long, default_value_t = 16)]
    pub bins: usize,
    /// Mask: least saturation.
    #[arg(long, default_value_t = 60)]
    pub smin: u8,
    /// Mask: least value.
    #[arg(long, default_value_t = 32)]
    pub vmin: u8,
    /// Mask: largest value.
    #[arg(long, default_value_t = 255)]
    pub vmax: u8,
    /// meanShift's maximum iterations (TermCriteria COUNT).
    #[arg(long, default_value_t = 10)]
    pub iterations: u32,
    /// meanShift's epsilon (TermCriteria EPS), pixels.
    #[arg(long, default_value_t = 1.0)]
    pub epsilon: f64,
    /// Print timings (JSON) instead of per-frame results.
    #[arg(long)]
    pub bench: bool,
    /// Passes over the sequence per timed quantity with --bench.
    #[arg(long, default_value_t = 20)]
    pub bench_reps: u32,
    /// Use the three-pass full-frame reference path instead of the fast path.
    #[arg(long)]
    pub reference: bool,
    /// Row kernel of the fast path (default: the widest this CPU runs). A path the CPU
    /// lacks is an error.
    #[arg(long, value_enum)]
    pub simd: Option<SimdPath>,
    /// Print the row kernels this CPU runs and its SIMD features (JSON), and exit.
    #[arg(long)]
    pub list_simd: bool,
}

/// `vision::Simd` as a command-line value.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum SimdPath {
    Scalar,
    #[value(name = "sse4.1")]
    Sse41,
    Avx2,
}

impl SimdPath {
    fn simd(self) -> Simd {
        match self {
            SimdPath::Scalar => Simd::Scalar,
            SimdPath::Sse41 => Simd::Sse41,
            SimdPath::Avx2 => Simd::Avx2,
        }
    }
}

/// The path `--simd` asks for, checked against the CPU.
fn chosen_simd(args: &TrackArgs) -> Result<Simd> {
    let available = Simd::available();
    let best = *available.last().unwrap_or(&Simd::Scalar);
    let Some(path) = args.simd else {
        return Ok(best);
    };
    let want = path.simd();
    if !available.contains(&want) {
        let names: Vec<&str> = available.iter().map(|s| s.name()).collect();
        bail!(
            "--simd {}: this CPU cannot run it (available: {})",
            want.name(),
            names.join(", ")
        );
    }
    Ok(want)
}

fn cpu_json() -> Value {
    #[cfg(target_arch = "x86_64")]
    let features = json!({
        "sse4.1": std::arch::is_x86_feature_detected!("sse4.1"),
        "ssse3": std::arch::is_x86_feature_detected!("ssse3"),
        "avx2": std::arch::is_x86_feature_detected!("avx2"),
        "avx512f": std::arch::is_x86_feature_detected!("avx512f"),
        "avx512bw": std::arch::is_x86_feature_detected!("avx512bw"),
    });
    #[cfg(not(target_arch = "x86_64"))]
    let features = json!({});
    let paths: Vec<&str> = Simd::available().iter().map(|s| s.name()).collect();
    json!({"paths": paths, "features": features})
}

fn parse_roi(s: &str) -> Result<Rect, String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != 4 {
        return Err(format!("expected X,Y,W,H (four integers), got {s:?}"));
    }
    let mut v = [0i32; 4];
    for (slot, p) in v.iter_mut().zip(&parts) {
        *slot = p
            .parse()
            .map_err(|e| format!("{p:?} in {s:?} is not an integer: {e}"))?;
    }
    let [x, y, w, h] = v;
    if x < 0 || y < 0 || w <= 0 || h <= 0 {
        return Err(format!("X,Y must be >= 0 and W,H > 0, got {s:?}"));
    }
    Ok(Rect::new(x, y, w, h))
}

/// A decoded frame, tightly packed RGB8.
struct Frame {
    name: String,
    width: usize,
    height: usize,
    rgb: Vec<u8>,
}

impl Frame {
    fn view(&self) -> Result<RgbView<'_>> {
        RgbView::packed(&self.rgb, self.width, self.height)
            .with_context(|| format!("frame {}", self.name))
    }
}

fn list_pngs(dir: &Path) -> Result<Vec<PathBuf>> {
    let entries = std::fs::read_dir(dir)
        .with_context(|| format!("--frames {}: cannot read directory", dir.display()))?;
    let mut files = Vec::new();
    for e in entries {
        let e = e.with_context(|| format!("--frames {}: listing failed", dir.display()))?;
        let path = e.path();
        let is_png = path
            .extension()
            .and_then(|x| x.to_str())
            .is_some_and(|x| x.eq_ignore_ascii_case("png"));
        if is_png && path.is_file() {
            files.push(path);
        }
    }
    if files.is_empty() {
        bail!("--frames {}: no .png files in the directory", dir.display());
    }
    files.sort_by(|a, b| a.file_name().cmp(&b.file_name()));
    Ok(files)
}

fn load(path: &Path) -> Result<Frame> {
    let img = image::open(path)
        .with_context(|| format!("cannot read PNG {}", path.display()))?
        .into_rgb8();
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    Ok(Frame {
        name,
        width: img.width() as usize,
        height: img.height() as usize,
        rgb: img.into_raw(),
    })
}

fn check_same_size(first: &Frame, f: &Frame) -> Result<()> {
    if (f.width, f.height) != (first.width, first.height) {
        bail!(
            "frame {} is {}x{} but {} is {}x{}: all frames must have one size",
            f.name,
            f.width,
            f.height,
            first.name,
            first.width,
            first.height
        );
    }
    Ok(())
}

struct Setup {
    model: HueModel,
    criteria: TermCriteria,
    roi: Rect,
}

fn setup(args: &TrackArgs, first: &Frame) -> Result<Setup> {
    if args.bins == 0 || args.bins > 256 {
        bail!("--bins {}: must be in 1..=256", args.bins);
    }
    if args.vmin > args.vmax {
        bail!("--vmin {} is greater than --vmax {}", args.vmin, args.vmax);
    }
    if !args.epsilon.is_finite() {
        bail!("--epsilon {}: must be finite", args.epsilon);
    }
    let r = args.roi.context("--roi is required")?;
    if i64::from(r.x) + i64::from(r.width) > first.width as i64
        || i64::from(r.y) + i64::from(r.height) > first.height as i64
    {
        bail!(
            "--roi {},{},{},{} is not inside the first frame {} ({}x{})",
            r.x,
            r.y,
            r.width,
            r.height,
            first.name,
            first.width,
            first.height
        );
    }
    let mask = MaskParams::new(args.smin, args.vmin, args.vmax)?;
    let model = HueModel::from_rgb_roi(first.view()?, r, args.bins, mask)
        .with_context(|| format!("histogram from --roi on {}", first.name))?;
    Ok(Setup {
        model,
        criteria: TermCriteria::new(args.iterations, args.epsilon),
        roi: r,
    })
}

/// One frame with the sample's semantics; returns (window, box).
struct Stepper {
    kernel: FusedKernel,
    scratch: FastBackProjection,
    reference: bool,
}

impl Stepper {
    fn new(model: &HueModel, simd: Simd, reference: bool) -> Self {
        Self {
            kernel: FusedKernel::new(model).with_simd(simd),
            scratch: FastBackProjection::new(),
            reference,
        }
    }

    fn step(
        &mut self,
        model: &HueModel,
        frame: RgbView<'_>,
        window: Rect,
        criteria: TermCriteria,
    ) -> Result<(Rect, RotatedRect)> {
        if self.reference {
            return Ok(opencv_step(frame, model, window, criteria)?);
        }
        let mut src = self.scratch.source(frame, &self.kernel);
        let cs = cam_shift(&mut src, window, criteria)?;
        Ok((cs.window, cs.rect))
    }
}

fn xy(x: f64, y: f64) -> Value {
    json!([x, y])
}

fn frame_json(name: &str, window: Rect, rect: &RotatedRect) -> Value {
    let win = json!([window.x, window.y, window.width, window.height]);
    if rect.is_empty() {
        return json!({
            "frame": name, "window": win, "lost": true,
            "center": null, "size": null, "angle": null, "p1": null, "p2": null,
        });
    }
    let (p1, p2) = rect.major_axis();
    json!({
        "frame": name,
        "window": win,
        "lost": false,
        "center": xy(f64::from(rect.center.x), f64::from(rect.center.y)),
        "size": xy(f64::from(rect.size.width), f64::from(rect.size.height)),
        "angle": f64::from(rect.angle_deg),
        "p1": xy(p1.x, p1.y),
        "p2": xy(p2.x, p2.y),
    })
}

pub fn run(args: &TrackArgs) -> Result<()> {
    if args.list_simd {
        println!("{}", cpu_json());
        return Ok(());
    }
    let simd = chosen_simd(args)?;
    let frames = args.frames.as_ref().context("--frames is required")?;
    let files = list_pngs(frames)?;
    let first = load(&files[0])?;
    let s = setup(args, &first)?;
    if args.bench {
        return bench(args, &s, simd, first, &files[1..]);
    }
    let mut stepper = Stepper::new(&s.model, simd, args.reference);
    let mut window = s.roi;
    let mut out = std::io::stdout().lock();
    let mut emit = |f: &Frame, window: &mut Rect| -> Result<()> {
        let (w, rect) = stepper.step(&s.model, f.view()?, *window, s.criteria)?;
        *window = w;
        use std::io::Write;
        writeln!(out, "{}", frame_json(&f.name, w, &rect)).context("writing stdout")?;
        Ok(())
    };
    emit(&first, &mut window)?;
    for path in &files[1..] {
        let f = load(path)?;
        check_same_size(&first, &f)?;
        emit(&f, &mut window)?;
    }
    Ok(())
}

/// XOR of the frame's bytes as u64 words: a plain read the compiler vectorises, no
/// arithmetic to wait on.
fn byte_sum(bytes: &[u8]) -> u64 {
    let words = bytes.chunks_exact(8);
    let tail = words
        .remainder()
        .iter()
        .fold(0u64, |a, &b| a ^ u64::from(b));
    words.fold(tail, |a, w| {
        a ^ u64::from_le_bytes([w[0], w[1], w[2], w[3], w[4], w[5], w[6], w[7]])
    })
}

/// Median and minimum of per-pass times divided by frames, in microseconds.
fn per_frame_us(mut passes: Vec<f64>, frames: usize) -> (f64, f64) {
    passes.sort_by(f64::total_cmp);
    let med = passes[passes.len() / 2] / frames as f64 * 1e6;
    let min = passes[0] / frames as f64 * 1e6;
    (med, min)
}

fn bench(args: &TrackArgs, s: &Setup, simd: Simd, first: Frame, rest: &[PathBuf]) -> Result<()> {
    let mut frames = vec![first];
    for p in rest {
        let f = load(p)?;
        check_same_size(&frames[0], &f)?;
        frames.push(f);
    }
    let reps = args.bench_reps.max(1) as usize;
    let n = frames.len();

    // Tracking with the sample's semantics, one pass over the sequence from the ROI.
    let track_pass = |reference: bool| -> Result<(f64, u64)> {
        let mut st = Stepper::new(&s.model, simd, reference);
        let mut window = s.roi;
        let mut evaluated = 0u64;
        let t = Instant::now();
        for f in &frames {
            let view = f.view()?;
            if reference {
                window = opencv_step(view, &s.model, window, s.criteria)?.0;
            } else {
                let mut src = st.scratch.source(view, &st.kernel);
                window = cam_shift(&mut src, window, s.criteria)?.window;
                evaluated += src.evaluated_pixels();
            }
        }
        Ok((t.elapsed().as_secs_f64(), evaluated))
    };
    let mut fast = Vec::with_capacity(reps);
    let mut evaluated = 0;
    for _ in 0..reps {
        let (t, e) = track_pass(false)?;
        fast.push(t);
        evaluated = e;
    }
    // The three-pass reference is ~100x slower; fewer passes keep the run short.
    let ref_reps = reps.div_ceil(5);
    let mut reference = Vec::with_capacity(ref_reps);
    for _ in 0..ref_reps {
        reference.push(track_pass(true)?.0);
    }

    // Acquisition: a fresh search on every frame (fused full-frame back-projection,
    // densest block, CamShift until the window settles).
    let mut tracker = Tracker::new(s.model.clone(), TrackerConfig::default())?.with_simd(simd);
    let mut acquire = Vec::with_capacity(reps);
    let mut acquired = 0usize;
    for _ in 0..reps {
        acquired = 0;
        let t = Instant::now();
        for f in &frames {
            tracker.reset();
            if matches!(tracker.step(f.view()?), vision::TrackOutcome::Tracked(_)) {
                acquired += 1;
            }
        }
        acquire.push(t.elapsed().as_secs_f64());
    }
    // The fused back-projection pass alone.
    let mut bp = vision::GrayImage::new(1, 1)?;
    let kernel = FusedKernel::new(&s.model).with_simd(simd);
    let mut backproject = Vec::with_capacity(reps);
    for _ in 0..reps {
        let t = Instant::now();
        for f in &frames {
            kernel.back_project(f.view()?, &mut bp);
        }
        backproject.push(t.elapsed().as_secs_f64());
    }
    // The memory floor: one read of each frame (a byte sum the compiler vectorises), the
    // least a full-frame pass can cost.
    let mut read = Vec::with_capacity(reps);
    let mut checksum = 0u64;
    for _ in 0..reps {
        let t = Instant::now();
        for f in &frames {
            checksum = checksum.wrapping_add(byte_sum(&f.rgb));
        }
        read.push(t.elapsed().as_secs_f64());
    }
    std::hint::black_box(checksum);
    // Cache-hot figures: each frame HOT_REPEATS times in a row, median of single calls
    // (the frame just written by the camera is usually still in cache).
    const HOT_REPEATS: usize = 8;
    let mut acquire_hot = Vec::new();
    let mut backproject_hot = Vec::new();
    for f in &frames {
        let view = f.view()?;
        for _ in 0..HOT_REPEATS {
            tracker.reset();
            let t = Instant::now();
            let _ = tracker.step(view);
            acquire_hot.push(t.elapsed().as_secs_f64());
            let t = Instant::now();
            kernel.back_project(view, &mut bp);
            backproject_hot.push(t.elapsed().as_secs_f64());
        }
    }
    // The state machine over the sequence (tracking, losing, re-acquiring).
    let mut tracker_pass = Vec::with_capacity(reps);
    let mut tracked = 0usize;
    for _ in 0..reps {
        let mut tr = Tracker::new(s.model.clone(), TrackerConfig::default())?.with_simd(simd);
        tr.set_window(s.roi)?;
        tracked = 0;
        let t = Instant::now();
        for f in &frames {
            if matches!(tr.step(f.view()?), vision::TrackOutcome::Tracked(_)) {
                tracked += 1;
            }
        }
        tracker_pass.push(t.elapsed().as_secs_f64());
    }

    let (fast_med, fast_min) = per_frame_us(fast, n);
    let (ref_med, ref_min) = per_frame_us(reference, n);
    let (acq_med, acq_min) = per_frame_us(acquire, n);
    let (bp_med, bp_min) = per_frame_us(backproject, n);
    let (read_med, read_min) = per_frame_us(read, n);
    let (tr_med, tr_min) = per_frame_us(tracker_pass, n);
    let (acq_hot_med, acq_hot_min) = per_frame_us(acquire_hot, 1);
    let (bp_hot_med, bp_hot_min) = per_frame_us(backproject_hot, 1);
    let out = json!({
        "frames": n,
        "width": frames[0].width,
        "height": frames[0].height,
        "reps": reps,
        "track_fast_us": {"median": fast_med, "min": fast_min},
        "track_reference_us": {"median": ref_med, "min": ref_min},
        "acquire_us": {"median": acq_med, "min": acq_min},
        "backproject_fused_us": {"median": bp_med, "min": bp_min},
        "frame_read_us": {"median": read_med, "min": read_min},
        "acquire_hot_us": {"median": acq_hot_med, "min": acq_hot_min},
        "backproject_fused_hot_us": {"median": bp_hot_med, "min": bp_hot_min},
        "tracker_state_machine_us": {"median": tr_med, "min": tr_min},
        "evaluated_pixels_per_frame": evaluated as f64 / n as f64,
        "acquired_frames": acquired,
        "tracker_tracked_frames": tracked,
        "simd": kernel.simd().name(),
        "cpu": cpu_json(),
    });
    println!("{out}");
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn roi_parsing() {
        assert_eq!(parse_roi("1, 2,3,4"), Ok(Rect::new(1, 2, 3, 4)));
        assert!(parse_roi("1,2,3").is_err());
        assert!(parse_roi("1,2,0,4").is_err());
        assert!(parse_roi("-1,2,3,4").is_err());
        assert!(parse_roi("a,2,3,4").unwrap_err().contains("\"a\""));
    }
}
