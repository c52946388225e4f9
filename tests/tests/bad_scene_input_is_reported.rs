//! Bad scene and robot-description input is reported as an error that names the file and the offending
//! field (or joint) — never a panic, never a silently accepted value.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests may unwrap

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use torl_sim::SimRobot;
use torl_sim::scene::{SceneConfig, SceneError};
use torl_sim::world::StartPoses;

/// A fresh path in the temp dir, unique per process and call.
fn temp_path(stem: &str, ext: &str) -> PathBuf {
    static N: AtomicUsize = AtomicUsize::new(0);
    let n = N.fetch_add(1, Ordering::Relaxed);
    std::env::temp_dir().join(format!(
        "torl-bad-input-{}-{n}-{stem}.{ext}",
        std::process::id()
    ))
}

/// Removes the file when dropped.
struct TempFile(PathBuf);

impl Drop for TempFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

fn write_temp(stem: &str, ext: &str, text: &str) -> TempFile {
    let path = temp_path(stem, ext);
    std::fs::write(&path, text).unwrap();
    TempFile(path)
}

/// The workspace's `scenes/` directory (test code may use the source tree; the binary may not).
fn scenes_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes")
}

/// The default scene as a TOML table, its URDF made absolute (it is relative to the scene file).
fn scene_table(urdf: &Path) -> toml::Table {
    let mut t: toml::Table = std::fs::read_to_string(scenes_dir().join("latch_box.toml"))
        .unwrap()
        .parse()
        .unwrap();
    t["arm"]["urdf"] = toml::Value::String(urdf.display().to_string());
    t
}

fn piper_urdf() -> PathBuf {
    scenes_dir().join("piper.urdf").canonicalize().unwrap()
}

/// Writes `edit(table)` of the default scene to a temp file.
fn scene_file(stem: &str, urdf: &Path, edit: impl FnOnce(&mut toml::Table)) -> TempFile {
    let mut t = scene_table(urdf);
    edit(&mut t);
    write_temp(stem, "toml", &toml::to_string(&t).unwrap())
}

fn section<'a>(t: &'a mut toml::Table, name: &str) -> &'a mut toml::Table {
    t.get_mut(name).and_then(toml::Value::as_table_mut).unwrap()
}

#[test]
fn an_unmodified_copy_loads() {
    // The control for every case below: the copy itself is fine, so each error is the edit's.
    let file = scene_file("copy", &piper_urdf(), |_| {});
    let scene = SceneConfig::load(&file.0, None).unwrap();
    assert_eq!(scene.urdf_path(), piper_urdf());
    assert!(SimRobot::new(&scene, StartPoses::nominal(&scene)).is_ok());
}

#[test]
fn a_missing_scene_file_is_an_io_error_naming_it() {
    let path = temp_path("does-not-exist", "toml");
    let err = SceneConfig::load(&path, None).unwrap_err();
    let msg = err.to_string();
    match &err {
        SceneError::Io { path: p, source } => {
            assert_eq!(p, &path);
            assert_eq!(source.kind(), std::io::ErrorKind::NotFound);
        }
        other => panic!("expected SceneError::Io, got {other:?}"),
    }
    assert!(
        msg.contains(&path.display().to_string()),
        "message does not name the file: {msg}"
    );
}

#[test]
fn an_unknown_field_is_a_parse_error_naming_it() {
    let file = scene_file("unknown-field", &piper_urdf(), |t| {
        section(t, "cup").insert("handle_colour".into(), toml::Value::String("red".into()));
    });
    let err = SceneConfig::load(&file.0, None).unwrap_err();
    let msg = err.to_string();
    println!("{msg}");
    match &err {
        SceneError::Parse { path, message } => {
            assert_eq!(path, &file.0);
            assert!(
                message.contains("handle_colour"),
                "parse message does not name the field: {message}"
            );
        }
        other => panic!("expected SceneError::Parse, got {other:?}"),
    }
    assert!(
        msg.contains(&file.0.display().to_string()),
        "message does not name the file: {msg}"
    );
}

#[test]
fn a_wrongly_typed_field_is_a_parse_error_naming_it() {
    let file = scene_file("wrong-type", &piper_urdf(), |t| {
        section(t, "cup").insert("mass_kg".into(), toml::Value::String("heavy".into()));
    });
    let err = SceneConfig::load(&file.0, None).unwrap_err();
    println!("{err}");
    assert!(
        matches!(&err, SceneError::Parse { message, .. } if message.contains("mass_kg")),
        "{err:?}"
    );
}

fn assert_invalid(err: SceneError, file: &Path, field: &str) {
    let msg = err.to_string();
    println!("{msg}");
    match &err {
        SceneError::Invalid { path, field: f, .. } => {
            assert_eq!(path, file);
            assert_eq!(f, field);
        }
        other => panic!("expected SceneError::Invalid for {field}, got {other:?}"),
    }
    assert!(
        msg.contains(field) && msg.contains(&file.display().to_string()),
        "{msg}"
    );
}

#[test]
fn a_negative_cup_mass_is_invalid() {
    let file = scene_file("negative-mass", &piper_urdf(), |t| {
        section(t, "cup").insert("mass_kg".into(), toml::Value::Float(-0.12));
    });
    assert_invalid(
        SceneConfig::load(&file.0, None).unwrap_err(),
        &file.0,
        "cup.mass_kg",
    );
}

