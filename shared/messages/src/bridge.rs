//! What crosses between hosts: each bus message the bridge (`sg-bridge`) exports goes
//! over Zenoh as an envelope — a small header naming the layout it was built with, then
//! the message's raw `#[repr(C)]` bytes (for a frame, the [`crate::FrameHeader`] and
//! then the pixels), byte for byte. A receiver refuses an envelope whose schema
//! version, type name or size differs from its own: two builds whose layouts differ
//! must not read each other's bytes.
//!
//! Layout (little-endian): magic `SGB1` (4 bytes), schema version u32, sender's
//! CLOCK_MONOTONIC ns at send u64, fixed part's size u32, type name length u16, the
//! type name (UTF-8), then the payload.

/// Bumped whenever any message's layout changes (a field added, moved or resized): the
/// bridges of two builds with different versions refuse each other's messages.
/// 2: `GroundTruth` carries the target's full pose and shape, `ServoStatus` the spec it
/// acts on, `GraspSpec` added.
pub const SCHEMA_VERSION: u32 = 2;

use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::ZeroCopySend;

const MAGIC: [u8; 4] = *b"SGB1";
const FIXED: usize = 4 + 4 + 8 + 4 + 2;

/// What a host's bridge knows of its peer and of what crossed, published on the local
/// bus ([`crate::topics::BRIDGE_STATUS`]) on every clock tick and once at the end. The
/// monitor puts the latest of each host into the run summary. Local to its host: never
/// bridged itself.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[type_name("stereograsp::BridgeStatus")]
#[repr(C)]
pub struct BridgeStatus {
    pub seq: u64,
    pub time_ns: u64,
    /// The bridge's `host` from its config, UTF-8, zero-padded ([`BridgeStatus::host`]).
    pub host: [u8; 16],
    /// Peer clock minus local clock (ns), once `clock_known != 0`.
    pub peer_clock_offset_ns: i64,
    /// The true offset lies within this of the estimate (half the best round trip), ns.
    pub offset_uncertainty_ns: u64,
    pub clock_exchanges: u64,
    pub exported: u64,
    pub imported: u64,
    /// Imports older than `max_age_ms` on the local clock: dropped, not delivered late.
    pub stale_dropped: u64,
    /// Imports that arrived before the peer's clock was known.
    pub dropped_before_clock: u64,
    /// Envelopes refused (another schema version, type or size).
    pub refused: u64,
    pub clock_known: u32,
    pub _pad: u32,
}

impl BridgeStatus {
    /// `host` cut to 16 bytes at a character boundary.
    pub fn set_host(&mut self, host: &str) {
        let mut n = host.len().min(self.host.len());
        while !host.is_char_boundary(n) {
            n -= 1;
        }
        self.host = [0; 16];
        self.host[..n].copy_from_slice(&host.as_bytes()[..n]);
    }

    pub fn host(&self) -> String {
        let n = self
            .host
            .iter()
            .position(|&b| b == 0)
            .unwrap_or(self.host.len());
        String::from_utf8_lossy(&self.host[..n]).into_owned()
    }
}

/// What an envelope says of itself.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Envelope<'a> {
    pub schema: u32,
    pub sent_ns: u64,
    /// `#[type_name]` of the payload's fixed-size part (the frame header for frames).
    pub type_name: &'a str,
    /// Size of that fixed-size part.
    pub size: u32,
    pub payload: &'a [u8],
}

/// Why an envelope was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EnvelopeError {
    #[error("not a stereograsp envelope (bad magic)")]
    BadMagic,
    #[error("truncated envelope ({len} bytes)")]
    Truncated { len: usize },
    #[error(
        "schema version {theirs} from the peer, {ours} here: the builds' message layouts differ"
    )]
    Schema { ours: u32, theirs: u32 },
    #[error("type {theirs_name} ({theirs_size} B) from the peer, {ours_name} ({ours_size} B) here")]
    Type {
        ours_name: String,
        ours_size: u32,
        theirs_name: String,
        theirs_size: u32,
    },
    #[error("payload of {len} bytes is shorter than its {size}-byte fixed part")]
    Short { len: usize, size: u32 },
}

