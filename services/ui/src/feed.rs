//! The bus side that feeds the page: the camera frames (kept as grey images for the
//! spec, sent as JPEG at `view_fps`), the head's joints, the servo's status and the
//! hand's estimate (drawn over the views). One thread with its own node, blocked in
//! the service's `EventLoop`; it ends the web side when the supervisor stops the run.

use crate::config::Config;
use anyhow::{Context, Result};
use bus::{Bus, EventLoop, Flow, FrameSubscriber, Wake};
use geometry::{CameraId, HeadModel};
use messages::{ArmState, FrameHeader, HeadState, Pose3d, PoseStatus, ServoStatus, topics};
use nalgebra::{Point3, Vector3};
use serde::Serialize;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use vision::{GrayImage, RgbView};

/// A view for the pages: camera index, frame number, JPEG bytes.
#[derive(Debug, Clone)]
pub struct View {
    pub camera: u8,
    pub seq: u64,
    pub jpeg: Arc<Vec<u8>>,
}

/// Frames kept per camera to find a complete pair in.
const KEPT_FRAMES: usize = 4;

/// The newest frame of a camera as the spec needs it: its pixels copied out of shared
/// memory (the camera reuses its buffers), turned grey only when a spec is made.
pub struct Kept {
    pub seq: u64,
    pub joints: [f64; 4],
    pub header: FrameHeader,
    pub rgb: Vec<u8>,
}

impl Kept {
    pub fn gray(&self) -> Result<GrayImage> {
        let h = &self.header;
        let v = RgbView::new(
            &self.rgb,
            h.width as usize,
            h.height as usize,
            h.stride as usize,
        )?;
        Ok(GrayImage::luma(&v))
    }
}

/// What the bus side knows now, shared with the command thread and the pages.
#[derive(Default)]
pub struct Latest {
    /// Each camera's newest frames (the two views of a pair arrive one after the other
    /// and a busy feed skips frames, so the newest complete pair may be a few back).
    pub frames: [Vec<Kept>; 2],
    pub head: Option<HeadState>,
    pub status: Option<ServoStatus>,
    pub hand: Option<Pose3d>,
    pub arm: Option<ArmState>,
}

/// The run's state as the page shows it (sent as JSON, `type = "state"`).
#[derive(Debug, Clone, Serialize, Default)]
pub struct State {
    #[serde(rename = "type")]
    pub kind: &'static str,
    pub joints_deg: Option<[f64; 4]>,
    pub head_moving: bool,
    pub phase: Option<String>,
    pub outcome: Option<String>,
    pub spec_seq: u64,
    pub position_error_mm: Option<f64>,
    pub theta_deg: Option<f64>,
    /// The hand's estimated axis ends in each image (px), when the hand is seen.
    pub hand_px: Option<[[[f64; 2]; 2]; 2]>,
    /// Age of the newest frame pair when it was sent (ms), and views sent per second.
    pub frame_age_ms: Option<f64>,
    pub views_per_s: f64,
    /// The arm's joints are moving (its report), and its gripper's width.
    pub arm_moving: bool,
    pub gripper_width_mm: Option<f64>,
    /// What runs, from the bus's registry (`graph.rs`), every 2 s.
    pub graph: crate::graph::Graph,
}

pub struct Feed {
    pub latest: Arc<Mutex<Latest>>,
    pub views: tokio::sync::broadcast::Sender<View>,
    pub state: tokio::sync::watch::Sender<State>,
}

fn jpeg(h: &FrameHeader, px: &[u8], quality: u8) -> Result<Vec<u8>> {
    let (w, ht) = (h.width as usize, h.height as usize);
    // The header's sizes against the pixels: an error, not a slice out of range.
    RgbView::new(px, w, ht, h.stride as usize)?;
    let row = w * 3;
    // The encoder takes packed rows.
    let packed: std::borrow::Cow<[u8]> = if h.stride as usize == row {
        std::borrow::Cow::Borrowed(&px[..row * ht])
    } else {
        std::borrow::Cow::Owned(
            (0..ht)
                .flat_map(|y| &px[y * h.stride as usize..][..row])
                .copied()
                .collect(),
        )
    };
    let mut out = Vec::with_capacity(64 * 1024);
    jpeg_encoder::Encoder::new(&mut out, quality)
        .encode(&packed, w as u16, ht as u16, jpeg_encoder::ColorType::Rgb)
        .context("JPEG encoding")?;
    Ok(out)
}

fn hand_px(head: &HeadModel, joints: &[f64; 4], hand: &Pose3d) -> Option<[[[f64; 2]; 2]; 2]> {
    if hand.status != PoseStatus::Valid.code() {
        return None;
    }
    let c = Point3::from(hand.position);
    let a = Vector3::from(hand.axis) * 0.07;
    let mut out = [[[0.0; 2]; 2]; 2];
    for (k, cam) in [CameraId::Left, CameraId::Right].into_iter().enumerate() {
        let v = head.view(cam, joints).ok()?;
        for (e, p) in [c - a, c + a].iter().enumerate() {
            let q = v.project(p)?;
            out[k][e] = [q.x, q.y];
        }
    }
    Some(out)
}

