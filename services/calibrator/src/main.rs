//! `sg-calibrator`: the calibration rig as a process (interactive-grasp paper §3.1). At
//! each head pose of its plan it moves the arm's marker through points in front of the
//! head, finds the marker in both images once the arm has settled, and writes the
//! sightings (head joints, the marker where the arm says it is, its pixels) for
//! `grasp calibrate`'s solve; then it ends.

mod config;
mod run;

use clap::Parser;

fn main() -> anyhow::Result<()> {
    let args = run::Args::parse();
    let _trace = bus::cli::init_service(&args.log, &args.bus);
    let rig = config::load(&args)?;
    run::run(&args, rig)
}
