//! Pairs left and right tracks of one target by frame sequence number. A side that does
//! not arrive within the timeout is reported missing, never guessed.

use messages::EllipseTrack;
use std::collections::BTreeMap;

// Both sides inline: a box would allocate once per frame and target, on the hot path.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Paired {
    Both(EllipseTrack, EllipseTrack),
    MissingLeft(EllipseTrack),
    MissingRight(EllipseTrack),
}

/// Most frames waiting for their other side; older ones are reported missing.
const MAX_PENDING: usize = 32;

/// A sequence number this far below the newest one reported is not a late side but a
/// source that started numbering again (a restarted camera, a second replay).
pub const RESTART_GAP: u64 = 300;

#[derive(Default)]
pub struct Pairer {
    pending: BTreeMap<u64, (Option<EllipseTrack>, Option<EllipseTrack>, u64)>,
    /// Highest sequence number already reported (paired or missing): a side arriving
    /// for it after all is dropped, not reported a second time.
    done_upto: Option<u64>,
}

impl Pairer {
    /// Adds a track (`left` says which side) received at `now_ns`; returns what is
    /// complete. A newer complete pair also flushes older incomplete frames as missing:
    /// frames arrive in order per side, so their other side will not come any more.
    pub fn push(&mut self, t: EllipseTrack, left: bool, now_ns: u64, out: &mut Vec<Paired>) {
        let seq = t.stamp.seq;
        if self.done_upto.is_some_and(|d| seq + RESTART_GAP < d) {
            // What waits belongs to the old numbering: report it, then start over.
            let old: Vec<u64> = self.pending.keys().copied().collect();
            for k in old {
                self.report(k, out);
            }
            self.done_upto = None;
        }
        if self.done_upto.is_some_and(|d| seq <= d) && !self.pending.contains_key(&seq) {
            return;
        }
        let e = self.pending.entry(seq).or_insert((None, None, now_ns));
        if left {
            e.0 = Some(t)
        } else {
            e.1 = Some(t)
        }
        if let (Some(l), Some(r)) = (e.0, e.1) {
            self.pending.remove(&seq);
            let older: Vec<u64> = self.pending.range(..seq).map(|(k, _)| *k).collect();
            for k in older {
                self.report(k, out);
            }
            out.push(Paired::Both(l, r));
            self.mark(seq);
        }
        while self.pending.len() > MAX_PENDING {
            if let Some(&k) = self.pending.keys().next() {
                self.report(k, out);
            }
        }
    }

    fn mark(&mut self, seq: u64) {
        self.done_upto = Some(self.done_upto.map_or(seq, |d| d.max(seq)));
    }

    fn report(&mut self, seq: u64, out: &mut Vec<Paired>) {
        if let Some(p) = self.pending.remove(&seq) {
            out.extend(incomplete(p));
        }
        self.mark(seq);
    }

    /// Reports frames whose other side is overdue.
    pub fn expire(&mut self, now_ns: u64, timeout_ns: u64, out: &mut Vec<Paired>) {
        let overdue: Vec<u64> = self
            .pending
            .iter()
            .filter(|(_, p)| now_ns.saturating_sub(p.2) >= timeout_ns)
            .map(|(k, _)| *k)
            .collect();
        for k in overdue {
            self.report(k, out);
        }
    }
}

fn incomplete(p: (Option<EllipseTrack>, Option<EllipseTrack>, u64)) -> Option<Paired> {
    match p {
        (Some(l), Some(r), _) => Some(Paired::Both(l, r)),
        (Some(l), None, _) => Some(Paired::MissingRight(l)),
        (None, Some(r), _) => Some(Paired::MissingLeft(r)),
        (None, None, _) => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(seq: u64) -> EllipseTrack {
        let mut e = EllipseTrack::default();
        e.stamp.seq = seq;
        e
    }

    #[test]
    fn pairs_by_sequence_and_reports_missing_sides() {
        let mut p = Pairer::default();
        let mut out = Vec::new();
        p.push(t(1), true, 0, &mut out);
        p.push(t(2), true, 10, &mut out);
        assert!(out.is_empty());
        p.push(t(2), false, 20, &mut out);
        // Frame 1's right side never came: reported missing, then the pair.
        assert_eq!(out.len(), 2);
        assert!(matches!(out[0], Paired::MissingRight(l) if l.stamp.seq == 1));
        assert!(matches!(out[1], Paired::Both(l, r) if l.stamp.seq == 2 && r.stamp.seq == 2));
        out.clear();
        p.push(t(3), false, 100, &mut out);
        p.expire(150, 100, &mut out);
        assert!(out.is_empty());
        p.expire(200, 100, &mut out);
        assert!(matches!(out[0], Paired::MissingLeft(r) if r.stamp.seq == 3));
        // Frame 3's left side turns up late: already reported, not reported again.
        out.clear();
        p.push(t(3), true, 210, &mut out);
        p.expire(1_000, 100, &mut out);
        assert!(out.is_empty(), "{out:?}");
    }

    #[test]
    fn a_source_that_numbers_again_from_zero_is_paired_again() {
        let mut p = Pairer::default();
        let mut out = Vec::new();
        for seq in 4990..5000 {
            p.push(t(seq), true, 0, &mut out);
            p.push(t(seq), false, 0, &mut out);
        }
        out.clear();
        // The camera restarted: its numbering begins again.
        p.push(t(0), true, 0, &mut out);
        p.push(t(0), false, 0, &mut out);
        assert!(
            matches!(out.as_slice(), [Paired::Both(l, _)] if l.stamp.seq == 0),
            "{out:?}"
        );
        // A merely late side (within the gap) is still dropped.
        out.clear();
        p.push(t(1), true, 0, &mut out);
        p.push(t(1), false, 0, &mut out);
        p.push(t(1), true, 0, &mut out);
        assert_eq!(out.len(), 1);
    }
}
