use super::*;

const MINIMAL: &str = r#"
[[objects]]
role = "target"
shape = "box"
size = [0.14, 0.03, 0.03]
position = [0.0, 1.3, -0.3]
color = [255, 100, 20]

[[objects]]
name = "d1"
role = "distractor"
shape = "cylinder"
size = [0.05, 0.05, 0.1]
position = [0.3, 1.5, -0.3]
color = [230, 60, 30]

[[objects]]
role = "clutter"
shape = "ellipsoid"
size = [0.05, 0.05, 0.05]
position = [-0.3, 1.5, -0.3]
color = [20, 200, 30]
"#;

fn key_err(text: &str) -> (String, String, String, usize) {
    match Scene::from_toml_str(text, "scenes/test.toml") {
        Err(SceneError::Key {
            origin,
            path,
            value,
            line,
            message,
        }) => {
            assert_eq!(origin, "scenes/test.toml");
            (path, value, message, line)
        }
        other => panic!("expected a key error, got {other:?}"),
    }
}

#[test]
fn minimal_scene_parses_with_defaults() {
    let s = Scene::from_toml_str(MINIMAL, "m").expect("valid");
    assert_eq!(s.objects.len(), 3);
    assert_eq!(s.objects[0].name, "object0");
    assert_eq!(s.objects[1].name, "d1");
    assert_eq!(s.noise.std_dn, 0.0);
    assert_eq!(s.background, default_background());
    assert!(s.hand.is_none());
    let t = s.target_truth().expect("target");
    assert!((t.axis.into_inner() - Vector3::x()).norm() < 1e-12);
    assert_eq!(t.length, 0.14);
}

#[test]
fn unknown_key_is_named_with_its_path() {
    let text = MINIMAL.replace("name = \"d1\"", "colr = [1, 2, 3]");
    let (path, value, message, line) = key_err(&text);
    assert_eq!(path, "objects[1].colr");
    assert_eq!(value, "colr");
    assert!(message.contains("unknown field"), "{message}");
    assert_eq!(line, 10);
    let e = Scene::from_toml_str(&text, "scenes/test.toml").expect_err("bad");
    let shown = e.to_string();
    assert!(
        shown.contains("scenes/test.toml") && shown.contains("objects[1].colr"),
        "{shown}"
    );
}

#[test]
fn wrong_type_names_key_and_value() {
    let text = MINIMAL.replace("size = [0.05, 0.05, 0.1]", "size = [0.05, \"wide\", 0.1]");
    let (path, value, message, _) = key_err(&text);
    assert_eq!(path, "objects[1].size[1]");
    assert_eq!(value, "\"wide\"");
    assert!(message.contains("invalid type"), "{message}");
    // A colour component out of the u8 range.
    let text = MINIMAL.replace("[20, 200, 30]", "[20, 300, 30]");
    let (path, value, _, _) = key_err(&text);
    assert_eq!(
        (path.as_str(), value.as_str()),
        ("objects[2].color[1]", "300")
    );
    // An unknown enum value.
    let text = MINIMAL.replace("shape = \"ellipsoid\"", "shape = \"sphere\"");
    let (path, value, _, _) = key_err(&text);
    assert_eq!(
        (path.as_str(), value.as_str()),
        ("objects[2].shape", "\"sphere\"")
    );
}

#[test]
fn negative_size_is_rejected_with_its_value() {
    let text = MINIMAL.replace("size = [0.05, 0.05, 0.05]", "size = [0.05, -0.05, 0.05]");
    let (path, value, message, line) = key_err(&text);
    assert_eq!(path, "objects[2].size");
    assert_eq!(value, "[0.05, -0.05, 0.05]");
    assert!(message.contains("> 0"), "{message}");
    assert_eq!(line, 20);
}

#[test]
fn missing_field_is_named() {
    let text = MINIMAL.replace("position = [0.3, 1.5, -0.3]\n", "");
    let (path, value, message, _) = key_err(&text);
    assert_eq!(path, "objects[1].position");
    assert_eq!(value, "<missing>");
    assert!(message.contains("missing field"), "{message}");
    let (path, _, _, _) = key_err("[lighting]\nambient = 0.2\n");
    assert_eq!(path, "objects");
}

