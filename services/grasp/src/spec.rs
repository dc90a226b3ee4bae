//! `grasp spec`: a grasp specified on a face without a browser — the corners of its
//! outline in each image, the edge the fingers close across — for scripts and the
//! system tests. It takes the newest stereo pair from the bus (the head's joints at
//! capture come with it), brings each outline onto its image's edges, triangulates
//! through the believed head (`stages::grasp_spec`, the code the UI runs), prints each
//! corner's residual, and publishes the spec until the servo's status says it took it.

use anyhow::{Context, Result, bail};
use bus::{Bus, EventLoop, Flow, FrameSubscriber, Wake};
use messages::{GraspSpec, ServoStatus, topics};
use nalgebra::Vector3;
use stages::grasp_spec::{Optics, Outlines, SpecOptions, Specified, specify};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use vision::outline::OutlineConfig;
use vision::{GrayImage, RgbView};

#[derive(clap::Args, Debug)]
pub struct SpecArgs {
    /// The outline's corners in the left image, in order around the face: "x,y x,y ...".
    #[arg(long, allow_hyphen_values = true)]
    pub left: Option<String>,
    /// The same corners, in the same order, in the right image.
    #[arg(long, allow_hyphen_values = true)]
    pub right: Option<String>,
    /// The fingers close across the edge from corner EDGE to the next (0-based).
    #[arg(long)]
    pub edge: Option<usize>,
    /// Instead of --left/--right/--edge: a JSON file
    /// {"left": [[x, y], ...], "right": [[x, y], ...], "edge": N}.
    #[arg(long, conflicts_with_all = ["left", "right", "edge"])]
    pub json: Option<PathBuf>,
    /// The believed head (and its lens, and the support plane): the reconstructor's
    /// config, so the face is measured through the same model as the hand.
    #[arg(long, default_value = "config/reconstructor.toml")]
    pub head_config: PathBuf,
    /// Triangulate the outlines as given, without fitting their sides to the images.
    #[arg(long)]
    pub no_refine: bool,
    /// A round face (a cylinder's cap): the four points per image are the ends of two
    /// conjugate diameters of its ellipse, `[u end, v end, -u end, -v end]`; the
    /// fingers may close along any line of it (--edge is not used).
    #[arg(long)]
    pub round: bool,
    /// A face within this of horizontal or vertical takes its normal from the support
    /// plane (0: always the fitted normal).
    #[arg(long, default_value_t = 10.0)]
    pub support_snap_deg: f64,
    /// How far across each side its edge is looked for (px).
    #[arg(long, default_value_t = 4.0)]
    pub search_px: f64,
    /// Compute and print the spec, publish nothing.
    #[arg(long)]
    pub dry_run: bool,
    /// Give up when no stereo pair comes, or the servo does not take the spec, within
    /// this many seconds each.
    #[arg(long, default_value_t = 10.0)]
    pub timeout_s: f64,
    #[command(flatten)]
    pub bus: bus::cli::BusArgs,
}

/// Corners "x,y x,y ..." (spaces or semicolons between corners).
fn parse_corners(flag: &str, text: &str) -> Result<Vec<(f64, f64)>> {
    text.split(|c: char| c.is_whitespace() || c == ';')
        .filter(|s| !s.is_empty())
        .enumerate()
        .map(|(i, c)| {
            let (x, y) = c
                .split_once(',')
                .with_context(|| format!("--{flag}: corner {i} = {c:?}: expected x,y"))?;
            let num = |v: &str| -> Result<f64> {
                let n: f64 = v.trim().parse().with_context(|| {
                    format!("--{flag}: corner {i} = {c:?}: {v:?} is not a number")
                })?;
                if !n.is_finite() {
                    bail!("--{flag}: corner {i} = {c:?}: not finite");
                }
                Ok(n)
            };
            Ok((num(x)?, num(y)?))
        })
        .collect()
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct JsonOutlines {
    left: Vec<[f64; 2]>,
    right: Vec<[f64; 2]>,
    edge: usize,
}

fn outlines(a: &SpecArgs) -> Result<Outlines> {
    if let Some(p) = &a.json {
        let text = std::fs::read_to_string(p)
            .with_context(|| format!("--json: cannot read {}", p.display()))?;
        let j: JsonOutlines =
            serde_json::from_str(&text).with_context(|| format!("--json: {}", p.display()))?;
        let pts = |v: &[[f64; 2]]| v.iter().map(|p| (p[0], p[1])).collect();
        return Ok(Outlines {
            left: pts(&j.left),
            right: pts(&j.right),
            edge: j.edge,
        });
    }
    let edge = a.edge.or(a.round.then_some(0));
    let (Some(l), Some(r), Some(edge)) = (&a.left, &a.right, edge) else {
        bail!("give --left, --right and --edge (not for --round), or --json FILE");
    };
    Ok(Outlines {
        left: parse_corners("left", l)?,
        right: parse_corners("right", r)?,
        edge,
    })
}

fn head_config(path: &Path) -> Result<stages::reconstruct::Config> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("--head-config: cannot read {}", path.display()))?;
    Ok(stages::reconstruct::Config::parse_with(
        &text,
        path,
        &|p| std::fs::read_to_string(p),
    )?)
}

