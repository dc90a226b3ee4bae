//! `sg-monitor`: the evaluation side of a simulated run. It is the only process besides
//! the simulator that reads ground truth, and nothing reads what it publishes: it
//! watches the pipeline (rates, drops, latencies from the stamps every message carries)
//! and, when the servo reports an outcome, writes the run summary and exits.

mod face;
mod judge;
mod run;

use clap::Parser;

fn main() -> anyhow::Result<()> {
    let args = run::Args::parse();
    let _trace = bus::cli::init_service(&args.log, &args.bus);
    run::run(&args)
}
