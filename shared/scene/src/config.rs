//! TOML scene files: raw serde structs, validation into the typed model, and errors that
//! name the file, the key path and the offending value.

use nalgebra::{Isometry3, Point3, Translation3, Unit, UnitQuaternion, Vector3};
use serde::Deserialize;
use toml::de::{DeTable, DeValue};

use crate::model::{
    Hand, Lighting, Marker, Noise, Object, Patch, Plane, Primitive, Rgb, Role, Scene, Shape,
    StripeAxis, Stripes,
};

/// A scene file could not be used. Every variant names the file it came from.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SceneError {
    #[error("{origin}:{line}:{column}: TOML syntax error: {message}")]
    Syntax {
        origin: String,
        line: usize,
        column: usize,
        message: String,
    },
    /// A key is unknown, missing, of the wrong type or out of range.
    #[error("{origin}:{line}: `{path}` = {value}: {message}")]
    Key {
        origin: String,
        /// 1-based line of the key (0 when it has none, e.g. a missing top-level table).
        line: usize,
        /// Dotted path with array indices, e.g. `objects[2].size`.
        path: String,
        /// The value as written in the file, or `<missing>`.
        value: String,
        message: String,
    },
}

fn default_background() -> Rgb {
    [60, 60, 64]
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawScene {
    #[serde(default = "default_background")]
    background_color: Rgb,
    #[serde(default)]
    lighting: RawLighting,
    #[serde(default)]
    noise: RawNoise,
    #[serde(default)]
    planes: Vec<RawPlane>,
    objects: Vec<RawObject>,
    #[serde(default)]
    hand: Option<RawHand>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields, default)]
struct RawLighting {
    to_light: [f64; 3],
    diffuse: f64,
    ambient: f64,
}