/// The newest left and right frames of one pair (same seq), as grey images, and the
/// head's joints at their capture.
fn stereo_pair(bus: &Bus, timeout: Duration) -> Result<([GrayImage; 2], [f64; 4])> {
    let subs: [FrameSubscriber; 2] = [
        bus.frame_subscriber(topics::CAMERA_LEFT)?,
        bus.frame_subscriber(topics::CAMERA_RIGHT)?,
    ];
    let mut newest: [Option<(u64, GrayImage, Vec<f64>)>; 2] = [None, None];
    let start = Instant::now();
    let mut pair = None;
    EventLoop::new()
        .input(subs[0].listener(), None)
        .input(subs[1].listener(), None)
        .tick(Duration::from_millis(100))
        .run(|w| -> Result<Flow> {
            if let Wake::Input(i) = w
                && let Some((s, _)) = subs[i].latest()?
            {
                let h = *s.user_header();
                let rgb = RgbView::new(
                    s.payload(),
                    h.width as usize,
                    h.height as usize,
                    h.stride as usize,
                )
                .with_context(|| format!("frame {} from {}", h.seq, subs[i].topic()))?;
                newest[i] = Some((h.seq, GrayImage::luma(&rgb), h.joints().to_vec()));
            }
            if let [Some(l), Some(r)] = &newest
                && l.0 == r.0
            {
                pair = Some(());
                return Ok(Flow::Stop);
            }
            if start.elapsed() > timeout {
                bail!(
                    "no stereo pair on {} and {} within {:.0} s: is the camera running on this bus prefix?",
                    topics::CAMERA_LEFT,
                    topics::CAMERA_RIGHT,
                    timeout.as_secs_f64()
                );
            }
            Ok(Flow::Continue)
        })?;
    let (Some(()), [Some(l), Some(r)]) = (pair, newest) else {
        bail!("stopped before a stereo pair came");
    };
    let j = &l.2;
    if j.len() != 4 {
        bail!("frame {}: {} head joints, this head has 4", l.0, j.len());
    }
    Ok(([l.1, r.1], [j[0], j[1], j[2], j[3]]))
}

fn print(s: &Specified) {
    let sp = &s.spec;
    let j = sp.head_joints;
    println!(
        "head joints [{:.6}, {:.6}, {:.6}, {:.6}] rad (the stereo pair's)",
        j[0], j[1], j[2], j[3]
    );
    println!(
        "face: {} corners, midpoint [{:.4}, {:.4}, {:.4}] m, normal [{:.3}, {:.3}, {:.3}] ({}), fit {:.2} mm",
        sp.corners,
        sp.midpoint[0],
        sp.midpoint[1],
        sp.midpoint[2],
        sp.normal[0],
        sp.normal[1],
        sp.normal[2],
        format!("{:?}", s.normal_source).to_lowercase(),
        sp.fit_rms_m * 1e3
    );
    let fitted = Vector3::from(sp.fitted_normal);
    let used = Vector3::from(sp.normal);
    println!(
        "  fitted normal [{:.3}, {:.3}, {:.3}], {:.1} deg from the one used; closing [{:.3}, {:.3}, {:.3}] across edge {}",
        fitted.x,
        fitted.y,
        fitted.z,
        fitted.angle(&used).to_degrees(),
        sp.closing[0],
        sp.closing[1],
        sp.closing[2],
        sp.edge
    );
    for i in 0..sp.corners as usize {
        println!(
            "  corner {i}: left ({:.2}, {:.2}) right ({:.2}, {:.2}) residual {:.2} px",
            s.left[i].0, s.left[i].1, s.right[i].0, s.right[i].1, sp.residual_px[i]
        );
    }
}

