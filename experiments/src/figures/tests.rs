//! One test per figure kind drawn from synthetic run files: the PNG decodes at the expected
//! size, and known data points land inside the axes where they should. (The adaptation and
//! trace figures are checked on real runs in `experiments/tests/cli_figures_*`.)

#![allow(clippy::unwrap_used)]

use super::stages::HeldoutStages;
use super::wrench::{ReferenceWrench, WrenchSegment};
use super::*;
use crate::plot::{Image, PixelRect, Rendered};
use torl_policy::stage::HeldoutEpisode;

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("torl-figures-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Decodes the figure, checks its size, and that colour `c` is drawn within 4 px of where
/// `point` of `panel` belongs.
fn shows(r: &Rendered, panel: usize, point: (f64, f64), c: crate::plot::Rgb) -> Image {
    let img = Image::read(&r.png).unwrap();
    assert_eq!((img.width, img.height), r.size_px);
    assert!(std::fs::read_to_string(&r.svg).unwrap().contains("<svg"));
    let px = r.pixel_of(panel, point);
    let a: &PixelRect = &r.plot_areas[panel];
    assert!(
        a.x.contains(&px.0) && a.y.contains(&px.1),
        "{point:?} at {px:?} is outside {a:?}"
    );
    assert!(
        img.near(px, 4, c),
        "nothing of {c:?} near {point:?} ({px:?}) in {}",
        r.png.display()
    );
    img
}

#[test]
fn a_training_curve_draws_every_epoch_inside_its_axes() {
    let d = scratch("training");
    let curve = TrainingCurve {
        panels: vec![
            CurvePanel {
                title: "loss".into(),
                y_label: "loss".into(),
                y_range: None,
                series: vec![("train".into(), vec![0.9, 0.5, 0.3])],
            },
            CurvePanel {
                title: "accuracy".into(),
                y_label: "accuracy".into(),
                y_range: Some((0.0, 1.0)),
                series: vec![("held out".into(), vec![0.5, 0.8, 0.9])],
            },
        ],
    };
    std::fs::write(
        d.join(TRAINING_CURVE),
        serde_json::to_string(&curve).unwrap(),
    )
    .unwrap();
    let r = regenerate(&d).unwrap();
    assert_eq!(r.len(), 1);
    assert_eq!(r[0].size_px, (1280, 420));
    shows(&r[0], 0, (1.0, 0.9), color(0));
    shows(&r[0], 0, (3.0, 0.3), color(0));
    shows(&r[0], 1, (3.0, 0.9), color(0));
    // A loss axis starts at zero.
    assert_eq!(r[0].ranges[0].1.0, 0.0);
}

#[test]
fn the_legend_sits_beside_the_axes_not_on_them() {
    let d = scratch("legend");
    let c = Chart::new("x", Axis::from_zero("t (s)"), Axis::from_zero("y")).line(Line::new(
        "a long legend label",
        color(4),
        vec![(0.0, 0.0), (1.0, 1.0)],
    ));
    let r = Figure::new(vec![c]).save(&d.join("f")).unwrap();
    let img = Image::read(&r.png).unwrap();
    let a = &r.plot_areas[0];
    let strip = PixelRect {
        x: a.x.end + 1..r.size_px.0 as i32,
        y: 0..r.size_px.1 as i32,
    };
    assert!(
        img.count(&strip, color(4)) > 20,
        "no legend swatch beside the axes"
    );
    // The line reaches the axes' top-right corner, where a legend inside would sit.
    shows(&r, 0, (1.0, 1.0), color(4));
}

fn segment(subtask: &str, stage: &str, level: f64) -> WrenchSegment {
    WrenchSegment {
        subtask: subtask.into(),
        stage: stage.into(),
        episode: 3,
        query_step: 40,
        predicted_norm_n: (0..50).map(|k| level + 0.01 * k as f64).collect(),
        measured_norm_n: (0..50).map(|k| level + 0.02 * k as f64).collect(),
        predicted_left: (0..50)
            .map(|k| [level, -level, 0.5, 0.01, 0.0, k as f64 * 1e-3])
            .collect(),
        measured_left: (0..50)
            .map(|k| [level, -level, 0.6, 0.02, 0.0, k as f64 * 1e-3])
            .collect(),
    }
}

#[test]
fn the_reference_wrench_figures_show_each_segment_and_the_latch_fingertip() {
    let d = scratch("wrench");
    let w = ReferenceWrench {
        dt_s: 0.05,
        episode: 3,
        measured_norm_n: (0..200).map(|t| 2.0 + (t as f64 * 0.1).sin()).collect(),
        predictions: vec![(0, vec![2.0; 50]), (40, vec![2.5; 50])],
        mae_by_step_n: (1..=50).map(|k| (k, 0.3 + 0.01 * k as f64)).collect(),
        hold_mae_n: 1.4,
        segments: vec![
            segment("latch", "latch/flip", 3.0),
            segment("cup", "cup/insert", 1.0),
            segment("egg", "egg/grasp", 0.5),
        ],
    };
    std::fs::write(
        d.join(wrench::REFERENCE_WRENCH),
        serde_json::to_string(&w).unwrap(),
    )
    .unwrap();
    let r = regenerate(&d).unwrap();
    let names: Vec<String> = r
        .iter()
        .map(|r| r.png.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(
        names,
        ["wrench.png", "wrench_segments.png", "wrench_latch_left.png"]
    );
    shows(&r[0], 0, (0.0, 2.0), color(0));
    shows(&r[0], 1, (50.0, 0.8), color(3));
    assert_eq!(r[1].size_px, (3 * 640, 420));
    for (panel, level) in [(0, 3.0), (1, 1.0), (2, 0.5)] {
        shows(&r[1], panel, (50.0, level + 0.98), color(0));
        shows(&r[1], panel, (50.0, level + 0.49), color(3));
    }
    // Forces panel: fx measured at 3 N, fy at −3 N.
    shows(&r[2], 0, (1.0, 3.0), color(0));
    shows(&r[2], 0, (1.0, -3.0), color(1));
}

#[test]
fn the_stage_figure_draws_truth_and_prediction_on_named_stages() {
    let d = scratch("stages");
    let truth: Vec<usize> = (0..300).map(|t| t / 100).collect();
    let mut predicted = truth.clone();
    predicted[150..160].iter_mut().for_each(|p| *p = 2);
    let s = HeldoutStages {
        classes: vec![
            "cup/approach".into(),
            "cup/grasp".into(),
            "cup/insert".into(),
        ],
        dt_s: 0.05,
        episodes: vec![HeldoutEpisode {
            confidence: vec![0.9; truth.len()],
            predicted,
            truth,
        }],
    };
    std::fs::write(
        d.join(stages::HELDOUT_STAGES),
        serde_json::to_string(&s).unwrap(),
    )
    .unwrap();
    let r = regenerate(&d).unwrap();
    assert_eq!(r.len(), 1);
    shows(&r[0], 0, (0.0, 0.0), color(0));
    shows(&r[0], 0, (14.9, 2.0), color(0));
    // The mismatched rows: the prediction jumps to stage 2 at 7.5 s.
    shows(&r[0], 0, (7.7, 2.0), color(1));
}

#[test]
fn the_full_task_figure_puts_each_method_at_its_success_and_throughput() {
    let d = scratch("tables");
    let cell = |successes: u64, per_hour: f64| Cell {
        successes: vec![successes],
        trials: 30,
        mean: successes as f64 / 30.0,
        ci95: f64::NAN,
        wilson: [0.1, 0.9],
        mean_success_s: Some(30.0),
        successes_per_hour: per_hour,
    };
    let t = Tables {
        seeds: 1,
        rows: vec![
            (
                "ref-only".into(),
                vec![None, None, None, Some(cell(15, 40.9))],
            ),
            ("full".into(), vec![None, None, None, Some(cell(24, 60.0))]),
        ],
        adapt_wall_s: Vec::new(),
    };
    std::fs::write(d.join("tables.json"), serde_json::to_string(&t).unwrap()).unwrap();
    let r = regenerate(&d).unwrap();
    assert_eq!(r.len(), 1);
    shows(&r[0], 0, (40.9, 0.5), color(0));
    shows(&r[0], 0, (60.0, 0.8), color(1));
    assert_eq!(
        r[0].ranges[0].0.0, 0.0,
        "the throughput axis starts at zero"
    );
}

#[test]
fn a_directory_with_nothing_to_plot_is_an_error_naming_it() {
    let d = scratch("empty");
    let e = regenerate(&d).unwrap_err().to_string();
    assert!(
        e.contains(&d.display().to_string()) && e.contains("nothing torl can plot"),
        "{e}"
    );
    let missing = d.join("missing");
    assert!(regenerate(&missing).is_err());
}
