//! `sg-demo-sub`: subscribes to frames, checks order and content, reports what it saw —
//! the receiving half of the foundation's smoke test.

mod run;

use clap::Parser;

fn main() -> anyhow::Result<()> {
    let args = run::Args::parse();
    bus::cli::init_logging(&args.log);
    run::run(&args)
}
