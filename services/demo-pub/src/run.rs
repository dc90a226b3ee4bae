use anyhow::{Result, bail};
use bus::{Bus, EventLoop, Exit, Flow, Wake};
use messages::{CameraId, FrameHeader, PixelFormat, topics};
use std::time::Duration;

#[derive(clap::Parser, Debug)]
#[command(about = "Publish synthetic RGB frames at a fixed rate")]
pub struct Args {
    #[arg(long, default_value_t = 30.0)]
    pub rate_hz: f64,
    #[arg(long, default_value_t = 640)]
    pub width: u32,
    #[arg(long, default_value_t = 480)]
    pub height: u32,
    /// Stop after this many frames (0 = until stopped).
    #[arg(long, default_value_t = 0)]
    pub count: u64,
    #[arg(long, default_value = topics::DEMO_FRAMES)]
    pub topic: String,
    /// Hold the first frame until this many subscribers are connected, so a test sees
    /// the stream from its first frame.
    #[arg(long, default_value_t = 0)]
    pub wait_subscribers: usize,
    #[arg(long, default_value = "info")]
    pub log: String,
    #[command(flatten)]
    pub bus: bus::cli::BusArgs,
}

impl Args {
    pub fn validate(&self) -> Result<()> {
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0 && self.rate_hz <= 10_000.0) {
            bail!("--rate-hz = {}: must be in (0, 10000]", self.rate_hz);
        }
        if self.width == 0 || self.height == 0 || self.width > 8192 || self.height > 8192 {
            bail!(
                "--width/--height = {}x{}: must be 1..=8192",
                self.width,
                self.height
            );
        }
        Ok(())
    }
}

/// The byte a subscriber expects at `offset` of frame `seq`: lets it verify that what
/// it reads in shared memory is the frame it was told about.
pub fn pattern(seq: u64, offset: usize) -> u8 {
    (seq.wrapping_mul(31).wrapping_add(offset as u64) % 251) as u8
}

pub fn run(a: &Args) -> Result<()> {
    let bus = Bus::open(&a.bus.options(), "demo-pub")?;
    let stride = a.width * 3;
    let len = stride as usize * a.height as usize;
    let frames = bus.frame_publisher(&a.topic, len)?;
    let control = bus.control()?;
    let mut seq = 0u64;
    tracing::info!(topic = %a.topic, len, rate_hz = a.rate_hz, "publishing");
    let exit = EventLoop::new()
        .control(&control)
        .tick(Duration::from_secs_f64(1.0 / a.rate_hz))
        .run(|w| -> Result<Flow> {
            if w != Wake::Tick || (seq == 0 && frames.subscriber_count() < a.wait_subscribers) {
                return Ok(Flow::Continue);
            }
            let capture_ns = bus::monotonic_ns();
            let mut loan = frames.loan(len)?;
            for (i, b) in loan.payload_mut().iter_mut().enumerate() {
                *b = pattern(seq, i);
            }
            *loan.header_mut() = FrameHeader {
                seq,
                capture_ns,
                publish_ns: bus::monotonic_ns(),
                width: a.width,
                height: a.height,
                stride,
                pixel_format: PixelFormat::Rgb8.code(),
                camera: CameraId::Left.code(),
                ..FrameHeader::default()
            };
            loan.send()?;
            seq += 1;
            if a.count > 0 && seq >= a.count {
                return Ok(Flow::Stop);
            }
            Ok(Flow::Continue)
        })?;
    tracing::info!(sent = seq, ?exit, "stopped");
    if exit == Exit::Finished {
        // Give subscribers a moment to take the last frames before the segment goes.
        std::thread::sleep(Duration::from_millis(200));
    }
    Ok(())
}
