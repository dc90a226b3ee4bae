//! The page and its websocket (axum on a one-thread tokio runtime). The page is two
//! files compiled in; the websocket carries the views (binary: camera byte, frame
//! number u64 LE, JPEG), the run's state and the answers (JSON text) out, and the
//! page's messages in. Safe by default: the websocket refuses a foreign Origin, a
//! token is required when one is configured, one page controls and the others only
//! view, every message is checked before it acts, and the controlling page going away
//! holds the arm.

use crate::commands::{Command, Job, Reply};
use crate::config::Config;
use crate::feed::{State, View};
use crate::protocol;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Query, State as Shared};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use tokio::sync::{broadcast, mpsc, watch};

const INDEX: &str = include_str!("../page/index.html");
const APP_JS: &str = include_str!("../page/app.js");

pub struct App {
    pub cfg: Config,
    pub views: broadcast::Sender<View>,
    pub state: watch::Receiver<State>,
    /// To the command thread: the pages' requests (bounded) and the cancels (first).
    pub jobs: crossbeam_channel::Sender<Job>,
    pub cancels: crossbeam_channel::Sender<Job>,
    pub image: (u32, u32),
    /// The controlling page's connection (0: none).
    controller: AtomicU64,
    next_id: AtomicU64,
}

impl App {
    pub fn new(
        cfg: Config,
        views: broadcast::Sender<View>,
        state: watch::Receiver<State>,
        [jobs, cancels]: [crossbeam_channel::Sender<Job>; 2],
        image: (u32, u32),
    ) -> App {
        App {
            cfg,
            views,
            state,
            jobs,
            cancels,
            image,
            controller: AtomicU64::new(0),
            next_id: AtomicU64::new(1),
        }
    }

    /// The origins a page of ours is served from: this machine's names for a loopback
    /// address; beyond it, the host the browser asked for (a token is required there,
    /// which a page from elsewhere does not have).
    fn origins(&self, host: Option<&str>) -> Vec<String> {
        let a = self.cfg.listen;
        if a.ip().is_loopback() {
            return vec![
                format!("http://{a}"),
                format!("http://localhost:{}", a.port()),
            ];
        }
        host.map(|h| vec![format!("http://{h}")])
            .unwrap_or_default()
    }

    fn token_ok(&self, q: &HashMap<String, String>) -> bool {
        self.cfg
            .token
            .as_ref()
            .is_none_or(|t| q.get("token").is_some_and(|g| g == t))
    }
}

pub fn router(app: Arc<App>) -> axum::Router {
    axum::Router::new()
        .route("/", get(index))
        .route("/app.js", get(app_js))
        .route("/ws", get(ws))
        .with_state(app)
}

async fn index(
    Shared(app): Shared<Arc<App>>,
    Query(q): Query<HashMap<String, String>>,
) -> Response {
    if !app.token_ok(&q) {
        return (
            StatusCode::UNAUTHORIZED,
            "a token is required: open the URL the log printed",
        )
            .into_response();
    }
    ([(header::CONTENT_TYPE, "text/html; charset=utf-8")], INDEX).into_response()
}

async fn app_js() -> Response {
    (
        [(header::CONTENT_TYPE, "text/javascript; charset=utf-8")],
        APP_JS,
    )
        .into_response()
}

async fn ws(
    Shared(app): Shared<Arc<App>>,
    Query(q): Query<HashMap<String, String>>,
    headers: HeaderMap,
    upgrade: WebSocketUpgrade,
) -> Response {
    let origin = headers
        .get(header::ORIGIN)
        .and_then(|o| o.to_str().ok())
        .unwrap_or("");
    let host = headers.get(header::HOST).and_then(|h| h.to_str().ok());
    if !app.origins(host).iter().any(|o| o == origin) {
        tracing::warn!(origin, "websocket refused: foreign origin");
        return (
            StatusCode::FORBIDDEN,
            format!("websocket refused: origin {origin:?} is not this UI's"),
        )
            .into_response();
    }
    if !app.token_ok(&q) {
        tracing::warn!("websocket refused: no valid token");
        return (
            StatusCode::UNAUTHORIZED,
            "websocket refused: no valid token",
        )
            .into_response();
    }
    // Messages up to 16 MiB are read so that an oversized one gets an answer
    // (`protocol::parse` refuses anything over MAX_MESSAGE_BYTES).
    upgrade
        .max_message_size(16 << 20)
        .on_upgrade(move |s| session(app, s))
}

fn text(v: &impl serde::Serialize) -> Message {
    Message::Text(serde_json::to_string(v).unwrap_or_default().into())
}

fn frame(v: &View) -> Message {
    let mut b = Vec::with_capacity(9 + v.jpeg.len());
    b.push(v.camera);
    b.extend_from_slice(&v.seq.to_le_bytes());
    b.extend_from_slice(&v.jpeg);
    Message::Binary(b.into())
}

