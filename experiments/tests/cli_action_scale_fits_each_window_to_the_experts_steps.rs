//! `torl collect` then `torl action-scale` per window: the fit on two expert demonstrations
//! gives the window defaults' gripper range exactly (the expert opens and closes the same way in
//! every episode), the expert's nominal step, and a translation and rotation within the defaults
//! (fitted on 30 episodes, whose coverage corrections move faster); `--out` writes a table `torl
//! adapt --config` takes; a dataset without the window's stages is refused, naming the window.

#![allow(clippy::unwrap_used)]

mod common;
use common::{err, ok, scratch_with_tiny, torl};
use torl_experiments::adapt::config::Window;
use torl_rl::context::ActionScale;

#[derive(serde::Deserialize)]
struct Table {
    action_scale: ActionScale,
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-6 * b.abs().max(1e-3)
}

#[test]
fn action_scale_fits_each_window_to_the_experts_steps() {
    let root = scratch_with_tiny("action-scale", "");
    for task in ["cup", "latch", "egg"] {
        let data = root.join(task);
        ok(&torl(&[
            "collect",
            "--task",
            task,
            "--episodes",
            "2",
            "--seed",
            "1",
            "--out",
            data.to_str().unwrap(),
        ]));
    }
    for w in Window::ALL {
        let task = w.task().name();
        let data = root.join(task);
        let out = root.join(format!("{}.toml", w.name()));
        let printed = ok(&torl(&[
            "action-scale",
            "--dataset",
            data.to_str().unwrap(),
            "--stage",
            w.name(),
            "--out",
            out.to_str().unwrap(),
        ]));
        let fitted: Table = toml::from_str(&printed).unwrap();
        let written: Table = toml::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
        assert_eq!(fitted.action_scale, written.action_scale);
        let (f, d) = (fitted.action_scale, w.action_scale());
        assert!(
            close(f.gripper_centre_m, d.gripper_centre_m),
            "{}: {f:?}",
            w.name()
        );
        assert!(
            close(f.gripper_half_range_m, d.gripper_half_range_m),
            "{}: {f:?}",
            w.name()
        );
        for (fitted, default) in [
            (f.translation_m, d.translation_m),
            (f.rotation_rad, d.rotation_rad),
        ] {
            assert!(
                fitted <= default * (1.0 + 1e-6),
                "{}: {f:?} vs {d:?}",
                w.name()
            );
        }
        // The expert's nominal steps around each window (3 mm a step): every episode has them.
        assert!(
            f.translation_m >= 0.0045 * (1.0 - 1e-4),
            "{}: {f:?}",
            w.name()
        );
    }
    let e = err(&torl(&[
        "action-scale",
        "--dataset",
        root.join("cup").to_str().unwrap(),
        "--stage",
        "latch",
    ]));
    assert!(
        e.contains("latch") && e.contains("no reference action"),
        "{e}"
    );
}