#[test]
fn a_zero_holder_clearance_is_invalid() {
    let file = scene_file("zero-clearance", &piper_urdf(), |t| {
        section(t, "cup").insert("holder_clearance_m".into(), toml::Value::Float(0.0));
    });
    assert_invalid(
        SceneConfig::load(&file.0, None).unwrap_err(),
        &file.0,
        "cup.holder_clearance_m",
    );
}

#[test]
fn an_unknown_shift_names_the_available_ones() {
    let file = scene_file("shift", &piper_urdf(), |_| {});
    let err = SceneConfig::load(&file.0, Some("zero_gravity")).unwrap_err();
    println!("{err}");
    match &err {
        SceneError::UnknownShift {
            path,
            name,
            available,
        } => {
            assert_eq!(path, &file.0);
            assert_eq!(name, "zero_gravity");
            assert!(available.contains("low_friction"), "available: {available}");
        }
        other => panic!("expected SceneError::UnknownShift, got {other:?}"),
    }
    // A known one still applies.
    assert!(SceneConfig::load(&file.0, Some("low_friction")).is_ok());
}

/// `SimRobot::new` on a scene whose URDF is `urdf_text`: the error message.
fn sim_error_for_urdf(stem: &str, urdf_text: &str) -> (TempFile, String) {
    let urdf = write_temp(stem, "urdf", urdf_text);
    let file = scene_file(stem, &urdf.0, |_| {});
    let scene = SceneConfig::load(&file.0, None).unwrap();
    let err = SimRobot::new(&scene, StartPoses::nominal(&scene))
        .err()
        .expect("SimRobot::new accepted a broken URDF");
    let msg = err.to_string();
    println!("{msg}");
    (urdf, msg)
}

#[test]
fn a_malformed_urdf_is_an_error_naming_the_file() {
    let (urdf, msg) = sim_error_for_urdf(
        "malformed",
        "<robot name=\"piper\"><link name=\"base_link\"></robot",
    );
    assert!(
        msg.contains(&urdf.0.display().to_string()),
        "message does not name the URDF: {msg}"
    );
}

#[test]
fn a_urdf_without_joint3_is_an_error_naming_the_file_and_joint() {
    let text = std::fs::read_to_string(piper_urdf()).unwrap();
    let start = text
        .find("<joint name=\"joint3\"")
        .expect("piper.urdf has no joint3 element");
    let end = start + text[start..].find("</joint>").unwrap() + "</joint>".len();
    let (urdf, msg) =
        sim_error_for_urdf("no-joint3", &format!("{}{}", &text[..start], &text[end..]));
    assert!(
        msg.contains(&urdf.0.display().to_string()),
        "message does not name the URDF: {msg}"
    );
    assert!(
        msg.contains("joint3"),
        "message does not name joint3: {msg}"
    );
}

#[test]
fn a_missing_urdf_is_an_error_naming_it() {
    let missing = temp_path("no-such-robot", "urdf");
    let file = scene_file("missing-urdf", &missing, |_| {});
    let scene = SceneConfig::load(&file.0, None).unwrap();
    let msg = SimRobot::new(&scene, StartPoses::nominal(&scene))
        .err()
        .expect("accepted a missing URDF")
        .to_string();
    println!("{msg}");
    assert!(msg.contains(&missing.display().to_string()), "{msg}");
}

fn sensor_section(t: &mut toml::Table) -> &mut toml::Table {
    section(t, "tactile")
        .get_mut("sensor")
        .and_then(toml::Value::as_table_mut)
        .unwrap()
}

#[test]
fn a_negative_tactile_noise_is_invalid() {
    let file = scene_file("negative-noise", &piper_urdf(), |t| {
        sensor_section(t).insert("noise_std_n".into(), toml::Value::Float(-0.01));
    });
    assert_invalid(
        SceneConfig::load(&file.0, None).unwrap_err(),
        &file.0,
        "tactile.sensor.noise_std_n",
    );
}

#[test]
fn a_zero_or_negative_tactile_rate_is_invalid() {
    for rate in [0.0, -200.0] {
        let file = scene_file("bad-rate", &piper_urdf(), |t| {
            sensor_section(t).insert("rate_hz".into(), toml::Value::Float(rate));
        });
        assert_invalid(
            SceneConfig::load(&file.0, None).unwrap_err(),
            &file.0,
            "tactile.sensor.rate_hz",
        );
    }
}

#[test]
fn a_pad_larger_than_the_finger_face_is_refused() {
    let file = scene_file("big-pad", &piper_urdf(), |t| {
        let pad = [0.03, 0.021, 0.004].map(toml::Value::Float).to_vec();
        section(t, "gripper").insert("pad_size_m".into(), toml::Value::Array(pad));
    });
    let scene = SceneConfig::load(&file.0, None).unwrap();
    let err = SimRobot::new(&scene, StartPoses::nominal(&scene))
        .err()
        .expect("a 30 mm pad on an 18.5 mm finger was accepted");
    let msg = err.to_string();
    println!("{msg}");
    assert!(msg.contains("gripper.pad_size_m"), "{msg}");
}
