//! `sg-demo-pub`: publishes synthetic frames at a fixed rate — the foundation's smoke
//! test of the frame path (zero-copy loan, header, event wake-up).

mod run;

use clap::Parser;

fn main() -> anyhow::Result<()> {
    let args = run::Args::parse();
    let _trace = bus::cli::init_service(&args.log, &args.bus);
    args.validate()?;
    run::run(&args)
}
