//! When a replay sends what.

use std::time::Duration;

/// How long before a pair's time its images are copied into their buffers, at least
/// (the one-process baseline of `grasp bench pipeline` stages its copies the same way).
pub const STAGE_LEAD: Duration = Duration::from_millis(2);

/// The lead for the next pair: [`STAGE_LEAD`], or twice the last copy if that took
/// longer (large images, a slow host), so a pair is not sent late for its copy.
pub fn stage_lead(last_copy: Duration) -> Duration {
    STAGE_LEAD.max(last_copy * 2)
}
