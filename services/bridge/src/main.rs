//! `sg-bridge`: joins this host's iceoryx2 domain to a peer host's over Zenoh. It
//! exports the topics its config names (each message as an envelope of its raw bytes,
//! `messages::bridge`) and publishes the topics it imports locally, exactly where their
//! original publisher would, with every stamp moved onto the local clock by the offset
//! it estimates from ping exchanges with the peer bridge (`stages::bridge`).

mod config;
mod import;
mod run;

use clap::Parser;

fn main() -> anyhow::Result<()> {
    let args = run::Args::parse();
    let _trace = bus::cli::init_service(&args.log, &args.bus);
    let cfg = config::load(&args.config)?;
    run::run(&args, cfg)
}
