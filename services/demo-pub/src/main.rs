//! `sg-demo-pub`: publishes synthetic frames at a fixed rate — the foundation's smoke
//! test of the frame path (zero-copy loan, header, event wake-up).

mod run;

use clap::Parser;

fn main() -> anyhow::Result<()> {
    let args = run::Args::parse();
    bus::cli::init_logging(&args.log);
    args.validate()?;
    run::run(&args)
}
