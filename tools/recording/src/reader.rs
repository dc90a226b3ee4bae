//! Reading a recording back: the selected topics' raw messages, frames joined with
//! their images, in capture order, with what could not be used counted ([`load`]), and
//! the images themselves streamed in that order by a thread of their own ([`Images`]).
//!
//! Both read the file through a buffered reader, a chunk at a time: memory follows the
//! largest chunk and a few images ahead, not the recording's length. The index that
//! [`load`] keeps is the small part of each message (a frame's 96-byte header, a head
//! state); the pixels are read again, as they are sent.

use crate::layout;
use anyhow::{Context, Result, bail};
use crossbeam_channel::{Receiver, RecvTimeoutError};
use foxglove::Decode;
use messages::FrameHeader;
use messages::topics::{self, Kind, Topic};
use std::collections::{HashMap, HashSet};
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::time::Duration;

pub enum Payload {
    /// A frame's header; its pixels are image message number `image` of the file (in
    /// file order, counting every message), read by [`Images`].
    Frame {
        header: FrameHeader,
        image: u64,
    },
    Raw(Vec<u8>),
}

pub struct Item {
    pub topic: &'static Topic,
    pub log_ns: u64,
    pub payload: Payload,
}

/// A recording's selected messages, in capture order.
pub struct Loaded {
    pub items: Vec<Item>,
    pub frames: usize,
    pub unpaired_images: usize,
    /// Frames left out because their stereo partner is not in the file (a recording
    /// that ended, or started, between the two images of a pair).
    pub half_pairs: usize,
    /// Head states (and ground truths) left out because they come before the first
    /// frame and belong to an earlier pair, whose images are not in the file.
    pub orphans: usize,
}

