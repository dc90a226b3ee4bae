//! When a replay sends what: a pure schedule over a recording's messages (in capture
//! order), its repeats and its pacing. The replay command walks it and does the waiting
//! and the sending; the unit tests walk it with no bus and no clock.

use std::ops::Range;
use std::time::Duration;

/// How long before a pair's time its images are copied into their buffers, at least
/// (the one-process baseline of `grasp bench pipeline` stages its copies the same way).
pub const STAGE_LEAD: Duration = Duration::from_millis(2);

/// The lead for the next pair: [`STAGE_LEAD`], or twice the last copy if that took
/// longer (large images, a slow host), so a pair is not sent late for its copy.
pub fn stage_lead(last_copy: Duration) -> Duration {
    STAGE_LEAD.max(last_copy * 2)
}

/// A frame whose sequence number falls this far below the last pair's starts a new
/// pair: its source numbered again from zero (a camera restart inside the recording).
pub const RESTART_GAP: u64 = stages::reconstruct::pairing::RESTART_GAP;

/// One message of the recording as the schedule sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Key {
    /// An image of a stereo pair, numbered `seq`.
    Frame { seq: u64, log_ns: u64 },
    /// Anything else (head state, ground truth, …), at its recorded time.
    Other { log_ns: u64 },
}

impl Key {
    fn log_ns(&self) -> u64 {
        match *self {
            Key::Frame { log_ns, .. } | Key::Other { log_ns } => log_ns,
        }
    }
}

/// How pairs are paced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pacing {
    /// Pairs per second; `None`: the recorded timing (unless `consumers`).
    pub rate: Option<f64>,
    /// Each pair waits until the consumers answered the previous one (with a rate,
    /// whichever comes later).
    pub consumers: bool,
}

/// When a step is due.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Due {
    /// As soon as the step before it is done.
    Now,
    /// This long after the replay started.
    At(Duration),
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Step {
    /// Message `item`, sent as recorded; `seq_offset` is added to sequence numbers that
    /// count frames (repeat `rep`).
    Message {
        item: usize,
        rep: u32,
        seq_offset: u64,
        due: Due,
    },
    /// The images `items` of one stereo pair (one sequence number), announced together
    /// as pair `seq` (the recorded number plus `seq_offset`). `answer`: wait first until
    /// the consumers answered pair `answer`.
    Pair {
        items: Range<usize>,
        rep: u32,
        seq: u64,
        seq_offset: u64,
        new_pair: bool,
        due: Due,
        answer: Option<u64>,
    },
}

/// The replay's steps, in order, over `repeat` passes of the recording.
#[derive(Debug, Clone)]
pub struct Schedule {
    keys: Vec<Key>,
    pacing: Pacing,
    repeat: u32,
    max_pairs: Option<u64>,
    t0: u64,
    span: u64,
    pair_gap: u64,
    max_seq: u64,
    rep: u32,
    idx: usize,
    pairs: u64,
    current: Option<u64>,
    done: bool,
}

impl Schedule {
    /// `keys` in the order they are sent (capture order: a pair's images adjacent).
    pub fn new(keys: Vec<Key>, pacing: Pacing, repeat: u32, max_pairs: Option<u64>) -> Schedule {
        let t0 = keys.first().map_or(0, Key::log_ns);
        let span = keys.last().map_or(0, |k| k.log_ns() - t0);
        let frames = keys
            .iter()
            .filter(|k| matches!(k, Key::Frame { .. }))
            .count() as u64;
        // A repeat starts one pair period after the last message of the one before.
        let pair_gap = if frames > 2 {
            span / (frames / 2).max(1)
        } else {
            33_000_000
        };
        let max_seq = keys
            .iter()
            .filter_map(|k| match k {
                Key::Frame { seq, .. } => Some(*seq),
                Key::Other { .. } => None,
            })
            .max()
            .unwrap_or(0);
        Schedule {
            done: keys.is_empty() || repeat == 0,
            keys,
            pacing,
            repeat,
            max_pairs,
            t0,
            span,
            pair_gap,
            max_seq,
            rep: 0,
            idx: 0,
            pairs: 0,
            current: None,
        }
    }

    /// Pairs scheduled so far.
    pub fn pairs(&self) -> u64 {
        self.pairs
    }

    /// The number of the last pair scheduled.
    pub fn last_pair(&self) -> Option<u64> {
        self.current
    }

    fn recorded(&self, log_ns: u64) -> Due {
        let time_off = u64::from(self.rep) * (self.span + self.pair_gap);
        Due::At(Duration::from_nanos(log_ns - self.t0 + time_off))
    }
}

impl Iterator for Schedule {
    type Item = Step;

