//! `sg-arm`: the simulated 6-DOF arm as a process. Takes Cartesian velocity commands,
//! pose targets and gripper commands; integrates at a fixed rate; publishes what the
//! arm believes (its state through the believed base pose) and, for the simulated
//! cameras only, where its tool really is.

mod run;

use anyhow::Context;
use clap::Parser;

fn main() -> anyhow::Result<()> {
    let args = run::Args::parse();
    let _trace = bus::cli::init_service(&args.log, &args.bus);
    let text = std::fs::read_to_string(&args.config)
        .with_context(|| format!("cannot read arm config {}", args.config.display()))?;
    let mut cfg: arm::ArmConfig =
        toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", args.config.display()))?;
    if let Some(c) = &args.base_calibration {
        let c = std::path::absolute(c).unwrap_or_else(|_| c.clone());
        tracing::info!("believed base from the calibration {}", c.display());
        cfg.believed_base = None;
        cfg.believed_base_calibration = Some(c.display().to_string());
    }
    stages::head_source::believed_arm_base(&mut cfg, &args.config, &|p| {
        std::fs::read_to_string(p)
    })?;
    let sim = run::build(&cfg, &args)
        .with_context(|| format!("{}: invalid arm", args.config.display()))?;
    run::run(&args, sim)
}
