//! `sg-servo`: the stereo-ellipses paper's two-phase reach: an open-loop move to a safe
//! offset while the hand is not seen, then position-based visual servoing (eq. 1–2) on
//! the reconstructed object and hand axes, both measured by the same cameras.

mod config;
mod run;

use clap::Parser;

fn main() -> anyhow::Result<()> {
    let args = run::Args::parse();
    let _trace = bus::cli::init_service(&args.log, &args.bus);
    let cfg = config::load(&args.config)?;
    run::run(&args, cfg)
}
