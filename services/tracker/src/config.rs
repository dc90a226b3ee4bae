//! Reads the tracker config and a model's reference image; the rules are in
//! `stages::tracker_config`.

use anyhow::{Context, Result};
pub use stages::tracker_config::Loaded;
use std::path::Path;

pub fn load(path: &Path, target: &str) -> Result<Loaded> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read tracker config {}", path.display()))?;
    Ok(stages::tracker_config::parse(
        &text, path, target, &read_rgb,
    )?)
}

/// Any image the `image` crate reads, as packed RGB8.
pub fn read_rgb(p: &Path) -> Result<stages::tracker_config::RgbImage, String> {
    let img = image::open(p).map_err(|e| e.to_string())?.to_rgb8();
    let (w, h) = (img.width() as usize, img.height() as usize);
    Ok((img.into_raw(), w, h))
}