/// A page that has not taken a message within this is gone (it stopped reading
/// without closing): its session ends, and with it its control.
const SEND_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(3);

async fn send(socket: &mut WebSocket, m: Message) -> bool {
    matches!(
        tokio::time::timeout(SEND_TIMEOUT, socket.send(m)).await,
        Ok(Ok(()))
    )
}

/// One page's connection until it closes.
async fn session(app: Arc<App>, mut socket: WebSocket) {
    let me = app.next_id.fetch_add(1, Ordering::Relaxed);
    let controls = app
        .controller
        .compare_exchange(0, me, Ordering::AcqRel, Ordering::Acquire)
        .is_ok();
    tracing::info!(
        page = me,
        role = if controls { "control" } else { "view" },
        "page connected"
    );
    let hello = serde_json::json!({
        "type": "hello",
        "role": if controls { "control" } else { "view" },
        "image": [app.image.0, app.image.1],
        "jog_step_deg": app.cfg.jog_step_deg,
    });
    if !send(&mut socket, text(&hello)).await {
        release(&app, me);
        return;
    }
    let mut views = app.views.subscribe();
    let mut state = app.state.clone();
    let (reply_tx, mut replies) = mpsc::channel::<Reply>(16);
    loop {
        tokio::select! {
            v = views.recv() => match v {
                Ok(v) => if !send(&mut socket, frame(&v)).await { break },
                // A slow page skips views rather than lag.
                Err(broadcast::error::RecvError::Lagged(_)) => {}
                Err(broadcast::error::RecvError::Closed) => break,
            },
            c = state.changed() => {
                if c.is_err() { break }
                let s = state.borrow_and_update().clone();
                if !send(&mut socket, text(&s)).await { break }
            },
            r = replies.recv() => if let Some(r) = r && !send(&mut socket, text(&r)).await { break },
            m = socket.recv() => match m {
                Some(Ok(Message::Text(t))) => {
                    if let Some(err) = handle(&app, me, t.as_str(), &reply_tx)
                        && !send(&mut socket, text(&err)).await
                    {
                        break;
                    }
                }
                Some(Ok(Message::Binary(_))) => {
                    let e = Reply::Error { message: "binary messages are not accepted".into() };
                    if !send(&mut socket, text(&e)).await { break }
                }
                Some(Ok(_)) => {}
                Some(Err(_)) | None => break,
            },
        }
    }
    release(&app, me);
}

/// A page's message: refused with the error to show, or handed to the command thread
/// (its answer comes on `replies`).
fn handle(app: &App, me: u64, t: &str, replies: &mpsc::Sender<Reply>) -> Option<Reply> {
    let m = match protocol::parse(t, app.image) {
        Ok(m) => m,
        Err(message) => {
            tracing::warn!(page = me, "message refused: {message}");
            return Some(Reply::Error { message });
        }
    };
    if app.controller.load(Ordering::Acquire) != me {
        return Some(Reply::Error {
            message: "this page is view-only: another page controls the arm".into(),
        });
    }
    let (tx, rx) = tokio::sync::oneshot::channel();
    let queue = if matches!(m, protocol::FromPage::Cancel {}) {
        &app.cancels
    } else {
        &app.jobs
    };
    match queue.try_send(Job {
        command: m,
        reply: tx,
    }) {
        Ok(()) => {}
        Err(crossbeam_channel::TrySendError::Full(_)) if std::ptr::eq(queue, &app.cancels) => {
            // Cancels are already waiting: the arm will hold.
            return Some(Reply::Cancelled);
        }
        Err(crossbeam_channel::TrySendError::Full(_)) => {
            return Some(Reply::Error {
                message: format!(
                    "busy: {} requests are waiting; try again",
                    crate::commands::MAX_WAITING_JOBS
                ),
            });
        }
        Err(crossbeam_channel::TrySendError::Disconnected(_)) => {
            return Some(Reply::Error {
                message: "the UI is stopping".into(),
            });
        }
    }
    let replies = replies.clone();
    tokio::spawn(async move {
        if let Ok(r) = rx.await {
            let _ = replies.send(r).await;
        }
    });
    None
}

/// The page went away: if it controlled the arm, the arm holds and control is free.
fn release(app: &App, me: u64) {
    if app
        .controller
        .compare_exchange(me, 0, Ordering::AcqRel, Ordering::Acquire)
        .is_ok()
    {
        tracing::info!(page = me, "the controlling page went away: holding the arm");
        let (tx, _) = tokio::sync::oneshot::channel();
        // A full queue of cancels already holds the arm.
        let _ = app.cancels.try_send(Job {
            command: Command::Cancel {},
            reply: tx,
        });
    } else {
        tracing::info!(page = me, "page went away");
    }
}
