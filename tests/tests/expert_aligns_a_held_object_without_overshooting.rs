//! The expert's legs plan from one geometry wherever in a chunk they start: once the transfer has
//! brought the held cup over its holder, the cup stays over it (no Align that overshoots by the
//! distance travelled since the chunk began, and no second Align undoing it), from random starts.

#![allow(clippy::unwrap_used)] // tests may unwrap

use torl_sim::SimRobot;
use torl_sim::episode::run_expert_episode;
use torl_sim::expert::ExpertConfig;
use torl_sim::scene::SceneConfig;
use torl_sim::task::{Outcome, Task};
use torl_sim::world::StartPoses;

/// Over the holder: the cup's axis within this of the holder's, m.
const OVER_M: f64 = 0.002;
/// The most the cup may wander off the holder's axis after that, m (the clearance is 3 mm).
const STAYS_WITHIN_M: f64 = 0.004;

#[test]
fn a_held_cup_once_over_its_holder_stays_over_it() {
    let scene = SceneConfig::load_default().unwrap();
    let [hx, hy] = scene.cup.holder_xy_m;
    for seed in 1..=6 {
        let starts = StartPoses::sample(&scene, seed, 0);
        let mut robot = SimRobot::new(&scene, starts).unwrap();
        let (mut over, mut worst) = (false, 0.0f64);
        let r = run_expert_episode(
            &mut robot,
            Task::Cup,
            &ExpertConfig::default(),
            0,
            starts,
            &mut |rec| {
                let held = rec.pads_on[0].iter().all(|t| *t);
                let [x, y, _] = rec.cup.position_m;
                let off = ((x - hx).powi(2) + (y - hy).powi(2)).sqrt();
                over |= held && off < OVER_M;
                if over && held {
                    worst = worst.max(off);
                }
            },
        )
        .unwrap();
        assert_eq!(r.outcome, Outcome::Success, "seed {seed}");
        assert!(over, "seed {seed}: the cup never came over its holder");
        assert!(
            worst < STAYS_WITHIN_M,
            "seed {seed}: the held cup went {:.1} mm off the holder's axis after reaching it",
            worst * 1e3
        );
    }
}
