//! `sg-demo-sub`: subscribes to frames, checks order and content, reports what it saw —
//! the receiving half of the foundation's smoke test.

mod run;

use clap::Parser;

fn main() -> anyhow::Result<()> {
    let args = run::Args::parse();
    let _trace = bus::cli::init_service(&args.log, &args.bus);
    run::run(&args)
}
