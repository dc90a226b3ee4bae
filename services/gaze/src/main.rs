//! `sg-gaze`: keeps the target (and, once seen, the hand) in view by panning and tilting
//! the head, so the extrinsics change during a run as in both papers.

mod run;

use clap::Parser;

fn main() -> anyhow::Result<()> {
    let args = run::Args::parse();
    let _trace = bus::cli::init_service(&args.log, &args.bus);
    let head = run::load_head(&args.head_config, args.head_calibration.as_deref())?;
    let search = run::load_search(&args.config)?;
    run::run(&args, head, search)
}
