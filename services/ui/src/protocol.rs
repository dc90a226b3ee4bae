//! What the page may send, and how it is checked: every message is parsed into one of
//! these with unknown fields refused, then its numbers are checked (finite, counts,
//! ranges) before anything acts on it. A message that fails either check gets an
//! error on the page and moves nothing.

use messages::MAX_SPEC_CORNERS;
use serde::Deserialize;

/// Longest text message read from a page (bytes); longer ones are refused unread.
pub const MAX_MESSAGE_BYTES: usize = 64 * 1024;

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "type", rename_all = "kebab-case", deny_unknown_fields)]
pub enum FromPage {
    /// Turn one camera's unit by whole jog steps (-3..=3 each).
    Jog {
        camera: Camera,
        pan_steps: i32,
        tilt_steps: i32,
    },
    /// Triangulate the outlines and answer with residuals; moves nothing.
    Check(Outline),
    /// The other image's corners proposed from this one's, along the epipolar lines.
    Propose {
        from: Camera,
        corners: Vec<[f64; 2]>,
    },
    /// Grasp the outlined face across the edge.
    Grasp(Outline),
    /// Stop the grasp under way: the arm holds.
    Cancel {},
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Camera {
    Left,
    Right,
}

impl Camera {
    pub fn index(self) -> usize {
        match self {
            Camera::Left => 0,
            Camera::Right => 1,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Outline {
    /// A box's face (a polygon, `edge` across which the fingers close) or a round one
    /// (a cylinder's cap: four handles per image, the ends of its ellipse's conjugate
    /// diameters; any closing line).
    #[serde(default)]
    pub shape: Shape,
    pub left: Vec<[f64; 2]>,
    pub right: Vec<[f64; 2]>,
    pub edge: usize,
    /// The page's number for this request, echoed in the answer.
    #[serde(default)]
    pub id: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Shape {
    #[default]
    Box,
    Circle,
}

/// Parses and checks one message from the page; the error is what the page shows.
pub fn parse(text: &str, image: (u32, u32)) -> Result<FromPage, String> {
    if text.len() > MAX_MESSAGE_BYTES {
        return Err(format!(
            "message of {} bytes refused: at most {MAX_MESSAGE_BYTES}",
            text.len()
        ));
    }
    let m: FromPage = serde_json::from_str(text).map_err(|e| format!("bad message: {e}"))?;
    match &m {
        FromPage::Jog {
            pan_steps,
            tilt_steps,
            ..
        } => {
            if pan_steps.abs() > 3 || tilt_steps.abs() > 3 {
                return Err(format!(
                    "jog of {pan_steps} / {tilt_steps} steps refused: at most 3 at a time"
                ));
            }
        }
        FromPage::Check(o) | FromPage::Grasp(o) => {
            corners("left", &o.left, image)?;
            corners("right", &o.right, image)?;
            if o.left.len() != o.right.len() {
                return Err(format!(
                    "{} corners in the left outline, {} in the right",
                    o.left.len(),
                    o.right.len()
                ));
            }
            if o.shape == Shape::Circle && o.left.len() != 4 {
                return Err(format!(
                    "a circle wire-frame has 4 handles per image, got {}",
                    o.left.len()
                ));
            }
            if o.edge >= o.left.len() {
                return Err(format!(
                    "edge {} does not exist: the outline has {} edges",
                    o.edge,
                    o.left.len()
                ));
            }
        }
        FromPage::Propose { corners: c, .. } => corners("given", c, image)?,
        FromPage::Cancel {} => {}
    }
    Ok(m)
}

fn corners(which: &str, c: &[[f64; 2]], (w, h): (u32, u32)) -> Result<(), String> {
    if !(3..=MAX_SPEC_CORNERS).contains(&c.len()) {
        return Err(format!(
            "the {which} outline has {} corners: 3 to {MAX_SPEC_CORNERS}",
            c.len()
        ));
    }
    for (i, p) in c.iter().enumerate() {
        let inside = p[0].is_finite()
            && p[1].is_finite()
            && (0.0..f64::from(w)).contains(&p[0])
            && (0.0..f64::from(h)).contains(&p[1]);
        if !inside {
            return Err(format!(
                "corner {i} of the {which} outline at ({}, {}) is outside the {w} x {h} image",
                p[0], p[1]
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    const IMG: (u32, u32) = (640, 480);

    #[test]
    fn good_messages_parse() {
        let m = parse(
            r#"{"type":"grasp","left":[[1,2],[30,2],[30,40]],"right":[[1,2],[30,2],[30,40]],"edge":2}"#,
            IMG,
        )
        .unwrap();
        assert!(matches!(m, FromPage::Grasp(Outline { edge: 2, .. })));
        let m = parse(
            r#"{"type":"jog","camera":"left","pan_steps":1,"tilt_steps":0}"#,
            IMG,
        );
        assert!(matches!(
            m,
            Ok(FromPage::Jog {
                camera: Camera::Left,
                ..
            })
        ));
        assert_eq!(parse(r#"{"type":"cancel"}"#, IMG), Ok(FromPage::Cancel {}));
    }

    #[test]
    fn hostile_messages_are_refused_with_what_is_wrong() {
        let cases = [
            (
                r#"{"type":"grasp","left":"x","right":[],"edge":0}"#,
                "bad message",
            ),
            (
                r#"{"type":"grasp","left":[[NaN,1]],"right":[],"edge":0}"#,
                "bad message",
            ),
            (r#"{"type":"launch"}"#, "bad message"),
            (r#"{"type":"cancel","also":1}"#, "bad message"),
            (
                r#"{"type":"check","left":[[1,2],[3,4],[5,6]],"right":[[1,2],[3,4],[5,600]],"edge":0}"#,
                "corner 2 of the right outline at (5, 600) is outside",
            ),
            (
                r#"{"type":"check","left":[[1,2],[3,4],[5,6]],"right":[[1,2],[3,4],[5,6]],"edge":3}"#,
                "edge 3 does not exist",
            ),
            (
                r#"{"type":"jog","camera":"left","pan_steps":50,"tilt_steps":0}"#,
                "at most 3",
            ),
            (
                r#"{"type":"jog","camera":"middle","pan_steps":1,"tilt_steps":0}"#,
                "bad message",
            ),
            ("not json", "bad message"),
        ];
        for (text, want) in cases {
            let e = parse(text, IMG).unwrap_err();
            assert!(e.contains(want), "{text}: {e}");
        }
        let many: Vec<String> = (0..40).map(|i| format!("[{i},1]")).collect();
        let text = format!(
            r#"{{"type":"check","left":[{0}],"right":[{0}],"edge":0}}"#,
            many.join(",")
        );
        assert!(parse(&text, IMG).unwrap_err().contains("40 corners"));
        let huge = format!(
            r#"{{"type":"cancel","x":"{}"}}"#,
            "a".repeat(MAX_MESSAGE_BYTES)
        );
        assert!(parse(&huge, IMG).unwrap_err().contains("bytes refused"));
    }
}
