//! `grasp recover IN OUT.mcap`: saves the complete messages of a recording that was cut
//! short into a whole MCAP file. A recorder that is killed (SIGKILL, the supervisor's
//! last stop step, a hung-process kill, a power cut) or runs out of disk leaves
//! `OUT.mcap.part` without its summary and footer, and with its last chunk half
//! written; every chunk before that one is intact, and this is how it is kept.
//!
//! Never writes over a file and never changes IN: the result goes to
//! `OUT.recover.part` and is renamed to OUT once finished, as the recorder does.

use anyhow::{Context, Result, bail};
use std::collections::BTreeMap;
use std::io::{BufReader, BufWriter, Read, Seek, Write};
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
pub struct RecoverArgs {
    /// The recording cut short (e.g. `rec.mcap.part`, left by a recorder that was killed).
    pub input: PathBuf,
    /// Where the complete messages go: a new file, never overwritten.
    pub out: PathBuf,
    /// Chunk compression of OUT.
    #[arg(long, value_enum, default_value_t = crate::layout::Compression::Lz4)]
    pub compression: crate::layout::Compression,
}

/// What a scan of a recording kept.
#[derive(Debug, Default, PartialEq)]
pub struct Salvaged {
    /// Complete messages copied, per topic.
    pub per_topic: BTreeMap<String, u64>,
    /// Why the scan stopped before the end of a whole file: the reader's error at the
    /// first record that is cut short or damaged. `None`: IN was whole.
    pub cut_at: Option<String>,
}

impl Salvaged {
    pub fn messages(&self) -> u64 {
        self.per_topic.values().sum()
    }
}

/// Copies every message of `src` that reads whole into `w`, in file order, with its
/// channel and schema, up to the first record that does not read. `src` is read a
/// chunk at a time: memory follows the largest chunk, not the recording.
pub fn salvage<R: Read, W: Write + Seek>(mut src: R, w: &mut mcap::Writer<W>) -> Result<Salvaged> {
    let mut magic = [0u8; 8];
    let n = if src.read_exact(&mut magic).is_ok() {
        8
    } else {
        0
    };
    crate::layout::check_magic(&magic[..n])?;
    let mut out = Salvaged::default();
    // The magic is read already: the reader starts behind it.
    let opts = crate::reader::read_options().with_skip_start_magic(true);
    for m in mcap::io::MessageReader::new_with_options(src, opts) {
        match m {
            Ok(m) => {
                w.write(&m)?;
                *out.per_topic.entry(m.channel.topic.clone()).or_default() += 1;
            }
            Err(e) => {
                out.cut_at = Some(e.to_string());
                break;
            }
        }
    }
    Ok(out)
}

pub fn run(a: &RecoverArgs) -> Result<()> {
    let compression = a.compression.mcap();
    if a.out.exists() {
        bail!(
            "{} exists: recover writes a new file and never replaces one",
            a.out.display()
        );
    }
    if same_file(&a.input, &a.out) {
        bail!("{}: IN and OUT are the same file", a.out.display());
    }
    let input = std::fs::File::open(&a.input)
        .with_context(|| format!("cannot read {}", a.input.display()))?;
    // Not `OUT.part`: that is the natural IN (`grasp recover rec.mcap.part rec.mcap`).
    let mut part = a.out.clone().into_os_string();
    part.push(".recover.part");
    let part = PathBuf::from(part);
    let file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&part)
        .with_context(|| {
            format!(
                "cannot create {} (left by an unfinished recover or recording?)",
                part.display()
            )
        })?;
    let result = (|| -> Result<Salvaged> {
        let mut w = mcap::WriteOptions::new()
            .compression(compression)
            .profile("")
            .library("stereograsp recover")
            .create(BufWriter::with_capacity(4 << 20, file))?;
        let s = salvage(BufReader::with_capacity(1 << 20, input), &mut w)?;
        w.finish()?;
        Ok(s)
    })();
    let s = match result {
        Ok(s) if s.messages() > 0 => s,
        Ok(s) => {
            let _ = std::fs::remove_file(&part);
            bail!(
                "{}: no complete message to recover{}",
                a.input.display(),
                s.cut_at.map(|e| format!(" ({e})")).unwrap_or_default()
            );
        }
        Err(e) => {
            let _ = std::fs::remove_file(&part);
            return Err(e.context(format!("cannot recover {}", a.input.display())));
        }
    };
    if let Err(e) = crate::place::move_into_place(&part, &a.out, false) {
        // Nothing is lost by removing it: IN still holds every message.
        let _ = std::fs::remove_file(&part);
        return Err(e.context(format!("{} is unchanged", a.input.display())));
    }
    match &s.cut_at {
        Some(e) => println!(
            "{}: cut short ({e}); {} complete messages saved to {}",
            a.input.display(),
            s.messages(),
            a.out.display()
        ),
        None => println!(
            "{} was whole: all {} messages copied to {}",
            a.input.display(),
            s.messages(),
            a.out.display()
        ),
    }
    for (topic, n) in &s.per_topic {
        println!("  {topic:<32} {n:>8}");
    }
    Ok(())
}