/// Writes the envelope of the payload `parts` (one after the other; the first `size`
/// bytes are the fixed part of type `type_name`) with `schema` into `out` (cleared
/// first). Parts, so a frame's header and pixels are copied once, straight in.
pub fn encode(
    out: &mut Vec<u8>,
    schema: u32,
    sent_ns: u64,
    type_name: &str,
    size: u32,
    parts: &[&[u8]],
) {
    out.clear();
    let len: usize = parts.iter().map(|p| p.len()).sum();
    out.reserve(FIXED + type_name.len() + len);
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&schema.to_le_bytes());
    out.extend_from_slice(&sent_ns.to_le_bytes());
    out.extend_from_slice(&size.to_le_bytes());
    out.extend_from_slice(&(type_name.len() as u16).to_le_bytes());
    out.extend_from_slice(type_name.as_bytes());
    for p in parts {
        out.extend_from_slice(p);
    }
}

/// Reads an envelope and checks it against what this build expects on the topic.
pub fn decode<'a>(
    bytes: &'a [u8],
    ours_schema: u32,
    ours_name: &str,
    ours_size: usize,
) -> Result<Envelope<'a>, EnvelopeError> {
    let truncated = EnvelopeError::Truncated { len: bytes.len() };
    if bytes.len() < FIXED {
        return Err(if bytes.len() >= 4 && bytes[..4] != MAGIC {
            EnvelopeError::BadMagic
        } else {
            truncated
        });
    }
    if bytes[..4] != MAGIC {
        return Err(EnvelopeError::BadMagic);
    }
    let u32_at =
        |i: usize| u32::from_le_bytes([bytes[i], bytes[i + 1], bytes[i + 2], bytes[i + 3]]);
    let schema = u32_at(4);
    let mut ns = [0u8; 8];
    ns.copy_from_slice(&bytes[8..16]);
    let sent_ns = u64::from_le_bytes(ns);
    let size = u32_at(16);
    let name_len = usize::from(u16::from_le_bytes([bytes[20], bytes[21]]));
    let name_end = FIXED + name_len;
    if bytes.len() < name_end {
        return Err(truncated);
    }
    let type_name = std::str::from_utf8(&bytes[FIXED..name_end]).map_err(|_| truncated.clone())?;
    if schema != ours_schema {
        return Err(EnvelopeError::Schema {
            ours: ours_schema,
            theirs: schema,
        });
    }
    if type_name != ours_name || size as usize != ours_size {
        return Err(EnvelopeError::Type {
            ours_name: ours_name.to_string(),
            ours_size: ours_size as u32,
            theirs_name: type_name.to_string(),
            theirs_size: size,
        });
    }
    let payload = &bytes[name_end..];
    if payload.len() < size as usize {
        return Err(EnvelopeError::Short {
            len: payload.len(),
            size,
        });
    }
    Ok(Envelope {
        schema,
        sent_ns,
        type_name,
        size,
        payload,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_envelope_round_trips_and_a_changed_build_is_refused() {
        let mut buf = Vec::new();
        encode(
            &mut buf,
            SCHEMA_VERSION,
            42,
            "stereograsp::Pose3d",
            3,
            &[&[1, 2], &[3, 4]],
        );
        let e = decode(&buf, SCHEMA_VERSION, "stereograsp::Pose3d", 3).unwrap();
        assert_eq!((e.sent_ns, e.size, e.payload), (42, 3, &[1u8, 2, 3, 4][..]));
        assert_eq!(
            decode(&buf, SCHEMA_VERSION + 1, "stereograsp::Pose3d", 3),
            Err(EnvelopeError::Schema {
                ours: SCHEMA_VERSION + 1,
                theirs: SCHEMA_VERSION
            })
        );
        assert!(matches!(
            decode(&buf, SCHEMA_VERSION, "stereograsp::Pose3d", 4),
            Err(EnvelopeError::Type { theirs_size: 3, .. })
        ));
        assert!(matches!(
            decode(&buf, SCHEMA_VERSION, "stereograsp::ArmState", 3),
            Err(EnvelopeError::Type { .. })
        ));
        assert_eq!(
            decode(&buf[..10], SCHEMA_VERSION, "x", 3),
            Err(EnvelopeError::Truncated { len: 10 })
        );
        assert_eq!(
            decode(b"nope, not one of ours", 1, "x", 0),
            Err(EnvelopeError::BadMagic)
        );
        encode(&mut buf, SCHEMA_VERSION, 1, "t", 8, &[&[0; 4]]);
        assert_eq!(
            decode(&buf, SCHEMA_VERSION, "t", 8),
            Err(EnvelopeError::Short { len: 4, size: 8 })
        );
    }
}
