//! `grasp run --trace OUT.json`: each child writes its own Chrome-trace file on the
//! shared monotonic clock; this merges them into one document with a track per
//! process, for chrome://tracing or ui.perfetto.dev.

use anyhow::{Context, Result};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The folder the children write into, beside `out`.
pub fn parts_dir(out: &Path) -> PathBuf {
    let mut s = out.as_os_str().to_owned();
    s.push(".parts");
    PathBuf::from(s)
}

/// Merges every `*.trace.json` of `dir` into `out` and removes `dir`. Lines that do not
/// parse (a process killed mid-write) are dropped and counted. Returns (files, events,
/// dropped lines).
pub fn merge(dir: &Path, out: &Path) -> Result<(usize, usize, usize)> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("no trace parts in {}", dir.display()))?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.to_string_lossy().ends_with(".trace.json"))
        .collect();
    files.sort();
    let mut w = std::io::BufWriter::new(
        std::fs::File::create(out).with_context(|| format!("cannot create {}", out.display()))?,
    );
    write!(w, "{{\"displayTimeUnit\":\"ms\",\"traceEvents\":[")?;
    let (mut events, mut bad) = (0usize, 0usize);
    for f in &files {
        let text =
            std::fs::read_to_string(f).with_context(|| format!("cannot read {}", f.display()))?;
        for line in text.lines() {
            let line = line.trim().trim_end_matches(',');
            if line.is_empty() || line == "[" || line == "]" {
                continue;
            }
            if serde_json::from_str::<serde_json::Value>(line).is_err() {
                bad += 1;
                continue;
            }
            if events > 0 {
                w.write_all(b",\n")?;
            }
            w.write_all(line.as_bytes())?;
            events += 1;
        }
    }
    writeln!(w, "]}}")?;
    w.flush()?;
    std::fs::remove_dir_all(dir).with_context(|| format!("cannot remove {}", dir.display()))?;
    Ok((files.len(), events, bad))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parts_merge_into_one_document_and_torn_lines_are_dropped() {
        let base = std::env::temp_dir().join(format!("sg-merge-{}", std::process::id()));
        let out = base.join("run.json");
        let dir = parts_dir(&out);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(
            dir.join("a.trace.json"),
            "[\n{\"ph\":\"M\",\"name\":\"process_name\",\"pid\":1,\"tid\":0,\"args\":{\"name\":\"a\"}},\n{\"ph\":\"X\",\"name\":\"track\",\"ts\":1.0,\"dur\":2.0,\"pid\":1,\"tid\":1},\n",
        )
        .unwrap();
        std::fs::write(
            dir.join("b.trace.json"),
            "[\n{\"ph\":\"X\",\"name\":\"servo_step\",\"ts\":3.0,\"dur\":1.0,\"pid\":2,\"tid\":2},\n{\"ph\":\"X\",\"na",
        )
        .unwrap();
        let (files, events, bad) = merge(&dir, &out).unwrap();
        assert_eq!((files, events, bad), (2, 3, 1));
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
        assert_eq!(v["traceEvents"].as_array().unwrap().len(), 3);
        assert!(!dir.exists());
        let _ = std::fs::remove_dir_all(&base);
    }
}