/// Publishes `spec` until the servo's status names it, or `timeout`.
fn publish(bus: &Bus, spec: GraspSpec, timeout: Duration) -> Result<()> {
    let spec_pub = bus.publisher::<GraspSpec>(topics::GRASP_SPEC)?;
    let status = bus.subscriber::<ServoStatus>(topics::SERVO_STATUS)?;
    let start = Instant::now();
    let mut taken = false;
    spec_pub.send(spec)?;
    EventLoop::new()
        .input(status.listener(), None)
        .tick(Duration::from_millis(100))
        .run(|w| -> Result<Flow> {
            if let Wake::Input(_) = w {
                while let Some(s) = status.receive()? {
                    if s.spec_seq == spec.seq + 1 {
                        taken = true;
                        return Ok(Flow::Stop);
                    }
                }
            } else {
                // A servo that started after the first send, or missed it.
                spec_pub.send(spec)?;
            }
            if start.elapsed() > timeout {
                bail!(
                    "the servo did not take grasp spec {} within {:.0} s: is sg-servo running with \
                     [target] from = \"grasp-spec\"? (its log says why it refused one)",
                    spec.seq,
                    timeout.as_secs_f64()
                );
            }
            Ok(Flow::Continue)
        })?;
    if !taken {
        bail!("stopped before the servo took the spec");
    }
    println!("grasp spec {} taken by the servo", spec.seq);
    Ok(())
}

pub fn run(bus: &Bus, a: &SpecArgs) -> Result<()> {
    if !(a.timeout_s.is_finite() && a.timeout_s > 0.0) {
        bail!(
            "--timeout-s = {}: must be a positive number of seconds",
            a.timeout_s
        );
    }
    if !(a.support_snap_deg.is_finite() && (0.0..45.0).contains(&a.support_snap_deg)) {
        bail!(
            "--support-snap-deg = {}: must be in 0..45",
            a.support_snap_deg
        );
    }
    if !(a.search_px.is_finite() && a.search_px > 0.0 && a.search_px <= 20.0) {
        bail!("--search-px = {}: must be in (0, 20]", a.search_px);
    }
    let o = outlines(a)?;
    let cfg = head_config(&a.head_config)?;
    let timeout = Duration::from_secs_f64(a.timeout_s);
    let (images, joints) = stereo_pair(bus, timeout)?;
    let opt = SpecOptions {
        refine: !a.no_refine,
        outline: OutlineConfig {
            search_px: a.search_px,
            ..OutlineConfig::default()
        },
        support_snap: a.support_snap_deg.to_radians(),
        support_normal: cfg.support.normal,
        standoff_m: 0.1,
    };
    let optics = Optics {
        head: &cfg.head,
        distortion: &cfg.distortion,
    };
    let mut s = if a.round {
        let four = |v: &[(f64, f64)], side: &str| -> Result<[(f64, f64); 4]> {
            <[(f64, f64); 4]>::try_from(v).map_err(|_| {
                anyhow::anyhow!(
                    "--round: the {side} outline has {} points, a round face 4",
                    v.len()
                )
            })
        };
        stages::grasp_spec::specify_round(
            &optics,
            &joints,
            Some([images[0].view(), images[1].view()]),
            &four(&o.left, "left")?,
            &four(&o.right, "right")?,
            &opt,
        )?
    } else {
        specify(
            &optics,
            &joints,
            Some([images[0].view(), images[1].view()]),
            &o,
            &opt,
        )?
    };
    // Microseconds, as the UI numbers its specs (exact in a page's JavaScript).
    s.spec.seq = bus::monotonic_ns() / 1000;
    s.spec.time_ns = s.spec.seq;
    print(&s);
    if a.dry_run {
        return Ok(());
    }
    publish(bus, s.spec, timeout)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn corners_parse_and_a_bad_one_is_named() {
        let c = parse_corners("left", "10,20 30.5,40;  -1,2").unwrap();
        assert_eq!(c, vec![(10.0, 20.0), (30.5, 40.0), (-1.0, 2.0)]);
        let e = parse_corners("right", "10,20 30;40")
            .unwrap_err()
            .to_string();
        assert_eq!(e, "--right: corner 1 = \"30\": expected x,y");
        let e = parse_corners("left", "10,x").unwrap_err().to_string();
        assert!(e.contains("\"x\" is not a number"), "{e}");
        let e = parse_corners("left", "10,NaN").unwrap_err().to_string();
        assert!(e.contains("not finite"), "{e}");
    }
}
