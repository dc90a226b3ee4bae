//! The bridge's config (TOML): this host's name, the Zenoh endpoints, and the topics
//! exported and imported. Validated at start-up; every error names the file and key.

use anyhow::{Context, Result, bail};
use messages::topics::{self, Topic};
use serde::Deserialize;
use std::path::Path;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Raw {
    host: String,
    zenoh: RawZenoh,
    #[serde(default)]
    export: RawTopics,
    #[serde(default)]
    import: RawImport,
    #[serde(default)]
    clock: RawClock,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawZenoh {
    /// Prefix of every key: two runs with different namespaces never mix.
    namespace: String,
    #[serde(default)]
    listen: Vec<String>,
    #[serde(default)]
    connect: Vec<String>,
    /// Needed by `tls/HOST:PORT` endpoints.
    tls: Option<RawTls>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTls {
    root_ca: String,
    certificate: String,
    private_key: String,
    #[serde(default = "yes")]
    mutual: bool,
}

fn yes() -> bool {
    true
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTopics {
    #[serde(default)]
    topics: Vec<String>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawImport {
    #[serde(default)]
    topics: Vec<String>,
    max_age_ms: Option<f64>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawClock {
    ping_period_ms: Option<f64>,
}

/// TLS on the link (PEM files, paths as given, relative to the working directory): the
/// CA that signed the peer's certificate, this host's certificate and key, and whether
/// the listening side also demands the connecting side's certificate (mutual TLS).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Tls {
    pub root_ca: String,
    pub certificate: String,
    pub private_key: String,
    pub mutual: bool,
}

/// The validated config.
#[derive(Debug, Clone)]
pub struct BridgeConfig {
    pub host: String,
    pub namespace: String,
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    /// With `tls/` endpoints; none with `tcp/` ones.
    pub tls: Option<Tls>,
    pub export: Vec<&'static Topic>,
    pub import: Vec<&'static Topic>,
    /// An imported message older than this (its send time on the local clock) is
    /// dropped and counted, never delivered late.
    pub max_age_ns: u64,
    pub ping_period_ms: u64,
}

pub fn load(path: &Path) -> Result<BridgeConfig> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read bridge config {}", path.display()))?;
    parse(&text).with_context(|| format!("bridge config {}", path.display()))
}

fn key_part(key: &str, s: &str) -> Result<()> {
    if s.is_empty()
        || s.starts_with('/')
        || s.ends_with('/')
        || s.contains("//")
        || s.chars()
            .any(|c| matches!(c, '*' | '$' | '#' | '?') || c.is_whitespace())
    {
        bail!("{key} = {s:?}: must be a non-empty Zenoh key part without * $ # ? or spaces");
    }
    Ok(())
}

/// The endpoints' scheme, all `tcp/` or all `tls/`, and the TLS files the latter need
/// (each must be a readable file).
fn tls(z: &RawZenoh) -> Result<Option<Tls>> {
    let mut schemes = Vec::new();
    for (key, eps) in [("zenoh.listen", &z.listen), ("zenoh.connect", &z.connect)] {
        for e in eps {
            let scheme = e.split_once('/').map_or("", |(s, _)| s);
            if scheme != "tcp" && scheme != "tls" {
                bail!("{key}: endpoint {e:?} is not tcp/HOST:PORT or tls/HOST:PORT");
            }
            schemes.push(scheme);
        }
    }
    let secure = schemes.contains(&"tls");
    if secure && schemes.contains(&"tcp") {
        bail!("zenoh: endpoints mix tcp/ and tls/; use one (tls/ everywhere to encrypt)");
    }
    match (&z.tls, secure) {
        (None, false) => Ok(None),
        (Some(_), false) => bail!("zenoh.tls is given but the endpoints are tcp/: make them tls/"),
        (None, true) => bail!(
            "zenoh: tls/ endpoints need a [zenoh.tls] section (root_ca, certificate, private_key)"
        ),
        (Some(t), true) => {
            for (key, path) in [
                ("zenoh.tls.root_ca", &t.root_ca),
                ("zenoh.tls.certificate", &t.certificate),
                ("zenoh.tls.private_key", &t.private_key),
            ] {
                std::fs::File::open(path)
                    .with_context(|| format!("{key} = {path:?}: cannot open it"))?;
                if !Path::new(path).is_file() {
                    bail!("{key} = {path:?}: not a file");
                }
            }
            Ok(Some(Tls {
                root_ca: t.root_ca.clone(),
                certificate: t.certificate.clone(),
                private_key: t.private_key.clone(),
                mutual: t.mutual,
            }))
        }
    }
}

fn resolve(key: &str, names: &[String]) -> Result<Vec<&'static Topic>> {
    let mut out: Vec<&'static Topic> = Vec::new();
    for n in names {
        let t = topics::find(n).with_context(|| {
            let known: Vec<&str> = topics::ALL.iter().map(|t| t.name).collect();
            format!("{key}: unknown topic {n:?}; known: {}", known.join(", "))
        })?;
        if t.name == topics::CONTROL || t.name == topics::HEALTH {
            bail!("{key}: {n:?} is a supervisor channel, local to each host");
        }
        if t.name == topics::BRIDGE_STATUS {
            bail!("{key}: {n:?} is each bridge's own status, local to its host");
        }
        if out.iter().any(|o| o.name == t.name) {
            bail!("{key}: {n:?} is listed twice");
        }
        out.push(t);
    }
    Ok(out)
}

pub fn parse(text: &str) -> Result<BridgeConfig> {
    let raw: Raw = toml::from_str(text)?;
    key_part("host", &raw.host)?;
    if raw.host.len() > 16 {
        bail!("host = {:?}: at most 16 bytes", raw.host);
    }
    if raw.host.contains('/') {
        bail!("host = {:?}: one key part, no '/'", raw.host);
    }
    key_part("zenoh.namespace", &raw.zenoh.namespace)?;
    if raw.zenoh.listen.is_empty() && raw.zenoh.connect.is_empty() {
        bail!("zenoh: give listen or connect endpoints (multicast scouting is off)");
    }
    let tls = tls(&raw.zenoh)?;
    let export = resolve("export.topics", &raw.export.topics)?;
    let import = resolve("import.topics", &raw.import.topics)?;
    if let Some(t) = import
        .iter()
        .find(|t| export.iter().any(|e| e.name == t.name))
    {
        bail!(
            "{}: both exported and imported; a topic has one publishing host",
            t.name
        );
    }
    if export.is_empty() && import.is_empty() {
        bail!("export.topics and import.topics are both empty: nothing to bridge");
    }
    let max_age_ms = raw.import.max_age_ms.unwrap_or(200.0);
    if !(max_age_ms > 0.0 && max_age_ms.is_finite()) {
        bail!("import.max_age_ms = {max_age_ms}: must be a positive number of ms");
    }
    let ping = raw.clock.ping_period_ms.unwrap_or(200.0);
    if !(10.0..=60_000.0).contains(&ping) {
        bail!("clock.ping_period_ms = {ping}: must be 10..=60000 ms");
    }
    Ok(BridgeConfig {
        host: raw.host,
        namespace: raw.zenoh.namespace,
        listen: raw.zenoh.listen,
        connect: raw.zenoh.connect,
        tls,
        export,
        import,
        max_age_ns: (max_age_ms * 1e6) as u64,
        ping_period_ms: ping as u64,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
host = "a"
[zenoh]
namespace = "sg-test"
listen = ["tcp/127.0.0.1:7447"]
[export]
topics = ["camera/left", "camera/right"]
[import]
topics = ["track/left/object"]
max_age_ms = 150
"#;

    #[test]
    fn a_good_config_and_bad_ones_named() {
        let c = parse(GOOD).unwrap();
        assert_eq!(c.export.len(), 2);
        assert_eq!(c.import[0].name, topics::TRACK_LEFT_OBJECT);
        assert_eq!(c.max_age_ns, 150_000_000);
        let bad =
            |from: &str, to: &str| format!("{:#}", parse(&GOOD.replace(from, to)).unwrap_err());
        assert!(bad("\"track/left/object\"", "\"track/middle\"").contains("track/middle"));
        assert!(bad("\"track/left/object\"", "\"camera/left\"").contains("both exported"));
        assert!(bad("tcp/127.0.0.1:7447", "udp/1.2.3.4:5").contains("zenoh.listen"));
        assert!(bad("tcp/127.0.0.1:7447", "tls/127.0.0.1:7447").contains("[zenoh.tls]"));
        assert!(
            bad("[export]", "[zenoh.tls]\nroot_ca = \"/no/ca.pem\"\ncertificate = \"c\"\nprivate_key = \"k\"\n[export]")
                .contains("make them tls/")
        );
        let tls = GOOD
            .replace("tcp/127.0.0.1:7447", "tls/127.0.0.1:7447")
            .replace("[export]", "[zenoh.tls]\nroot_ca = \"/no/ca.pem\"\ncertificate = \"c\"\nprivate_key = \"k\"\n[export]");
        let e = format!("{:#}", parse(&tls).unwrap_err());
        assert!(e.contains("zenoh.tls.root_ca = \"/no/ca.pem\""), "{e}");
        assert!(bad("\"sg-test\"", "\"a/*\"").contains("zenoh.namespace"));
        assert!(bad("max_age_ms = 150", "max_age_ms = -1").contains("max_age_ms"));
        assert!(bad("\"track/left/object\"", "\"control\"").contains("control"));
        assert!(bad("\"track/left/object\"", "\"bridge/status\"").contains("own status"));
        assert!(bad("listen = [\"tcp/127.0.0.1:7447\"]", "").contains("endpoints"));
        assert!(bad("host = \"a\"", "host = \"a\"\nport = 1").contains("port"));
        assert!(bad("host = \"a\"", "host = \"a-very-long-host-name\"").contains("16 bytes"));
    }
}