#[test]
fn semantic_errors_name_their_keys() {
    let two_targets = MINIMAL.replace("role = \"distractor\"", "role = \"target\"");
    assert_eq!(key_err(&two_targets).0, "objects[1].role");
    let no_target = MINIMAL.replace("role = \"target\"", "role = \"clutter\"");
    assert_eq!(key_err(&no_target).0, "objects");
    let plane = format!(
        "{MINIMAL}\n[[planes]]\npoint = [0, 0, 0]\nnormal = [0, 0, 1]\nu_axis = [0, 0, 2]\ncolor = [1, 2, 3]\n"
    );
    let (path, value, _, _) = key_err(&plane);
    assert_eq!(
        (path.as_str(), value.as_str()),
        ("planes[0].u_axis", "[0, 0, 2]")
    );
    let noise = format!("[noise]\nstd_dn = -1.0\n{MINIMAL}");
    assert_eq!(key_err(&noise).0, "noise.std_dn");
    let patch = format!(
        "{MINIMAL}\n[[planes]]\npoint = [0, 0, 0]\nnormal = [0, 0, 1]\nu_axis = [1, 0, 0]\ncolor = [1, 2, 3]\n[[planes.patches]]\ncenter = [0, 0]\nsize = [0.1, 0.0]\ncolor = [1, 1, 1]\n"
    );
    assert_eq!(key_err(&patch).0, "planes[0].patches[0].size");
}

#[test]
fn syntax_error_gives_line() {
    match Scene::from_toml_str("[[objects]]\nrole = \n", "x.toml") {
        Err(SceneError::Syntax { origin, line, .. }) => {
            assert_eq!(origin, "x.toml");
            assert_eq!(line, 2);
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn rpy_and_plane_axes() {
    let text = MINIMAL.replace(
        "position = [0.0, 1.3, -0.3]",
        "position = [0.0, 1.3, -0.3]\nrpy_deg = [0, 0, 90]",
    ) + "\n[[planes]]\npoint = [0, 2, 0]\nnormal = [0, -1, 0]\nu_axis = [1, 0.2, 0]\ncolor = [1, 2, 3]\n";
    let s = Scene::from_toml_str(&text, "m").expect("valid");
    let t = s.target_truth().expect("target");
    assert!((t.axis.into_inner() - Vector3::y()).norm() < 1e-12);
    let p = &s.planes[0];
    assert!(p.u_axis.dot(&p.normal).abs() < 1e-12);
    assert!((p.u_axis.into_inner() - Vector3::x()).norm() < 1e-12);
    // v = n × u: with n toward the head, v points up.
    assert!((p.v_axis.into_inner() - Vector3::z()).norm() < 1e-12);
}

#[test]
fn hand_markers_parse_and_a_bad_diameter_is_named() {
    let hand = "\n[hand]\nshape = \"cylinder\"\nsize = [0.035, 0.035, 0.14]\ncolor = [30, 90, 230]\nmarkers = [{ position = [0.0, 0.03, 0.0], diameter_m = 0.02, color = [235, 30, 225] }]\n";
    let s = Scene::from_toml_str(&format!("{MINIMAL}{hand}"), "m").expect("valid");
    let tool = nalgebra::Isometry3::translation(0.1, 1.0, 0.0);
    let at = s.marker_positions(&tool);
    assert_eq!(at.len(), 1);
    assert!((at[0] - Point3::new(0.1, 1.03, 0.0)).norm() < 1e-12);
    let text = format!(
        "{MINIMAL}{}",
        hand.replace("diameter_m = 0.02", "diameter_m = 0.0")
    );
    let (path, _, message, _) = key_err(&text);
    assert_eq!(path, "hand.markers[0].diameter_m");
    assert!(message.contains("> 0"), "{message}");
}

#[test]
fn a_marker_grid_plate_is_its_rows_times_cols_balls_and_a_crowded_one_is_named() {
    let hand = "\n[hand]\nshape = \"cylinder\"\nsize = [0.035, 0.035, 0.14]\ncolor = [30, 90, 230]\nmarkers = [{ position = [0.0, 0.03, 0.0], diameter_m = 0.01, color = [235, 30, 225], grid = { rows = 2, cols = 3, pitch_m = 0.02, u_axis = [1.0, 0.0, 0.0], v_axis = [0.0, 0.0, 1.0] } }]\n";
    let s = Scene::from_toml_str(&format!("{MINIMAL}{hand}"), "m").expect("valid");
    let at = s.marker_positions(&nalgebra::Isometry3::identity());
    assert_eq!(at.len(), 6);
    assert!((at[0] - Point3::new(-0.02, 0.03, -0.01)).norm() < 1e-12);
    assert!((at[5] - Point3::new(0.02, 0.03, 0.01)).norm() < 1e-12);
    let crowded = format!(
        "{MINIMAL}{}",
        hand.replace("pitch_m = 0.02", "pitch_m = 0.008")
    );
    let (path, _, message, _) = key_err(&crowded);
    assert_eq!(path, "hand.markers[0].grid.pitch_m");
    assert!(message.contains("diameter_m"), "{message}");
    let skew = format!(
        "{MINIMAL}{}",
        hand.replace("v_axis = [0.0, 0.0, 1.0]", "v_axis = [1.0, 0.0, 1.0]")
    );
    let (path, _, _, _) = key_err(&skew);
    assert_eq!(path, "hand.markers[0].grid.v_axis");
}