/// The cost of the views, for the log at the end: how the encoding was chosen and what
/// it costs (docs/benchmarks.md "Browser UI").
#[derive(Default)]
struct Cost {
    encode_us: Vec<u32>,
    bytes: u64,
}

impl Cost {
    fn report(&mut self) {
        if self.encode_us.is_empty() {
            return;
        }
        self.encode_us.sort_unstable();
        let n = self.encode_us.len();
        let p = |q: f64| f64::from(self.encode_us[((n - 1) as f64 * q) as usize]) / 1e3;
        tracing::info!(
            views = n,
            p50_ms = format!("{:.2}", p(0.5)),
            p99_ms = format!("{:.2}", p(0.99)),
            mean_kb = format!("{:.1}", self.bytes as f64 / n as f64 / 1024.0),
            "views encoded (JPEG)"
        );
    }
}

/// Once, on the first frame: PNG (lossless, the image crate) against JPEG on the same
/// frame, so the log says what the choice of JPEG saves.
fn compare_png(h: &FrameHeader, px: &[u8], quality: u8) {
    let t = Instant::now();
    let j = jpeg(h, px, quality).map(|b| b.len()).unwrap_or(0);
    let jt = t.elapsed();
    let t = Instant::now();
    let mut png = Vec::new();
    let ok = image::codecs::png::PngEncoder::new(&mut png);
    let row = h.width as usize * 3;
    let packed: Vec<u8> = (0..h.height as usize)
        .flat_map(|y| &px[y * h.stride as usize..][..row])
        .copied()
        .collect();
    let r = image::ImageEncoder::write_image(
        ok,
        &packed,
        h.width,
        h.height,
        image::ExtendedColorType::Rgb8,
    );
    let pt = t.elapsed();
    if r.is_ok() {
        tracing::info!(
            jpeg_kb = j / 1024,
            jpeg_ms = format!("{:.2}", jt.as_secs_f64() * 1e3),
            png_kb = png.len() / 1024,
            png_ms = format!("{:.2}", pt.as_secs_f64() * 1e3),
            "view encoding: JPEG q{quality} against PNG on the first frame"
        );
    }
}

/// Keeps a copy of frame `s` among a camera's newest (the camera reuses its buffers).
fn keep(kept: &mut Vec<Kept>, s: &bus::FrameSample) -> Result<()> {
    let h = *s.user_header();
    // Checked once here, so the copy kept is a valid image.
    RgbView::new(
        s.payload(),
        h.width as usize,
        h.height as usize,
        h.stride as usize,
    )?;
    let j = h.joints();
    let joints = [0, 1, 2, 3].map(|k| j.get(k).copied().unwrap_or(0.0));
    // The oldest one's buffer is reused for the newest.
    let mut rgb = if kept.len() >= KEPT_FRAMES {
        kept.remove(0).rgb
    } else {
        Vec::new()
    };
    rgb.clear();
    rgb.extend_from_slice(s.payload());
    kept.push(Kept {
        seq: h.seq,
        joints,
        header: h,
        rgb,
    });
    Ok(())
}

