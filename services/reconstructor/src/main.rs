//! `sg-reconstructor`: pairs the left and right ellipse tracks of each target by frame
//! sequence number, triangulates the major-axis endpoints through the head model at the
//! frame's joint angles (eq. 3–5) and publishes the object's and the hand's 3D axis.

mod run;

use anyhow::Context;
use clap::Parser;

fn main() -> anyhow::Result<()> {
    let args = run::Args::parse();
    let _trace = bus::cli::init_service(&args.log, &args.bus);
    let text = std::fs::read_to_string(&args.config)
        .with_context(|| format!("cannot read reconstructor config {}", args.config.display()))?;
    let cfg = run::Config::parse(&text, &args.config)?;
    run::run(&args, cfg)
}
