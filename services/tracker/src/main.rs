//! `sg-tracker`: one CAMSHIFT tracker — one camera, one target — as a process. It reads
//! each frame where the camera wrote it in shared memory and publishes the ellipse (or
//! that the target is lost) with the frame's sequence number and stamps.

mod config;
mod run;

use clap::Parser;

fn main() -> anyhow::Result<()> {
    let args = run::Args::parse();
    let _trace = bus::cli::init_service(&args.log, &args.bus);
    let cfg = config::load(&args.config, args.target.key())?;
    run::run(&args, cfg)
}
