//! `sg-reconstructor`: pairs the left and right ellipse tracks of each target by frame
//! sequence number and, through the head model at the frame's joint angles, turns each
//! pair into the target's 3D pose: the centre triangulated from the sub-pixel centroids
//! (eq. 3–5), the axis as the intersection of the planes back-projected from the two
//! image axes (the triangulated endpoints where those planes are near parallel). The
//! logic is `stages::reconstruct::ReconstructStage`; this is its bus side.

mod run;

use anyhow::Context;
use clap::Parser;

fn main() -> anyhow::Result<()> {
    let args = run::Args::parse();
    let _trace = bus::cli::init_service(&args.log, &args.bus);
    let text = std::fs::read_to_string(&args.config)
        .with_context(|| format!("cannot read reconstructor config {}", args.config.display()))?;
    let calibration = args
        .head_calibration
        .as_ref()
        .map(|c| std::path::absolute(c).unwrap_or_else(|_| c.clone()));
    let cfg = run::Config::parse_overriding(&text, &args.config, calibration.as_deref(), &|p| {
        std::fs::read_to_string(p)
    })?;
    if let Some(c) = &cfg.calibration {
        tracing::info!("head from the calibration {}", c.display());
    }
    run::run(&args, cfg)
}