    fn next(&mut self) -> Option<Step> {
        if self.done {
            return None;
        }
        if self.idx >= self.keys.len() {
            self.rep += 1;
            self.idx = 0;
            if self.rep >= self.repeat {
                self.done = true;
                return None;
            }
        }
        let seq_offset = u64::from(self.rep) * (self.max_seq + 1);
        let (rep, idx) = (self.rep, self.idx);
        let (frame_seq, log_ns) = match self.keys[idx] {
            Key::Other { log_ns } => {
                self.idx += 1;
                // At their recorded time, or right after the pair they came with.
                let due = match self.pacing {
                    Pacing {
                        rate: None,
                        consumers: false,
                    } => self.recorded(log_ns),
                    _ => Due::Now,
                };
                return Some(Step::Message {
                    item: idx,
                    rep,
                    seq_offset,
                    due,
                });
            }
            Key::Frame { seq, log_ns } => (seq, log_ns),
        };
        // The pair: this image and the next ones of the same number (in capture order
        // they are adjacent).
        let mut end = idx + 1;
        while matches!(self.keys.get(end), Some(Key::Frame { seq, .. }) if *seq == frame_seq) {
            end += 1;
        }
        let seq = frame_seq + seq_offset;
        let new_pair = self
            .current
            .is_none_or(|c| seq > c || seq + RESTART_GAP < c);
        if new_pair && self.max_pairs.is_some_and(|m| self.pairs >= m) {
            self.done = true;
            return None;
        }
        let due = match self.pacing.rate {
            Some(r) if new_pair => Due::At(Duration::from_secs_f64(self.pairs as f64 / r)),
            Some(_) => Due::Now,
            // As fast as the consumers allow: no clock, only their answers.
            None if self.pacing.consumers => Due::Now,
            None => self.recorded(log_ns),
        };
        let answer = if new_pair && self.pacing.consumers {
            self.current
        } else {
            None
        };
        if new_pair {
            self.current = Some(seq);
            self.pairs += 1;
        }
        self.idx = end;
        Some(Step::Pair {
            items: idx..end,
            rep,
            seq,
            seq_offset,
            new_pair,
            due,
            answer,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    /// Three pairs 33 ms apart, each with a head state after its images.
    fn three_pairs() -> Vec<Key> {
        (0..3)
            .flat_map(|s| {
                let t = 100 * MS + s * 33 * MS;
                [
                    Key::Frame { seq: s, log_ns: t },
                    Key::Frame { seq: s, log_ns: t },
                    Key::Other { log_ns: t + MS },
                ]
            })
            .collect()
    }

    const RECORDED: Pacing = Pacing {
        rate: None,
        consumers: false,
    };

    #[test]
    fn recorded_timing_repeats_with_rising_numbers_one_pair_period_apart() {
        let steps: Vec<Step> = Schedule::new(three_pairs(), RECORDED, 2, None).collect();
        assert_eq!(steps.len(), 12);
        assert_eq!(
            steps[0],
            Step::Pair {
                items: 0..2,
                rep: 0,
                seq: 0,
                seq_offset: 0,
                new_pair: true,
                due: Due::At(Duration::ZERO),
                answer: None,
            }
        );
        assert_eq!(
            steps[1],
            Step::Message {
                item: 2,
                rep: 0,
                seq_offset: 0,
                due: Due::At(Duration::from_millis(1)),
            }
        );
        // The second pass: numbered after the first's last pair, starting one pair
        // period (the recording's 67 ms span over its 3 pairs, 22 ms) after its end.
        let Step::Pair { seq, due, rep, .. } = &steps[6] else {
            panic!("{:?}", steps[6])
        };
        assert_eq!((*seq, *rep), (3, 1));
        assert_eq!(*due, Due::At(Duration::from_nanos(67 * MS + 67 * MS / 3)));
    }

    #[test]
    fn a_rate_paces_new_pairs_and_the_rest_follows_at_once() {
        let p = Pacing {
            rate: Some(10.0),
            consumers: false,
        };
        let dues: Vec<Due> = Schedule::new(three_pairs(), p, 1, None)
            .map(|s| match s {
                Step::Pair { due, .. } | Step::Message { due, .. } => due,
            })
            .collect();
        let at = |ms| Due::At(Duration::from_millis(ms));
        assert_eq!(
            dues,
            [at(0), Due::Now, at(100), Due::Now, at(200), Due::Now]
        );
    }

    #[test]
    fn paced_by_consumers_each_pair_waits_for_the_answer_to_the_one_before() {
        let p = Pacing {
            rate: None,
            consumers: true,
        };
        let answers: Vec<Option<u64>> = Schedule::new(three_pairs(), p, 2, None)
            .filter_map(|s| match s {
                Step::Pair { answer, due, .. } => {
                    assert_eq!(due, Due::Now);
                    Some(answer)
                }
                Step::Message { .. } => None,
            })
            .collect();
        assert_eq!(answers, [None, Some(0), Some(1), Some(2), Some(3), Some(4)]);
    }

    #[test]
    fn max_pairs_stops_before_the_next_pair_and_counts_across_repeats() {
        let mut s = Schedule::new(three_pairs(), RECORDED, 3, Some(4));
        let pairs = s
            .by_ref()
            .filter(|s| matches!(s, Step::Pair { .. }))
            .count();
        assert_eq!((pairs, s.pairs(), s.last_pair()), (4, 4, Some(3)));
    }

    #[test]
    fn a_camera_that_numbered_again_from_zero_starts_new_pairs() {
        let keys = vec![
            Key::Frame {
                seq: 5000,
                log_ns: 0,
            },
            Key::Frame {
                seq: 5001,
                log_ns: 33 * MS,
            },
            // A late image of an older pair is sent, but is no new pair.
            Key::Frame {
                seq: 5000,
                log_ns: 40 * MS,
            },
            Key::Frame {
                seq: 0,
                log_ns: 66 * MS,
            },
        ];
        let new: Vec<bool> = Schedule::new(keys, RECORDED, 1, None)
            .map(|s| match s {
                Step::Pair { new_pair, .. } => new_pair,
                Step::Message { .. } => unreachable!(),
            })
            .collect();
        assert_eq!(new, [true, true, false, true]);
    }
}
