use hdrhistogram::Histogram;
use messages::{Stage, StageTimes, Stamp};
use serde::{Deserialize, Serialize};

/// A measured interval along the pipeline.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Span {
    /// Exposure (for the simulator: the instant the world was sampled) to the camera's
    /// publish; for the simulator this is the render time of both images.
    CaptureToCamera,
    CameraToTracker,
    TrackerToReconstructor,
    ReconstructorToServo,
    /// Capture to the arm command it caused: the end-to-end figure.
    CaptureToCommand,
    /// Camera publish to the arm command: the pipeline without the sensor.
    CameraToCommand,
    // The three stage-to-stage spans above, each split in two at the moment the later
    // stage began its work on the message: the hand-over (the sender's publish and
    // wake-up, the receiver's scheduling and receive, and any wait behind the stage's
    // other work) and that stage's own work on it. Hand-overs are what running stages
    // as processes changes; work is the same code either way. A pose with one side
    // missing, and a command the servo's watchdog sent, have no input time: they count
    // on the whole spans only.
    /// Camera publish → the (later) tracker holds the frame.
    CameraToTrackerInput,
    /// Tracker holds the frame → its track is stamped (CAMSHIFT).
    TrackerWork,
    /// Tracker publish → the reconstructor starts on the pair it completed.
    TrackerToReconstructorInput,
    /// The reconstructor starts on the pair → its pose is stamped (triangulation, fit).
    ReconstructorWork,
    /// Reconstructor publish → the servo holds the poses it steps on.
    ReconstructorToServoInput,
    /// Servo holds the poses → its command is stamped (the control law).
    ServoWork,
}

/// A point on a message's stamp chain.
#[derive(Debug, Clone, Copy)]
enum Mark {
    Capture,
    Published(Stage),
    Received(Stage),
}

impl Span {
    pub const ALL: [Span; 12] = [
        Span::CaptureToCamera,
        Span::CameraToTracker,
        Span::TrackerToReconstructor,
        Span::ReconstructorToServo,
        Span::CaptureToCommand,
        Span::CameraToCommand,
        Span::CameraToTrackerInput,
        Span::TrackerWork,
        Span::TrackerToReconstructorInput,
        Span::ReconstructorWork,
        Span::ReconstructorToServoInput,
        Span::ServoWork,
    ];
    /// The stage-to-stage and end-to-end spans, without their split (what a plot shows).
    pub const CHAIN: &'static [Span] = Span::ALL.split_at(6).0;
    /// The hand-over and work spans, in pipeline order (for a "where the time goes"
    /// breakdown).
    pub const SPLIT: &'static [Span] = Span::ALL.split_at(6).1;
    pub fn name(self) -> &'static str {
        match self {
            Span::CaptureToCamera => "capture_to_camera_publish",
            Span::CameraToTracker => "camera_to_tracker",
            Span::TrackerToReconstructor => "tracker_to_reconstructor",
            Span::ReconstructorToServo => "reconstructor_to_servo",
            Span::CaptureToCommand => "capture_to_arm_command",
            Span::CameraToCommand => "camera_publish_to_arm_command",
            Span::CameraToTrackerInput => "camera_to_tracker_input",
            Span::TrackerWork => "tracker_work",
            Span::TrackerToReconstructorInput => "tracker_to_reconstructor_input",
            Span::ReconstructorWork => "reconstructor_work",
            Span::ReconstructorToServoInput => "reconstructor_to_servo_input",
            Span::ServoWork => "servo_work",
        }
    }
    /// (from, to) on the stamp chain.
    fn ends(self) -> (Mark, Mark) {
        use Mark::{Capture, Published as P, Received as R};
        match self {
            Span::CaptureToCamera => (Capture, P(Stage::Camera)),
            Span::CameraToTracker => (P(Stage::Camera), P(Stage::Tracker)),
            Span::TrackerToReconstructor => (P(Stage::Tracker), P(Stage::Reconstructor)),
            Span::ReconstructorToServo => (P(Stage::Reconstructor), P(Stage::Servo)),
            Span::CaptureToCommand => (Capture, P(Stage::Servo)),
            Span::CameraToCommand => (P(Stage::Camera), P(Stage::Servo)),
            Span::CameraToTrackerInput => (P(Stage::Camera), R(Stage::Tracker)),
            Span::TrackerWork => (R(Stage::Tracker), P(Stage::Tracker)),
            Span::TrackerToReconstructorInput => (P(Stage::Tracker), R(Stage::Reconstructor)),
            Span::ReconstructorWork => (R(Stage::Reconstructor), P(Stage::Reconstructor)),
            Span::ReconstructorToServoInput => (P(Stage::Reconstructor), R(Stage::Servo)),
            Span::ServoWork => (R(Stage::Servo), P(Stage::Servo)),
        }
    }
}

