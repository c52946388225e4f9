//! `torl pads calibrate --source sim`: the simulated pads' sensor model (noise, bias drift and the
//! scene's configured gain error) on a bench under a known 200 g weight, 5 s between phases. The
//! calibration recovers each pad's configured gain within 2%, and a weight that rolls on the pad
//! is refused with the reason and leaves no file.

#![allow(clippy::unwrap_used)]

mod common;
use common::ok;
use std::process::Command;

fn calibrate(out: &std::path::Path, extra: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_torl"))
        .args([
            "pads",
            "calibrate",
            "--source",
            "sim",
            "--weight-n",
            "0.981",
        ])
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .unwrap()
}

#[test]
fn the_calibration_recovers_each_pads_configured_gain_error_within_two_percent() {
    let dir = common::scratch_with_tiny("cli-pads", "");
    let out = dir.join("cal.json");
    ok(&calibrate(&out, &[]));
    let cal = torl_hw::tactile_cal::PadCalibration::load(&out).unwrap();
    let scene =
        torl_sim::scene::SceneConfig::load(&torl_sim::scene::find_scene().unwrap(), None).unwrap();
    let configured = scene.tactile.sensor.gain_error;
    assert!(configured.iter().any(|g| g.abs() > 0.01), "{configured:?}");
    for (pad, (got, g)) in cal.gain.iter().zip(configured).enumerate() {
        let want = 1.0 + g;
        let rel = (got - want).abs() / want;
        assert!(rel < 0.02, "pad {pad}: gain {got} vs {want}");
    }
}

#[test]
fn a_rolling_weight_is_refused_and_leaves_no_file() {
    let dir = common::scratch_with_tiny("cli-pads-moving", "");
    let out = dir.join("cal.json");
    let o = calibrate(&out, &["--sim-moving-weight"]);
    assert!(!o.status.success(), "a moving weight was accepted");
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("left pad") && e.contains("rest"), "{e}");
    assert!(
        !out.exists(),
        "a refused calibration wrote {}",
        out.display()
    );
}
