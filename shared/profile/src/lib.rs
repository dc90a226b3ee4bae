//! Latency and CPU profiles of a running pipeline, computed from what the messages
//! carry: each arm command holds its frame's capture time and the publish time of every
//! stage before it ([`messages::StageTimes`]), so one subscriber at the end of the chain
//! sees the whole path.
//!
//! What it is: HDR histograms per span ([`LatencyProfile`]), their serialisable
//! [`LatencyReport`], a parser for Linux `/proc/<pid>/stat` lines ([`ProcStat`]) and
//! a dependency-free SVG plot of the latency distributions ([`svg::percentile_plot`]).
//! What it is not: no bus, no file or `/proc` reads, no clock — callers pass text and
//! times in (the monitor, `grasp profile` and `grasp bench pipeline` are the shells).

pub mod cpu;
pub mod latency;
pub mod svg;

pub use cpu::{ProcStat, ProcStatError};
pub use latency::{LatencyProfile, LatencyReport, Span, SpanStats};
