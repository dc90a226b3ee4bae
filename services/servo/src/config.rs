//! Reads the servo config; the rules are in `stages::servo_config`.

use anyhow::{Context, Result};
pub use stages::servo_config::Config;
use std::path::Path;

pub fn load(path: &Path) -> Result<Config> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read servo config {}", path.display()))?;
    Ok(stages::servo_config::parse(&text, path)?)
}