impl Mark {
    fn at(self, stamp: &Stamp, stages: &StageTimes) -> Option<u64> {
        match self {
            Mark::Capture => Some(stamp.capture_ns),
            Mark::Published(s) => stages.get(s),
            Mark::Received(s) => stages.received(s),
        }
    }
}

/// Percentiles of one span, in milliseconds (a type of the run summary).
pub use messages::summary::SpanStats;

/// What [`LatencyProfile::report`] gives: span name → stats (`None` when nothing was
/// measured on that span), in pipeline order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LatencyReport {
    pub spans: Vec<(String, Option<SpanStats>)>,
    /// Commands seen in all, and the ones counted (each frame's first command).
    pub commands: u64,
    pub frames: u64,
}

impl LatencyReport {
    /// The run summary's form: span name → stats, and the frames counted.
    pub fn summary(&self) -> messages::summary::LatencySummary {
        messages::summary::LatencySummary {
            frames: self.frames,
            spans: self.spans.iter().cloned().collect(),
        }
    }

    pub fn get(&self, span: Span) -> Option<&SpanStats> {
        self.spans
            .iter()
            .find(|(n, _)| n == span.name())
            .and_then(|(_, s)| s.as_ref())
    }

    /// A fixed-width table, one span a row.
    pub fn table(&self) -> String {
        let mut out = format!(
            "{:<32} {:>7} {:>9} {:>9} {:>9} {:>9}\n",
            "span (ms)", "count", "p50", "p90", "p99", "max"
        );
        for (name, s) in &self.spans {
            match s {
                Some(s) => out.push_str(&format!(
                    "{:<32} {:>7} {:>9.3} {:>9.3} {:>9.3} {:>9.3}\n",
                    name, s.count, s.p50_ms, s.p90_ms, s.p99_ms, s.max_ms
                )),
                None => out.push_str(&format!("{name:<32} {:>7}\n", 0)),
            }
        }
        out
    }
}

/// HDR histograms (1 ns .. 100 s, 3 significant digits) of every [`Span`], fed with
/// arm commands.
pub struct LatencyProfile {
    hists: Vec<Histogram<u64>>,
    last_seq: Option<u64>,
    commands: u64,
}

const MAX_NS: u64 = 100_000_000_000;

impl Default for LatencyProfile {
    fn default() -> Self {
        Self::new()
    }
}

impl LatencyProfile {
    pub fn new() -> Self {
        let hists = Span::ALL
            .iter()
            // Bounds are constants that hdrhistogram accepts (low >= 1, high >= 2 low,
            // sigfig <= 5), so this cannot fail.
            .map(|_| Histogram::new_with_bounds(1, MAX_NS, 3).expect("constant bounds"))
            .collect();
        LatencyProfile {
            hists,
            last_seq: None,
            commands: 0,
        }
    }

    /// Records one arm command. The servo also steps on its watchdog and on each of the
    /// two poses of a frame, re-using the newest stamp: only a frame's first command
    /// counts, so the figure is capture → the command that frame caused. Returns
    /// whether it was counted.
    pub fn record_command(&mut self, stamp: Stamp, stages: &StageTimes) -> bool {
        self.commands += 1;
        if stamp.capture_ns == 0 || stages.get(Stage::Servo).is_none() {
            return false;
        }
        if self.last_seq.is_some_and(|l| stamp.seq <= l) {
            return false;
        }
        self.last_seq = Some(stamp.seq);
        for (h, span) in self.hists.iter_mut().zip(Span::ALL) {
            let (from, to) = span.ends();
            if let (Some(a), Some(b)) = (from.at(&stamp, stages), to.at(&stamp, stages)) {
                // A clock read on another core can be a few ns behind: clamp, do not drop.
                let _ = h.record(b.saturating_sub(a).clamp(1, MAX_NS));
            }
        }
        true
    }