impl Default for RawLighting {
    fn default() -> Self {
        Self {
            to_light: [0.3, -0.5, 1.0],
            diffuse: 0.7,
            ambient: 0.3,
        }
    }
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
struct RawNoise {
    std_dn: f64,
    seed: u64,
}

#[derive(Deserialize, Clone, Copy)]
#[serde(rename_all = "lowercase")]
enum RawShape {
    Box,
    Cylinder,
    Ellipsoid,
}

#[derive(Deserialize, Clone, Copy)]
#[serde(rename_all = "lowercase")]
enum RawRole {
    Target,
    Distractor,
    Clutter,
}

#[derive(Deserialize, Clone, Copy)]
#[serde(rename_all = "lowercase")]
enum RawAxis {
    U,
    V,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawObject {
    #[serde(default)]
    name: Option<String>,
    role: RawRole,
    shape: RawShape,
    size: [f64; 3],
    position: [f64; 3],
    #[serde(default)]
    rpy_deg: [f64; 3],
    color: Rgb,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawHand {
    shape: RawShape,
    size: [f64; 3],
    #[serde(default)]
    position: [f64; 3],
    #[serde(default)]
    rpy_deg: [f64; 3],
    color: Rgb,
    /// Calibration markers carried with the hand (none by default).
    #[serde(default)]
    markers: Vec<RawMarker>,
}

/// A calibration marker: a ball of `diameter_m` at `position` in the hand's frame, or
/// with `grid` a plate of such balls centred there.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMarker {
    position: [f64; 3],
    diameter_m: f64,
    color: Rgb,
    #[serde(default)]
    grid: Option<geometry::grid::PlateSpec>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawStripes {
    along: RawAxis,
    width: f64,
    colors: Vec<Rgb>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPatch {
    center: [f64; 2],
    size: [f64; 2],
    color: Rgb,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPlane {
    #[serde(default)]
    name: Option<String>,
    point: [f64; 3],
    normal: [f64; 3],
    u_axis: [f64; 3],
    #[serde(default)]
    size: Option<[f64; 2]>,
    color: Rgb,
    #[serde(default)]
    stripes: Option<RawStripes>,
    #[serde(default)]
    patches: Vec<RawPatch>,
}

#[derive(Debug, Clone, PartialEq, Eq)]
enum Seg {
    Key(String),
    Index(usize),
}

fn format_path(path: &[Seg]) -> String {
    let mut s = String::new();
    for seg in path {
        match seg {
            Seg::Key(k) => {
                if !s.is_empty() {
                    s.push('.');
                }
                s.push_str(k);
            }
            Seg::Index(i) => s.push_str(&format!("[{i}]")),
        }
    }
    s
}

/// A validation failure before the file text has been consulted for the value and line.
struct Invalid {
    path: Vec<Seg>,
    message: String,
}

fn key(base: &[Seg], k: &str) -> Vec<Seg> {
    let mut p = base.to_vec();
    p.push(Seg::Key(k.to_owned()));
    p
}

fn index(base: &[Seg], i: usize) -> Vec<Seg> {
    let mut p = base.to_vec();
    p.push(Seg::Index(i));
    p
}

fn invalid(path: Vec<Seg>, message: impl Into<String>) -> Invalid {
    Invalid {
        path,
        message: message.into(),
    }
}

fn finite<const N: usize>(v: &[f64; N], path: &[Seg], k: &str) -> Result<(), Invalid> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(invalid(key(path, k), "values must be finite"))
    }
}

fn positive<const N: usize>(v: &[f64; N], path: &[Seg], k: &str) -> Result<(), Invalid> {
    if v.iter().all(|x| x.is_finite() && *x > 0.0) {
        Ok(())
    } else {
        Err(invalid(
            key(path, k),
            "every component must be > 0 (metres)",
        ))
    }
}

fn unit(v: &[f64; 3], path: &[Seg], k: &str) -> Result<Unit<Vector3<f64>>, Invalid> {
    finite(v, path, k)?;
    let v = Vector3::from(*v);
    if v.norm() < 1e-9 {
        return Err(invalid(key(path, k), "direction must be non-zero"));
    }
    Ok(Unit::new_normalize(v))
}

fn pose(position: &[f64; 3], rpy_deg: &[f64; 3], path: &[Seg]) -> Result<Isometry3<f64>, Invalid> {
    finite(position, path, "position")?;
    finite(rpy_deg, path, "rpy_deg")?;
    let [r, p, y] = rpy_deg.map(f64::to_radians);
    Ok(Isometry3::from_parts(
        Translation3::from(Vector3::from(*position)),
        UnitQuaternion::from_euler_angles(r, p, y),
    ))
}

fn shape(s: RawShape) -> Shape {
    match s {
        RawShape::Box => Shape::Box,
        RawShape::Cylinder => Shape::Cylinder,
        RawShape::Ellipsoid => Shape::Ellipsoid,
    }
}

/// `planes[i]`, checked: its axes made orthonormal, its stripes and patches in range.
fn plane(i: usize, p: RawPlane) -> Result<Plane, Invalid> {
    let root: &[Seg] = &[];
    let pp = index(&key(root, "planes"), i);
    finite(&p.point, &pp, "point")?;
    let normal = unit(&p.normal, &pp, "normal")?;
    let u_raw = unit(&p.u_axis, &pp, "u_axis")?;
    // Project u into the plane so users need not make it exactly orthogonal.
    let u_in = u_raw.into_inner() - normal.into_inner() * u_raw.dot(&normal);
    if u_in.norm() < 1e-3 {
        return Err(invalid(
            key(&pp, "u_axis"),
            "must not be parallel to `normal`",
        ));
    }
    let u_axis = Unit::new_normalize(u_in);
    let v_axis = Unit::new_normalize(normal.cross(&u_axis));
    if let Some(s) = &p.size {
        positive(s, &pp, "size")?;
    }
    let stripes = match p.stripes {
        None => None,
        Some(s) => {
            let sp = key(&pp, "stripes");
            if !(s.width.is_finite() && s.width > 0.0) {
                return Err(invalid(key(&sp, "width"), "must be > 0 (metres)"));
            }
            if s.colors.is_empty() || s.colors.len() > crate::render::MAX_STRIPES {
                return Err(invalid(
                    key(&sp, "colors"),
                    format!("needs 1 to {} colours", crate::render::MAX_STRIPES),
                ));
            }
            Some(Stripes {
                along: match s.along {
                    RawAxis::U => StripeAxis::U,
                    RawAxis::V => StripeAxis::V,
                },
                width: s.width,
                colors: s.colors,
            })
        }
    };
    if p.patches.len() > crate::render::MAX_PATCHES {
        return Err(invalid(
            key(&pp, "patches"),
            format!("at most {} patches per plane", crate::render::MAX_PATCHES),
        ));
    }
    let mut patches = Vec::with_capacity(p.patches.len());
    for (j, q) in p.patches.iter().enumerate() {
        let qp = index(&key(&pp, "patches"), j);
        finite(&q.center, &qp, "center")?;
        positive(&q.size, &qp, "size")?;
        patches.push(Patch {
            center: q.center,
            size: q.size,
            color: q.color,
        });
    }
    Ok(Plane {
        name: p.name.unwrap_or_else(|| format!("plane{i}")),
        point: Point3::from(p.point),
        normal,
        u_axis,
        v_axis,
        size: p.size,
        color: p.color,
        stripes,
        patches,
    })
}

fn validate(raw: RawScene) -> Result<Scene, Invalid> {
    let root: &[Seg] = &[];
    let lp = key(root, "lighting");
    let to_light = unit(&raw.lighting.to_light, &lp, "to_light")?;
    for (k, v) in [
        ("diffuse", raw.lighting.diffuse),
        ("ambient", raw.lighting.ambient),
    ] {
        if !(v.is_finite() && (0.0..=4.0).contains(&v)) {
            return Err(invalid(key(&lp, k), "must be within [0, 4]"));
        }
    }
    let np = key(root, "noise");
    if !(raw.noise.std_dn.is_finite() && (0.0..=40.0).contains(&raw.noise.std_dn)) {
        return Err(invalid(key(&np, "std_dn"), "must be within [0, 40] DN"));
    }

    if raw.planes.len() > crate::render::MAX_PLANES {
        return Err(invalid(
            key(root, "planes"),
            format!("at most {} planes", crate::render::MAX_PLANES),
        ));
    }
    let mut planes = Vec::with_capacity(raw.planes.len());
    for (i, p) in raw.planes.into_iter().enumerate() {
        planes.push(plane(i, p)?);
    }

    let mut objects = Vec::with_capacity(raw.objects.len());
    let mut target_at: Option<usize> = None;
    for (i, o) in raw.objects.into_iter().enumerate() {
        let op = index(&key(root, "objects"), i);
        positive(&o.size, &op, "size")?;
        let role = match o.role {
            RawRole::Target => {
                if let Some(first) = target_at {
                    return Err(invalid(
                        key(&op, "role"),
                        format!("a second target (objects[{first}] is already the target)"),
                    ));
                }
                target_at = Some(i);
                Role::Target
            }
            RawRole::Distractor => Role::Distractor,
            RawRole::Clutter => Role::Clutter,
        };
        objects.push(Object {
            name: o.name.unwrap_or_else(|| format!("object{i}")),
            role,
            primitive: Primitive {
                shape: shape(o.shape),
                size: Vector3::from(o.size),
                color: o.color,
            },
            world_from_object: pose(&o.position, &o.rpy_deg, &op)?,
        });
    }
    if target_at.is_none() {
        return Err(invalid(
            key(root, "objects"),
            "exactly one object must have role = \"target\"",
        ));
    }

    let hand = match raw.hand {
        None => None,
        Some(h) => {
            let hp = key(root, "hand");
            positive(&h.size, &hp, "size")?;
            let mut markers = Vec::with_capacity(h.markers.len());
            for (i, m) in h.markers.iter().enumerate() {
                let mp = index(&key(&hp, "markers"), i);
                finite(&m.position, &mp, "position")?;
                positive(&[m.diameter_m], &mp, "diameter_m")?;
                for at in marker_layout(m, &mp)? {
                    markers.push(Marker {
                        hand_from_marker: at,
                        primitive: Primitive {
                            shape: Shape::Ellipsoid,
                            size: Vector3::repeat(m.diameter_m),
                            color: m.color,
                        },
                    });
                }
            }
            Some(Hand {
                primitive: Primitive {
                    shape: shape(h.shape),
                    size: Vector3::from(h.size),
                    color: h.color,
                },
                tool_from_hand: pose(&h.position, &h.rpy_deg, &hp)?,
                markers,
            })
        }
    };

    Ok(Scene {
        background: raw.background_color,
        lighting: Lighting {
            to_light,
            diffuse: raw.lighting.diffuse,
            ambient: raw.lighting.ambient,
        },
        noise: Noise {
            std_dn: raw.noise.std_dn,
            seed: raw.noise.seed,
        },
        planes,
        objects,
        hand,
    })
}

/// 1-based (line, column) of a byte offset.
fn line_col(text: &str, pos: usize) -> (usize, usize) {
    let pos = pos.min(text.len());
    let before = &text[..pos];
    let line = before.matches('\n').count() + 1;
    let col = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, col)
}

fn contains(span: &std::ops::Range<usize>, pos: usize) -> bool {
    span.contains(&pos) || (span.is_empty() && span.start == pos)
}

/// Deepest key, value or array element whose span holds `pos`. Containers are searched even
/// when their own span does not hold `pos`: an `[[array]]` element spans only its header.
fn locate(value: &DeValue<'_>, pos: usize, path: &mut Vec<Seg>, best: &mut Option<Vec<Seg>>) {
    let consider = |path: &Vec<Seg>, span: &std::ops::Range<usize>, best: &mut Option<Vec<Seg>>| {
        if contains(span, pos) && best.as_ref().is_none_or(|b| b.len() <= path.len()) {
            *best = Some(path.clone());
        }
    };
    match value {
        DeValue::Table(t) => {
            for (k, v) in t.iter() {
                path.push(Seg::Key(k.get_ref().to_string()));
                consider(path, &k.span(), best);
                consider(path, &v.span(), best);
                locate(v.get_ref(), pos, path, best);
                path.pop();
            }
        }
        DeValue::Array(a) => {
            for (i, e) in a.iter().enumerate() {
                path.push(Seg::Index(i));
                consider(path, &e.span(), best);
                locate(e.get_ref(), pos, path, best);
                path.pop();
            }
        }
        _ => {}
    }
}

/// Span of the value at `path` (or of the array element / table header).
fn span_of(table: &DeTable<'_>, path: &[Seg]) -> Option<std::ops::Range<usize>> {
    let (first, rest) = path.split_first()?;
    let Seg::Key(k) = first else { return None };
    let v = table.get(k.as_str())?;
    let mut cur = v;
    for seg in rest {
        cur = match (seg, cur.get_ref()) {
            (Seg::Key(k), DeValue::Table(t)) => t.get(k.as_str())?,
            (Seg::Index(i), DeValue::Array(a)) => a.get(*i)?,
            _ => return None,
        };
    }
    Some(cur.span())
}

fn snippet(text: &str, span: std::ops::Range<usize>) -> String {
    let s = text.get(span).unwrap_or("").trim();
    let mut out: String = s.chars().take(60).collect();
    if s.chars().count() > 60 {
        out.push('…');
    }
    out.replace('\n', " ")
}

/// Field named in serde's "missing field `x`" message.
fn missing_field(message: &str) -> Option<&str> {
    let rest = message.strip_prefix("missing field `")?;
    rest.split('`').next()
}

impl Scene {
    /// Parses and validates a scene. `origin` (usually the file path) is only used to name
    /// the source in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Scene, SceneError> {
        let doc = match DeTable::parse(text) {
            Ok(d) => d,
            Err(e) => {
                let (line, column) = line_col(text, e.span().map_or(0, |s| s.start));
                return Err(SceneError::Syntax {
                    origin: origin.to_owned(),
                    line,
                    column,
                    message: e.message().to_owned(),
                });
            }
        };
        let raw: RawScene = match toml::from_str(text) {
            Ok(r) => r,
            Err(e) => {
                let pos = e.span().map_or(0, |s| s.start);
                let mut best = None;
                // An empty span means the document itself (e.g. a missing top-level key).
                if e.span().is_some_and(|s| !s.is_empty()) {
                    let root = DeValue::Table(doc.get_ref().clone());
                    locate(&root, pos, &mut Vec::new(), &mut best);
                }
                let mut path = best.unwrap_or_default();
                let value = match missing_field(e.message()) {
                    Some(f) => {
                        path.push(Seg::Key(f.to_owned()));
                        "<missing>".to_owned()
                    }
                    None => e.span().map_or_else(String::new, |s| snippet(text, s)),
                };
                let line = if e.span().is_some_and(|s| !s.is_empty()) {
                    line_col(text, pos).0
                } else {
                    0
                };
                return Err(SceneError::Key {
                    origin: origin.to_owned(),
                    line,
                    path: format_path(&path),
                    value,
                    message: e.message().to_owned(),
                });
            }
        };
        validate(raw).map_err(|inv| {
            let span = span_of(doc.get_ref(), &inv.path);
            SceneError::Key {
                origin: origin.to_owned(),
                line: span.clone().map_or(0, |s| line_col(text, s.start).0),
                path: format_path(&inv.path),
                value: span.map_or_else(|| "<default>".to_owned(), |s| snippet(text, s)),
                message: inv.message,
            }
        })
    }
}

#[cfg(test)]
mod tests;

/// Where a `markers` entry's balls are: its position, or its grid plate's dots (the
/// balls may not touch).
fn marker_layout(m: &RawMarker, path: &[Seg]) -> Result<Vec<Vector3<f64>>, Invalid> {
    let centre = Vector3::from(m.position);
    let Some(g) = &m.grid else {
        return Ok(vec![centre]);
    };
    let gp = key(path, "grid");
    if g.pitch_m <= m.diameter_m {
        return Err(invalid(
            key(&gp, "pitch_m"),
            format!("must exceed the balls' diameter_m ({})", m.diameter_m),
        ));
    }
    g.layout(centre)
        .map_err(|(k, why)| invalid(key(&gp, k), why))
}