/// Reads `path` and keeps the raw messages of `want` (frames joined with their images).
/// `go_on` is called once per message read: a recording of gigabytes takes a while, and
/// under the supervisor the replay must beat meanwhile (or be taken for stuck starting)
/// and stop when asked; reading stops when it returns false.
pub fn load(
    path: &Path,
    want: &[&'static Topic],
    go_on: &mut dyn FnMut() -> bool,
) -> Result<Loaded> {
    let stream = open(path)?;
    let mut items = Vec::new();
    let mut pending: HashMap<(&'static str, u32), FrameHeader> = HashMap::new();
    let mut checked: HashMap<u16, ()> = HashMap::new();
    let (mut frames, mut unpaired) = (0usize, 0usize);
    // `read`: the complete messages before this one.
    for (read, m) in stream.enumerate() {
        if !go_on() {
            return Err(stopped(path));
        }
        let m = match m {
            Ok(m) => m,
            // What a killed recorder leaves: every chunk but the last is whole. Replaying
            // half a recording silently would pass for the whole run.
            Err(e) if read > 0 => bail!(
                "{}: cut short or damaged after {read} complete messages ({e}): a recording the recorder did not finish (killed, or out of disk?); `grasp recover {} OUT.mcap` saves the complete messages into a whole recording",
                path.display(),
                path.display()
            ),
            Err(e) => bail!("{}: damaged MCAP record ({e})", path.display()),
        };
        let ch = &m.channel;
        if ch.message_encoding == layout::RAW_ENCODING {
            let Some(t) = want.iter().find(|t| t.name == ch.topic) else {
                continue;
            };
            if checked.insert(ch.id, ()).is_none() {
                let (name, size) = layout::raw_type(t.kind);
                let schema = ch.schema.as_ref();
                let got_name = schema.map(|s| s.name.as_str()).unwrap_or("(none)");
                let got_size = schema.and_then(|s| layout::raw_schema_size(&s.data));
                if got_name != name || got_size != Some(size) {
                    bail!(
                        "{}: channel {} holds {got_name} of {got_size:?} bytes, this build's {name} has {size}: recorded by an incompatible version",
                        path.display(),
                        ch.topic
                    );
                }
            }
            if t.kind == Kind::Frame {
                let h: FrameHeader = layout::read(&m.data, t.name)?;
                pending.insert((t.name, m.sequence), h);
            } else {
                items.push(Item {
                    topic: t,
                    log_ns: m.log_time,
                    payload: Payload::Raw(m.data.to_vec()),
                });
            }
        } else if let Some(of) = ch.metadata.get(layout::META_FRAME_OF) {
            let Some(t) = want.iter().find(|t| t.name == of.as_str()) else {
                continue;
            };
            let Some(header) = pending.remove(&(t.name, m.sequence)) else {
                unpaired += 1;
                continue;
            };
            let img = foxglove::messages::RawImage::decode(&m.data[..])
                .with_context(|| format!("{}: bad image on {}", path.display(), ch.topic))?;
            if img.data.len() < header.payload_len() {
                bail!(
                    "{}: image {} of {} has {} bytes, its header needs {}",
                    path.display(),
                    header.seq,
                    t.name,
                    img.data.len(),
                    header.payload_len()
                );
            }
            frames += 1;
            items.push(Item {
                topic: t,
                // A pair's two frames share their capture time, which orders them
                // together whatever order the recorder happened to drain them in.
                log_ns: header.capture_ns,
                payload: Payload::Frame {
                    header,
                    image: read as u64,
                },
            });
        }
    }
    // With both cameras selected, only whole pairs are replayed: a lone image would
    // leave the other camera's consumers waiting for a frame that never comes.
    let mut half_pairs = 0;
    let both = [topics::CAMERA_LEFT, topics::CAMERA_RIGHT];
    if both.iter().all(|c| want.iter().any(|t| t.name == *c)) {
        let seqs = |cam: &str| -> std::collections::HashSet<u64> {
            items
                .iter()
                .filter(|i| i.topic.name == cam)
                .filter_map(|i| match &i.payload {
                    Payload::Frame { header, .. } => Some(header.seq),
                    _ => None,
                })
                .collect()
        };
        let (l, r) = (seqs(topics::CAMERA_LEFT), seqs(topics::CAMERA_RIGHT));
        let before = items.len();
        items.retain(|i| match &i.payload {
            Payload::Frame { header, .. } => l.contains(&header.seq) && r.contains(&header.seq),
            _ => true,
        });
        half_pairs = before - items.len();
        frames -= half_pairs;
    }
    items.sort_by_key(|i| i.log_ns);
    let orphans = drop_leading_orphans(&mut items)?;
    Ok(Loaded {
        items,
        frames,
        unpaired_images: unpaired + pending.len(),
        half_pairs,
        orphans,
    })
}

/// The sequence number of a message numbered like the frames (the camera's head state
/// and ground truth of a pair carry the pair's number).
pub(crate) fn frame_seq(it: &Item) -> Result<Option<u64>> {
    let Payload::Raw(raw) = &it.payload else {
        return Ok(None);
    };
    Ok(match it.topic.kind {
        Kind::HeadState => Some(layout::read::<messages::HeadState>(raw, it.topic.name)?.seq),
        Kind::GroundTruth => Some(layout::read::<messages::GroundTruth>(raw, it.topic.name)?.seq),
        _ => None,
    })
}

/// Drops the head states (and ground truths) of pairs before the first one the file
/// holds images of. The camera sends a pair's images, then its head state: a recording
/// that began between the two holds a head state whose images it does not have, and
/// replayed, that head state announces a pair that never comes (a bench observer
/// counted one pair too many, then missed its pose). Such messages are numbered below
/// the first frame and come before the first message numbered from it on; they need
/// not come before the first frame (frames sort by capture time, the rest by the
/// recorder's receive time). Returns how many were dropped.
fn drop_leading_orphans(items: &mut Vec<Item>) -> Result<usize> {
    let Some(first_seq) = items.iter().find_map(|i| match &i.payload {
        Payload::Frame { header, .. } => Some(header.seq),
        Payload::Raw(_) => None,
    }) else {
        return Ok(0);
    };
    let mut orphan = vec![false; items.len()];
    for (k, it) in items.iter().enumerate() {
        match frame_seq(it)? {
            Some(s) if s < first_seq => orphan[k] = true,
            // From here on the numbering is the frames' (a later lower number is a
            // camera that started again, not an orphan).
            Some(_) => break,
            None => {}
        }
    }
    let dropped = orphan.iter().filter(|o| **o).count();
    let mut k = 0;
    items.retain(|_| {
        let keep = !orphan[k];
        k += 1;
        keep
    });
    Ok(dropped)
}

/// The largest record a reader accepts: a damaged length field must be an error, not
/// an allocation of its value (a recording's chunks are a few MiB).
const RECORD_LIMIT: usize = 1 << 30;

/// The options every reader of a recording uses.
pub(crate) fn read_options() -> mcap::sans_io::LinearReaderOptions {
    mcap::sans_io::LinearReaderOptions::default().with_record_length_limit(RECORD_LIMIT)
}

/// The start of `file` is MCAP's magic; the file is left where it was read to.
pub(crate) fn check_magic(mut file: impl Read, path: &Path) -> Result<()> {
    let mut magic = [0u8; 8];
    let got = file.read_exact(&mut magic);
    let n = if got.is_ok() { 8 } else { 0 };
    layout::check_magic(&magic[..n]).with_context(|| path.display().to_string())
}

/// The messages of `file` (the recording at `path`), from its start, in file order,
/// read a chunk at a time.
fn stream(
    mut file: std::fs::File,
    path: &Path,
) -> Result<mcap::io::MessageReader<BufReader<std::fs::File>>> {
    file.seek(SeekFrom::Start(0))
        .with_context(|| format!("cannot read {}", path.display()))?;
    check_magic(&mut file, path)?;
    file.seek(SeekFrom::Start(0))
        .with_context(|| format!("cannot read {}", path.display()))?;
    Ok(mcap::io::MessageReader::new_with_options(
        BufReader::with_capacity(1 << 20, file),
        read_options(),
    ))
}

fn open(path: &Path) -> Result<mcap::io::MessageReader<BufReader<std::fs::File>>> {
    let file =
        std::fs::File::open(path).with_context(|| format!("cannot read {}", path.display()))?;
    stream(file, path)
}

/// Images read ahead of the replay: at most this many wait in the channel.
const IMAGES_AHEAD: usize = 8;

/// An image's pixels, shared (a preloaded image goes out once per repeat).
pub type Pixels = std::sync::Arc<Vec<u8>>;

/// How [`Images`] gets the pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageMode {
    /// Streamed in file order by a thread of its own, a few images ahead of the
    /// replay: memory does not grow with the recording, and the pixels are decoded
    /// while the replay runs (on a thread at normal priority).
    Stream,
    /// Every image decoded into memory before the first pair (a benchmark that must
    /// not measure decompression; memory grows with the recording).
    Preload,
}

/// The pixels of a recording's frames, by their image number (see
/// [`Payload::Frame`]), for `repeat` passes over it.
pub struct Images {
    rx: Option<Receiver<Result<(u32, u64, Pixels)>>>,
    /// Streamed: read, not yet taken (the reader met them before the one asked for).
    /// Preloaded: every image, in pass 0.
    early: HashMap<(u32, u64), Pixels>,
    preloaded: bool,
    path: PathBuf,
}

impl Loaded {
    /// The image numbers of its frames (what [`Images`] reads).
    pub fn images(&self) -> HashSet<u64> {
        self.items
            .iter()
            .filter_map(|i| match i.payload {
                Payload::Frame { image, .. } => Some(image),
                Payload::Raw(_) => None,
            })
            .collect()
    }
}

impl Images {
    /// Opens the images numbered `wanted` of the recording at `path` (the one [`load`]
    /// indexed; opened once here and rewound for each pass, and every image's length
    /// is checked against its header when it is sent).
    pub fn open(
        path: &Path,
        wanted: HashSet<u64>,
        repeat: u32,
        mode: ImageMode,
        go_on: &mut dyn FnMut() -> bool,
    ) -> Result<Images> {
        let file =
            std::fs::File::open(path).with_context(|| format!("cannot read {}", path.display()))?;
        let mut images = Images {
            rx: None,
            early: HashMap::new(),
            preloaded: mode == ImageMode::Preload,
            path: path.to_path_buf(),
        };
        if mode == ImageMode::Preload {
            for (n, m) in stream(file, path)?.enumerate() {
                if !go_on() {
                    return Err(stopped(path));
                }
                let n = n as u64;
                // A read error ends the stream wherever it falls: said, not skipped.
                let m = m.with_context(|| format!("{}: message {n}", path.display()))?;
                if wanted.contains(&n) {
                    let px = decode_image(Ok(m), n, path)?;
                    images.early.insert((0, n), px);
                }
            }
            return Ok(images);
        }
        // No frame selected: no reader, and nothing to wait for.
        if wanted.is_empty() {
            return Ok(images);
        }
        let (tx, rx) = crossbeam_channel::bounded(IMAGES_AHEAD);
        let p = path.to_path_buf();
        std::thread::Builder::new()
            .name("mcap-images".into())
            .spawn(move || {
                // The replay runs under SCHED_FIFO on its core when asked to: reading
                // ahead must not hold that core against the stages.
                normal_priority();
                let mut file = file;
                for rep in 0..repeat {
                    let reader = match stream(file, &p) {
                        Ok(s) => s,
                        Err(e) => {
                            let _ = tx.send(Err(e));
                            return;
                        }
                    };
                    let mut reader = reader;
                    for (n, m) in reader.by_ref().enumerate() {
                        let n = n as u64;
                        // A read error ends the stream wherever it falls: said, not
                        // skipped (the rest of the pass would silently be missing).
                        if m.is_ok() && !wanted.contains(&n) {
                            continue;
                        }
                        let sent = match decode_image(m, n, &p) {
                            Ok(px) => tx.send(Ok((rep, n, px))),
                            Err(e) => tx.send(Err(e)),
                        };
                        // The replay is done with the images (or gone): stop reading.
                        if sent.is_err() {
                            return;
                        }
                    }
                    file = reader.into_inner().into_inner();
                }
            })?;
        images.rx = Some(rx);
        Ok(images)
    }

    /// Waits until the reader is ahead by its whole window (or done), so a replay's
    /// clock does not start behind its first images.
    pub fn prime(&mut self, go_on: &mut dyn FnMut() -> bool) -> Result<()> {
        let Some(rx) = &self.rx else {
            return Ok(());
        };
        while self.early.len() < IMAGES_AHEAD {
            match rx.recv_timeout(Duration::from_millis(100)) {
                Ok(r) => {
                    let (rep, n, px) = r?;
                    self.early.insert((rep, n), px);
                }
                Err(RecvTimeoutError::Timeout) => {
                    if !go_on() {
                        return Err(stopped(&self.path));
                    }
                }
                // Read to its end already.
                Err(RecvTimeoutError::Disconnected) => break,
            }
        }
        Ok(())
    }

    /// The pixels of image `image` in pass `rep`, waiting for the reader if it is not
    /// there yet; `go_on` is called every 100 ms meanwhile (the caller beats, and says
    /// whether to go on waiting).
    pub fn take(
        &mut self,
        rep: u32,
        image: u64,
        go_on: &mut dyn FnMut() -> bool,
    ) -> Result<Pixels> {
        if self.preloaded {
            return self
                .early
                .get(&(0, image))
                .cloned()
                .with_context(|| format!("{}: no image message {image}", self.path.display()));
        }
        if let Some(px) = self.early.remove(&(rep, image)) {
            return Ok(px);
        }
        let Some(rx) = &self.rx else {
            bail!("{}: no image reader", self.path.display());
        };
        loop {
            match rx.recv_timeout(Duration::from_millis(100)) {
                Ok(r) => {
                    let (r_rep, n, px) = r?;
                    if (r_rep, n) == (rep, image) {
                        return Ok(px);
                    }
                    self.early.insert((r_rep, n), px);
                }
                Err(RecvTimeoutError::Timeout) => {
                    if !go_on() {
                        return Err(stopped(&self.path));
                    }
                }
                Err(RecvTimeoutError::Disconnected) => bail!(
                    "{}: image message {image} (pass {rep}) was not read again",
                    self.path.display()
                ),
            }
        }
    }
}

/// Reading `path` was given up: a stop request or a signal.
fn stopped(path: &Path) -> anyhow::Error {
    anyhow::anyhow!(
        "{}: reading stopped (a stop request or a signal)",
        path.display()
    )
}

fn decode_image(
    m: mcap::McapResult<mcap::Message<'static>>,
    n: u64,
    path: &Path,
) -> Result<Pixels> {
    let m = m.with_context(|| format!("{}: image message {n}", path.display()))?;
    let img = foxglove::messages::RawImage::decode(&m.data[..])
        .with_context(|| format!("{}: image message {n}", path.display()))?;
    Ok(std::sync::Arc::new(img.data.to_vec()))
}

/// The calling thread back to SCHED_OTHER (a thread of a SCHED_FIFO process inherits
/// its class); failing that, it stays as it was.
fn normal_priority() {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: pid 0 is the calling thread; `param` outlives the call.
    unsafe {
        libc::sched_setscheduler(0, libc::SCHED_OTHER, &param);
    }
}

/// One camera's image of a pair: its header and pixels.
pub type Image = (FrameHeader, Vec<u8>);

/// The stereo pairs of a recording in order, decoded (for the one-process baseline of
/// `grasp bench pipeline`, which holds them all): frames whose partner is missing are
/// left out.
pub fn load_pairs(path: &Path) -> Result<Vec<[Image; 2]>> {
    let want = [
        topics::find(topics::CAMERA_LEFT).context("camera topic")?,
        topics::find(topics::CAMERA_RIGHT).context("camera topic")?,
    ];
    let loaded = load(path, &want, &mut || true)?;
    let wanted = loaded.images();
    // Streamed: taken in capture order, about the file's, so only the maps below hold
    // the pixels.
    let mut images = Images::open(path, wanted, 1, ImageMode::Stream, &mut || true)?;
    let mut left: HashMap<u64, Image> = HashMap::new();
    let mut right: HashMap<u64, Image> = HashMap::new();
    for it in loaded.items {
        if let Payload::Frame { header, image } = it.payload {
            let px = images.take(0, image, &mut || true)?;
            let pixels = std::sync::Arc::try_unwrap(px).unwrap_or_else(|shared| shared.to_vec());
            let side = if it.topic.name == topics::CAMERA_LEFT {
                &mut left
            } else {
                &mut right
            };
            side.insert(header.seq, (header, pixels));
        }
    }
    let mut seqs: Vec<u64> = left
        .keys()
        .filter(|s| right.contains_key(s))
        .copied()
        .collect();
    seqs.sort_unstable();
    Ok(seqs
        .into_iter()
        .filter_map(|s| Some([left.remove(&s)?, right.remove(&s)?]))
        .collect())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use messages::HeadState;

    fn head(seq: u64, log_ns: u64) -> Item {
        let hs = HeadState {
            seq,
            ..HeadState::default()
        };
        Item {
            topic: topics::find(topics::HEAD_STATE).unwrap(),
            log_ns,
            payload: Payload::Raw(layout::bytes_of(&hs).to_vec()),
        }
    }

    fn frame(cam: &str, seq: u64, log_ns: u64) -> Item {
        let header = FrameHeader {
            seq,
            ..FrameHeader::default()
        };
        Item {
            topic: topics::find(cam).unwrap(),
            log_ns,
            payload: Payload::Frame { header, image: 0 },
        }
    }

    fn order(items: &[Item]) -> Vec<(&str, u64)> {
        items
            .iter()
            .map(|i| match &i.payload {
                Payload::Frame { header, .. } => (i.topic.name, header.seq),
                Payload::Raw(_) => (i.topic.name, frame_seq(i).unwrap().unwrap()),
            })
            .collect()
    }

    /// A recording that began between pair 7's images and its head state: that head
    /// state goes, wherever it sorts before pair 8's; pair 8's and a later one numbered
    /// 7 (a camera that started again) stay.
    #[test]
    fn a_head_state_before_the_first_pair_and_numbered_below_it_is_dropped() {
        let (l, r, h) = (
            topics::CAMERA_LEFT,
            topics::CAMERA_RIGHT,
            topics::HEAD_STATE,
        );
        let mut items = vec![
            head(7, 1),
            frame(l, 8, 2),
            frame(r, 8, 2),
            head(8, 3),
            head(7, 4),
        ];
        assert_eq!(drop_leading_orphans(&mut items).unwrap(), 1);
        assert_eq!(order(&items), vec![(l, 8), (r, 8), (h, 8), (h, 7)]);
        // Sorted after pair 8's images (received late), still pair 7's.
        let mut items = vec![frame(l, 8, 2), frame(r, 8, 2), head(7, 2), head(8, 3)];
        assert_eq!(drop_leading_orphans(&mut items).unwrap(), 1);
        assert_eq!(order(&items), vec![(l, 8), (r, 8), (h, 8)]);
        // A head state sent before its own pair's images is that pair's: kept.
        let mut items = vec![head(8, 1), frame(l, 8, 2), frame(r, 8, 2)];
        assert_eq!(drop_leading_orphans(&mut items).unwrap(), 0);
        assert_eq!(items.len(), 3);
        // No frames selected (a replay of head states alone): nothing to judge by.
        let mut items = vec![head(3, 1), head(4, 2)];
        assert_eq!(drop_leading_orphans(&mut items).unwrap(), 0);
        assert_eq!(items.len(), 2);
    }
}