/// Runs until the supervisor's stop (or SIGINT/SIGTERM).
pub fn run(bus: &Bus, cfg: &Config, head: &HeadModel, feed: &Feed) -> Result<()> {
    let frames: [FrameSubscriber; 2] = [
        bus.frame_subscriber(topics::CAMERA_LEFT)?,
        bus.frame_subscriber(topics::CAMERA_RIGHT)?,
    ];
    let head_sub = bus.subscriber::<HeadState>(topics::HEAD_STATE)?;
    let status_sub = bus.subscriber::<ServoStatus>(topics::SERVO_STATUS)?;
    let hand_sub = bus.subscriber::<Pose3d>(topics::POSE_HAND)?;
    // Read on the tick, not waited on: the arm reports at 200 Hz.
    let arm_sub = bus.subscriber::<ArmState>(topics::ARM_STATE)?;
    let mut watch = crate::graph::Watch::default();
    let mut graph = crate::graph::Graph::default();
    let mut graph_at: Option<Instant> = None;
    let control = bus.control()?;
    let period = Duration::from_secs_f64(1.0 / cfg.view_fps);
    let mut next_view: [Option<Instant>; 2] = [None, None];
    let mut sent = 0u64;
    let mut rate_from = Instant::now();
    let mut views_per_s = 0.0;
    let mut cost = Cost::default();
    EventLoop::new()
        .control(&control)
        .input(frames[0].listener(), None)
        .input(frames[1].listener(), None)
        .input(head_sub.listener(), None)
        .input(status_sub.listener(), None)
        .input(hand_sub.listener(), None)
        .tick(Duration::from_millis(100))
        .run(|w| -> Result<Flow> {
            let mut l = feed
                .latest
                .lock()
                .map_err(|_| anyhow::anyhow!("a UI thread panicked"))?;
            match w {
                Wake::Input(0..=1) => {
                    // Both cameras at once: read one at a time around an encode, the
                    // right view was always a frame ahead of the left (measured: no
                    // pair matched for a spec under load).
                    let mut samples = [frames[0].latest()?, frames[1].latest()?];
                    for (i, s) in samples.iter_mut().enumerate() {
                        if let Some((f, _)) = s
                            && let Err(e) = keep(&mut l.frames[i], f)
                        {
                            // A bad frame is skipped (kept and viewed neither), not the
                            // end of the views.
                            tracing::warn!(error = %e, "frame skipped");
                            *s = None;
                        }
                    }
                    drop(l);
                    // No page open: no views to encode (the frames are kept for a spec).
                    if feed.views.receiver_count() == 0 {
                        return Ok(Flow::Continue);
                    }
                    for (i, s) in samples.iter().enumerate() {
                        let Some((s, _)) = s else { continue };
                        let now = Instant::now();
                        // Due on a fixed schedule, not a period after the last view:
                        // frames come on the camera's clock, and "a period since the
                        // last" made 15 of 30 per second into 10-13.
                        if next_view[i].is_some_and(|t| now < t) {
                            continue;
                        }
                        // After a stall, no burst: the schedule starts again from now.
                        next_view[i] = Some(match next_view[i] {
                            Some(t) if t + period * 2 > now => t + period,
                            _ => now + period,
                        });
                        let h = *s.user_header();
                        if cost.encode_us.is_empty() {
                            compare_png(&h, s.payload(), cfg.jpeg_quality);
                        }
                        let t0 = Instant::now();
                        let bytes = match jpeg(&h, s.payload(), cfg.jpeg_quality) {
                            Ok(b) => b,
                            Err(e) => {
                                tracing::warn!(error = %e, "view skipped");
                                continue;
                            }
                        };
                        // An hour of views at most (the figures are for the log).
                        if cost.encode_us.len() < 120_000 {
                            cost.encode_us
                                .push(u32::try_from(t0.elapsed().as_micros()).unwrap_or(u32::MAX));
                            cost.bytes += bytes.len() as u64;
                        }
                        // No page listening is not an error.
                        let _ = feed.views.send(View {
                            camera: i as u8,
                            seq: h.seq,
                            jpeg: Arc::new(bytes),
                        });
                        sent += 1;
                    }
                }
                Wake::Input(2) => l.head = head_sub.latest()?.or(l.head),
                Wake::Input(3) => l.status = status_sub.latest()?.or(l.status),
                Wake::Input(_) => l.hand = hand_sub.latest()?.or(l.hand),
                Wake::Tick | Wake::Missed(_) => {
                    l.arm = arm_sub.latest()?.or(l.arm);
                    let dt = rate_from.elapsed().as_secs_f64();
                    if dt >= 1.0 {
                        views_per_s = sent as f64 / dt;
                        sent = 0;
                        rate_from = Instant::now();
                    }
                    let mut s = state(&l, head, views_per_s);
                    // The registry is read without the lock the command thread waits on.
                    drop(l);
                    if graph_at.is_none_or(|t| t.elapsed() >= Duration::from_secs(2)) {
                        graph_at = Some(Instant::now());
                        match watch.look(bus) {
                            Ok(g) => graph = g,
                            Err(e) => tracing::debug!(error = %e, "cannot read the bus's registry"),
                        }
                    }
                    s.graph = graph.clone();
                    feed.state.send_replace(s);
                }
            }
            Ok(Flow::Continue)
        })?;
    cost.report();
    Ok(())
}

fn state(l: &Latest, head: &HeadModel, views_per_s: f64) -> State {
    let joints = l
        .head
        .map(|h| [h.joints[0], h.joints[1], h.joints[2], h.joints[3]]);
    let s = l.status;
    let finite = |v: f64| v.is_finite().then_some(v);
    State {
        kind: "state",
        joints_deg: joints.map(|j| j.map(f64::to_degrees)),
        head_moving: l.head.is_some_and(|h| h.moving != 0),
        phase: s
            .and_then(|s| messages::ServoPhase::from_code(s.phase).ok())
            .map(|p| format!("{p:?}")),
        outcome: s
            .and_then(|s| messages::ServoOutcome::from_code(s.outcome).ok())
            .map(|o| format!("{o:?}")),
        spec_seq: s.map_or(0, |s| s.spec_seq),
        position_error_mm: s.and_then(|s| finite(s.position_error_m * 1e3)),
        theta_deg: s.and_then(|s| finite(s.theta_deg)),
        hand_px: match (joints, &l.hand) {
            (Some(j), Some(h)) => hand_px(head, &j, h),
            _ => None,
        },
        frame_age_ms: l
            .head
            .as_ref()
            .map(|h| (bus::monotonic_ns().saturating_sub(h.time_ns)) as f64 * 1e-6),
        views_per_s,
        arm_moving: l
            .arm
            .is_some_and(|a| a.joint_velocities.iter().any(|v| v.abs() > 1e-4)),
        gripper_width_mm: l.arm.map(|a| a.gripper_width * 1e3),
        graph: crate::graph::Graph::default(),
    }
}