fn same_file(a: &Path, b: &Path) -> bool {
    match (std::fs::canonicalize(a), std::fs::canonicalize(b)) {
        (Ok(x), Ok(y)) => x == y,
        _ => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::borrow::Cow;
    use std::io::Cursor;
    use std::sync::Arc;

    /// A whole recording of `n` messages on two topics, in chunks of about `chunk`
    /// bytes, each message 1 KiB.
    fn recording(n: u64, chunk: u64) -> Vec<u8> {
        let schema = Some(Arc::new(mcap::Schema {
            id: 1,
            name: "stereograsp::Test".into(),
            encoding: "raw".into(),
            data: Cow::Borrowed(b"bytes"),
        }));
        let chans: Vec<Arc<mcap::Channel>> = ["stereograsp/a", "stereograsp/b"]
            .iter()
            .enumerate()
            .map(|(i, t)| {
                Arc::new(mcap::Channel {
                    id: i as u16 + 1,
                    topic: t.to_string(),
                    schema: schema.clone(),
                    message_encoding: "raw".into(),
                    metadata: BTreeMap::from([("about".into(), format!("topic {i}"))]),
                })
            })
            .collect();
        let mut buf = Cursor::new(Vec::new());
        {
            let mut w = mcap::WriteOptions::new()
                .chunk_size(Some(chunk))
                .compression(None)
                .create(&mut buf)
                .unwrap();
            for s in 0..n {
                w.write(&mcap::Message {
                    channel: chans[(s % 2) as usize].clone(),
                    sequence: s as u32,
                    log_time: 1_000 + s,
                    publish_time: 1_000 + s,
                    data: Cow::Owned(vec![s as u8; 1024]),
                })
                .unwrap();
            }
            w.finish().unwrap();
        }
        buf.into_inner()
    }

    fn recover(buf: &[u8]) -> (Salvaged, Vec<mcap::Message<'static>>) {
        let mut out = Cursor::new(Vec::new());
        let s = {
            let mut w = mcap::WriteOptions::new().create(&mut out).unwrap();
            let s = salvage(buf, &mut w).unwrap();
            w.finish().unwrap();
            s
        };
        let bytes = out.into_inner();
        // The result is a whole file: its summary reads, and so does every message.
        assert!(mcap::Summary::read(&bytes).unwrap().is_some());
        let msgs = mcap::MessageStream::new(&bytes)
            .unwrap()
            .collect::<Result<Vec<_>, _>>()
            .unwrap();
        (s, msgs)
    }

    #[test]
    fn a_recording_cut_short_keeps_every_chunk_before_the_cut() {
        let whole = recording(200, 16 * 1024);
        // Cut in the middle of the file, as a killed recorder leaves it: no footer,
        // no summary, the last chunk half written.
        let cut = &whole[..whole.len() * 3 / 5];
        assert!(mcap::MessageStream::new(cut).unwrap().any(|m| m.is_err()));
        let (s, msgs) = recover(cut);
        assert!(s.cut_at.is_some(), "{s:?}");
        let n = s.messages();
        assert!((80..200).contains(&n), "{n} of 200 recovered");
        assert_eq!(msgs.len() as u64, n);
        // In order, none skipped, each with its data, channel and schema.
        for (i, m) in msgs.iter().enumerate() {
            assert_eq!(m.sequence, i as u32);
            assert_eq!(m.log_time, 1_000 + i as u64);
            assert_eq!(&m.data[..], &vec![i as u8; 1024][..]);
            assert_eq!(m.channel.metadata["about"], format!("topic {}", i % 2));
            assert_eq!(m.channel.schema.as_ref().unwrap().name, "stereograsp::Test");
        }
        assert_eq!(s.per_topic["stereograsp/a"], n.div_ceil(2));
    }

    #[test]
    fn a_whole_recording_is_copied_whole() {
        let whole = recording(50, 16 * 1024);
        let (s, msgs) = recover(&whole);
        assert_eq!(s.cut_at, None);
        assert_eq!((s.messages(), msgs.len()), (50, 50));
    }

    #[test]
    fn a_file_that_is_not_mcap_is_refused() {
        let mut out = Cursor::new(Vec::new());
        let mut w = mcap::WriteOptions::new().create(&mut out).unwrap();
        let e = salvage(&b"PNG and not MCAP"[..], &mut w).unwrap_err();
        assert!(e.to_string().contains("not an MCAP file"), "{e}");
    }
}