    /// Forgets the sequence watermark (the camera restarted and numbers from 0 again).
    pub fn reset_sequence(&mut self) {
        self.last_seq = None;
    }

    pub fn histogram(&self, span: Span) -> &Histogram<u64> {
        let i = Span::ALL.iter().position(|s| *s == span).unwrap_or(0);
        &self.hists[i]
    }

    pub fn report(&self) -> LatencyReport {
        let ms = |v: u64| v as f64 * 1e-6;
        LatencyReport {
            spans: Span::ALL
                .iter()
                .zip(&self.hists)
                .map(|(s, h)| {
                    let stats = (!h.is_empty()).then(|| SpanStats {
                        count: h.len(),
                        p50_ms: ms(h.value_at_quantile(0.5)),
                        p90_ms: ms(h.value_at_quantile(0.9)),
                        p99_ms: ms(h.value_at_quantile(0.99)),
                        max_ms: ms(h.max()),
                        mean_ms: h.mean() * 1e-6,
                    });
                    (s.name().to_string(), stats)
                })
                .collect(),
            commands: self.commands,
            frames: self.histogram(Span::CaptureToCommand).len(),
        }
    }

    /// The distribution of a span as (percentile, ms) points for a plot, from p0 to
    /// the maximum, spaced evenly in log(1 / (1 − q)) as HdrHistogram's plots are.
    pub fn curve(&self, span: Span) -> Vec<(f64, f64)> {
        let h = self.histogram(span);
        if h.is_empty() {
            return Vec::new();
        }
        let mut out = Vec::new();
        // 0, 50, 75, 87.5 … up to 99.999 %: ten points per halving of the tail.
        let mut k = 0.0f64;
        while k <= 17.0 {
            let q = 1.0 - 0.5f64.powf(k);
            out.push((q * 100.0, h.value_at_quantile(q) as f64 * 1e-6));
            k += 0.1;
        }
        out.push((100.0, h.max() as f64 * 1e-6));
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chain(seq: u64, cap: u64, steps: [u64; 4]) -> (Stamp, StageTimes) {
        let mut st = StageTimes::default();
        let mut t = cap;
        for (stage, dt) in [
            Stage::Camera,
            Stage::Tracker,
            Stage::Reconstructor,
            Stage::Servo,
        ]
        .into_iter()
        .zip(steps)
        {
            t += dt;
            st.set(stage, t);
        }
        (
            Stamp {
                seq,
                capture_ns: cap,
            },
            st,
        )
    }

    #[test]
    fn spans_add_up_and_each_frame_counts_once() {
        let mut p = LatencyProfile::new();
        for seq in 0..100u64 {
            let (s, st) = chain(
                seq,
                1_000_000 + seq * 33_000_000,
                [3_000_000, 200_000, 100_000, 50_000],
            );
            assert!(p.record_command(s, &st));
            // The same frame's second command (the other pose, the watchdog) is ignored.
            assert!(!p.record_command(s, &st));
        }
        let r = p.report();
        assert_eq!(r.frames, 100);
        assert_eq!(r.commands, 200);
        let e2e = r.get(Span::CaptureToCommand).unwrap();
        assert!((e2e.p50_ms - 3.35).abs() < 0.01, "{e2e:?}");
        let pipe = r.get(Span::CameraToCommand).unwrap();
        assert!((pipe.p99_ms - 0.35).abs() < 0.001, "{pipe:?}");
        let cam = r.get(Span::CaptureToCamera).unwrap();
        assert!((cam.max_ms - 3.0).abs() < 0.005);
        assert!(r.table().contains("capture_to_arm_command"));
    }

    #[test]
    fn each_hop_splits_into_its_hand_over_and_the_next_stage_s_work() {
        let mut p = LatencyProfile::new();
        // Camera publish at +3 ms; each later stage holds its input 40 µs after the
        // previous publish and works 25 µs.
        let (s, mut st) = chain(1, 1_000, [3_000_000, 65_000, 65_000, 65_000]);
        let cam = st.get(Stage::Camera).unwrap();
        for (k, stage) in [Stage::Tracker, Stage::Reconstructor, Stage::Servo]
            .into_iter()
            .enumerate()
        {
            st.set_received(stage, cam + 65_000 * k as u64 + 40_000);
        }
        assert!(p.record_command(s, &st));
        let r = p.report();
        let p50 = |span| r.get(span).map(|x: &SpanStats| x.p50_ms);
        for (hand_over, work, whole) in [
            (
                Span::CameraToTrackerInput,
                Span::TrackerWork,
                Span::CameraToTracker,
            ),
            (
                Span::TrackerToReconstructorInput,
                Span::ReconstructorWork,
                Span::TrackerToReconstructor,
            ),
            (
                Span::ReconstructorToServoInput,
                Span::ServoWork,
                Span::ReconstructorToServo,
            ),
        ] {
            let (h, w, a) = (
                p50(hand_over).unwrap(),
                p50(work).unwrap(),
                p50(whole).unwrap(),
            );
            assert!((h - 0.040).abs() < 1e-4, "{hand_over:?} {h}");
            assert!((w - 0.025).abs() < 1e-4, "{work:?} {w}");
            assert!((h + w - a).abs() < 1e-4, "{whole:?} {a}");
        }
        // A command without input times (a recording made before they existed) still
        // counts on the whole spans and leaves the split ones empty.
        let mut q = LatencyProfile::new();
        let (s, st) = chain(1, 1_000, [1, 1, 1, 1]);
        assert!(q.record_command(s, &st));
        let r = q.report();
        assert!(r.get(Span::CaptureToCommand).is_some());
        assert!(Span::SPLIT.iter().all(|&x| r.get(x).is_none()));
        assert_eq!(r.spans.len(), Span::ALL.len());
    }

    #[test]
    fn percentiles_follow_the_distribution() {
        let mut p = LatencyProfile::new();
        // 99 fast frames at 1 ms end-to-end, one at 20 ms.
        for seq in 0..100u64 {
            let servo = if seq == 57 { 20_000_000 } else { 1_000_000 };
            let (s, st) = chain(seq, 10, [servo / 4, servo / 4, servo / 4, servo / 4]);
            p.record_command(s, &st);
        }
        let r = p.report();
        let e = r.get(Span::CaptureToCommand).unwrap();
        assert!((e.p50_ms - 1.0).abs() < 0.002);
        assert!(
            (e.p99_ms - 1.0).abs() < 0.002,
            "p99 is the 99th of 100 values"
        );
        assert!((e.max_ms - 20.0).abs() < 0.02);
        let c = p.curve(Span::CaptureToCommand);
        assert!(
            c.windows(2).all(|w| w[0].1 <= w[1].1),
            "a distribution is monotone"
        );
        assert_eq!(c.last().unwrap().0, 100.0);
    }

    #[test]
    fn commands_without_a_servo_stage_or_capture_are_not_latencies() {
        let mut p = LatencyProfile::new();
        let (s, mut st) = chain(1, 5, [1, 1, 1, 1]);
        st.publish_ns[Stage::Servo as usize] = 0;
        assert!(!p.record_command(s, &st));
        let (mut s, st) = chain(2, 5, [1, 1, 1, 1]);
        s.capture_ns = 0;
        assert!(!p.record_command(s, &st));
        assert!(p.report().get(Span::CaptureToCommand).is_none());
        // An older frame after a newer one (a reordered command) is not counted twice.
        let (s, st) = chain(9, 5, [1, 1, 1, 1]);
        assert!(p.record_command(s, &st));
        let (s, st) = chain(8, 5, [1, 1, 1, 1]);
        assert!(!p.record_command(s, &st));
        p.reset_sequence();
        assert!(
            p.record_command(s, &st),
            "after a camera restart numbering starts again"
        );
    }
}
