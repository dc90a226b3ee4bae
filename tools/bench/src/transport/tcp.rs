//! The plain TCP copy on loopback: the same stream protocol as the Unix socket row, with
//! TCP_NODELAY on both sides so a small message is not held back.

use super::{Transport, TransportArgs, spawn_peer, stream_round_trips};
use anyhow::Result;
use hdrhistogram::Histogram;

pub(super) fn run(a: &TransportArgs, size: usize) -> Result<(Histogram<u64>, f64)> {
    let listener = std::net::TcpListener::bind("127.0.0.1:0")?;
    let addr = listener.local_addr()?;
    let mut child = spawn_peer(
        a,
        &[
            "--transport".into(),
            Transport::Tcp.name().into(),
            "--size".into(),
            size.to_string(),
            "--addr".into(),
            addr.to_string(),
        ],
    )?;
    let result = (|| -> Result<(Histogram<u64>, f64)> {
        let (mut s, _) = listener.accept()?;
        s.set_nodelay(true)?;
        stream_round_trips(a, size, &mut s)
    })();
    let _ = child.kill();
    let _ = child.wait();
    result
}
