//! `sg-camera`: the stereo head as a process — left and right frames published zero-copy
//! (rendered by the simulator, or replayed from PNG files) with the head joint angles
//! at which each was taken; also the head's pan/tilt units, which follow head commands
//! within joint and speed limits.

mod config;
mod run;

use clap::Parser;

fn main() -> anyhow::Result<()> {
    let args = run::Args::parse();
    let _trace = bus::cli::init_service(&args.log, &args.bus);
    let mut cfg = config::load(&args.config)?;
    if let Some(path) = &args.scene {
        config::replace_scene(&mut cfg, path)?;
    }
    run::run(&args, cfg)
}
