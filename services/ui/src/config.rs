//! `config/ui.toml`: where the page is served, who may use it, how the views are sent.

use anyhow::{Context, Result, bail};
use serde::Deserialize;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Raw {
    /// "127.0.0.1:8470". Another address than loopback needs `token`.
    listen: String,
    #[serde(default)]
    token: Option<String>,
    /// The believed head, its lens and the support plane: the reconstructor's config,
    /// relative to this file.
    head_config: String,
    /// The views: at most this many frames per second per camera, JPEG quality 1..=100.
    view_fps: f64,
    jpeg_quality: u8,
    /// One jog click turns a unit by this much (deg).
    jog_step_deg: f64,
}

#[derive(Debug, Clone)]
pub struct Config {
    pub listen: SocketAddr,
    pub token: Option<String>,
    pub head_config: PathBuf,
    pub view_fps: f64,
    pub jpeg_quality: u8,
    pub jog_step_deg: f64,
}

impl Config {
    pub fn load(path: &Path) -> Result<Config> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read the UI config {}", path.display()))?;
        Self::parse(&text, path)
    }

    pub fn parse(text: &str, path: &Path) -> Result<Config> {
        let f = path.display();
        let raw: Raw = toml::from_str(text).with_context(|| format!("{f}"))?;
        let listen: SocketAddr = raw
            .listen
            .parse()
            .with_context(|| format!("{f}: listen = {:?}: expected IP:PORT", raw.listen))?;
        let token = raw.token.filter(|t| !t.is_empty());
        if !listen.ip().is_loopback() && token.as_ref().is_none_or(|t| t.len() < 16) {
            bail!(
                "{f}: listen = {listen} is reachable from other machines: set token (16 characters or more)"
            );
        }
        if !(raw.view_fps.is_finite() && raw.view_fps > 0.0 && raw.view_fps <= 60.0) {
            bail!("{f}: view_fps = {}: must be in (0, 60]", raw.view_fps);
        }
        if !(1..=100).contains(&raw.jpeg_quality) {
            bail!("{f}: jpeg_quality = {}: must be 1..=100", raw.jpeg_quality);
        }
        if !(raw.jog_step_deg.is_finite() && raw.jog_step_deg > 0.0 && raw.jog_step_deg <= 10.0) {
            bail!(
                "{f}: jog_step_deg = {}: must be in (0, 10]",
                raw.jog_step_deg
            );
        }
        let base = path.parent().unwrap_or(Path::new("."));
        Ok(Config {
            listen,
            token,
            head_config: base.join(raw.head_config),
            view_fps: raw.view_fps,
            jpeg_quality: raw.jpeg_quality,
            jog_step_deg: raw.jog_step_deg,
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    const OK: &str = "listen = \"127.0.0.1:8470\"\nhead_config = \"reconstructor.toml\"\nview_fps = 15.0\njpeg_quality = 80\njog_step_deg = 2.0\n";

    #[test]
    fn a_loopback_config_needs_no_token_and_another_address_does() {
        let c = Config::parse(OK, Path::new("config/ui.toml")).unwrap();
        assert!(c.token.is_none());
        assert_eq!(c.head_config, Path::new("config/reconstructor.toml"));
        let open = OK.replace("127.0.0.1", "0.0.0.0");
        let e = Config::parse(&open, Path::new("ui.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("listen = 0.0.0.0:8470 is reachable"), "{e}");
        let with = format!("{open}token = \"0123456789abcdef\"\n");
        assert!(Config::parse(&with, Path::new("ui.toml")).is_ok());
        let bad = OK.replace("80", "0");
        let e = Config::parse(&bad, Path::new("ui.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("jpeg_quality = 0"), "{e}");
    }
}
