//! Recordings: the MCAP layout of bus messages ([`layout`]), the file being written
//! ([`writer`]) behind the recorder's writer thread ([`spool`]), reading one back
//! ([`reader`]), a cut-short one made whole ([`recover`]), the final rename
//! ([`place`]) and the replay's pacing ([`schedule`]). No bus in it: the recorder's
//! and the replay's ports are the `grasp` command's.

pub mod layout;
pub mod place;
pub mod reader;
pub mod recover;
pub mod schedule;
pub mod spool;
pub mod writer;
