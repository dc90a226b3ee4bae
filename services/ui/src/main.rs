//! `sg-ui`: the grasp specified in a browser (interactive-grasp paper §3.3–3.4). It
//! serves a page on `config/ui.toml`'s address with both live views, pan/tilt jog, a
//! wire-frame to drag over a face in each image, an edge to pick and a Grasp button;
//! the outline is refined, triangulated and published as a `GraspSpec` for the servo's
//! plane-and-edge mode (`stages::grasp_spec`, the code `grasp spec` runs).

mod commands;
mod config;
mod feed;
mod graph;
mod protocol;
mod web;

use anyhow::{Context, Result};
use clap::Parser;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

#[derive(clap::Parser, Debug)]
#[command(about = "The browser UI: live views, jog, wire-frames, grasp specification")]
struct Args {
    #[arg(long, default_value = "config/ui.toml")]
    config: PathBuf,
    #[arg(long, default_value = "info")]
    log: String,
    #[command(flatten)]
    bus: bus::cli::BusArgs,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let _trace = bus::cli::init_service(&args.log, &args.bus);
    let cfg = config::Config::load(&args.config)?;
    let p = &cfg.head_config;
    let text = std::fs::read_to_string(p).with_context(|| {
        format!(
            "{}: head_config: cannot read {}",
            args.config.display(),
            p.display()
        )
    })?;
    let head_cfg =
        stages::reconstruct::Config::parse_with(&text, p, &|f| std::fs::read_to_string(f))?;
    run(&args, cfg, head_cfg)
}

fn run(args: &Args, mut cfg: config::Config, head_cfg: stages::reconstruct::Config) -> Result<()> {
    let listener = std::net::TcpListener::bind(cfg.listen).with_context(|| {
        format!(
            "{}: listen = {}: cannot bind",
            args.config.display(),
            cfg.listen
        )
    })?;
    listener.set_nonblocking(true)?;
    cfg.listen = listener.local_addr()?;
    let k = head_cfg.head.intrinsics(geometry::CameraId::Left);
    let image = (k.width, k.height);
    let latest = Arc::new(Mutex::new(feed::Latest::default()));
    let (views, _) = tokio::sync::broadcast::channel(4);
    let (state_tx, state_rx) = tokio::sync::watch::channel(feed::State::default());
    let (jobs_tx, jobs_rx) = crossbeam_channel::bounded(commands::MAX_WAITING_JOBS);
    let (cancel_tx, cancel_rx) = crossbeam_channel::bounded(4);
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let f = feed::Feed {
        latest: latest.clone(),
        views: views.clone(),
        state: state_tx,
    };
    let feed_cfg = cfg.clone();
    let feed_head = head_cfg.head.clone();
    let bus_opts = args.bus.options();
    let feeder = std::thread::Builder::new()
        .name("ui-feed".into())
        .spawn(move || {
            let r =
                bus::Bus::open(&bus_opts, "ui").map(|b| feed::run(&b, &feed_cfg, &feed_head, &f));
            let _ = stop_tx.send(());
            r.map_err(anyhow::Error::from).and_then(|r| r)
        })?;
    let cmd_opts = args.bus.options();
    let jog_step = cfg.jog_step_deg.to_radians();
    let cmd_latest = latest.clone();
    let commander = std::thread::Builder::new()
        .name("ui-commands".into())
        .spawn(move || {
            let bus = bus::Bus::open(&cmd_opts, "ui-commands")?;
            commands::Actor {
                head_cfg: &head_cfg,
                latest: cmd_latest,
                jog_step,
            }
            .run(&bus, jobs_rx, cancel_rx)
        })?;
    let url = match &cfg.token {
        Some(t) => format!("http://{}/?token={t}", cfg.listen),
        None => format!("http://{}/", cfg.listen),
    };
    if cfg.token.is_some() {
        tracing::info!(listen = %cfg.listen, "listening beyond this machine: a token is required");
    }
    tracing::info!("ui: open {url}");
    let app = Arc::new(web::App::new(
        cfg,
        views,
        state_rx,
        [jobs_tx, cancel_tx],
        image,
    ));
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_io()
        .enable_time()
        .build()?;
    rt.block_on(async {
        let l = tokio::net::TcpListener::from_std(listener)?;
        axum::serve(l, web::router(app))
            .with_graceful_shutdown(async {
                let _ = stop_rx.await;
            })
            .await
    })?;
    drop(rt);
    let fed = feeder
        .join()
        .map_err(|_| anyhow::anyhow!("the feed thread panicked"))?;
    let acted = commander
        .join()
        .map_err(|_| anyhow::anyhow!("the command thread panicked"))?;
    tracing::info!("ui stopped");
    fed.and(acted)
}
