//! The nominal belief ([`torl_sim::belief`]) as a stage estimator's object features: replayed over
//! recorded episodes for training, and run beside a simulated episode for routing, so that an
//! estimator trained with `objects = belief` sees in sim what the rig can feed it
//! (docs/design.md §6.2).
//!
//! Both start the belief where the episode's objects stand (their `[x, y]` in the simulator's
//! state at the first observation, or in a recording's first row; heights and orientations are
//! the nominal ones, as on the rig) and fold in every measured TCP pose and gripper opening after
//! it. A recording without object state (the rig's own demonstrations: their
//! quaternions are zero) starts it at the scene's nominal poses, as the rig does.

use anyhow::{Context, Result};
use torl_hw::types::{Observation, Pose};
use torl_policy::dataset::{Dataset, ROW_WIDTH, values};
use torl_sim::belief::{BeliefConfig, NominalBelief};
use torl_sim::scene::SceneConfig;
use torl_sim::world::{ObjectState, StartPoses, WorldState};

/// A belief on `scene` with the objects where `start` has them.
pub fn belief_at(scene: &SceneConfig, start: &WorldState) -> Result<NominalBelief> {
    let mut b = nominal(scene)?;
    let xy = |o: &ObjectState| [o.position_m[0], o.position_m[1]];
    b.place_objects(
        xy(&start.cup),
        xy(&start.egg),
        start.latch_angle_rad,
        start.latch_locked,
    );
    Ok(b)
}

fn nominal(scene: &SceneConfig) -> Result<NominalBelief> {
    NominalBelief::new(scene, StartPoses::nominal(scene), BeliefConfig::default())
        .context("cannot build the nominal belief of the objects")
}

fn pose7(o: &ObjectState) -> [f64; 7] {
    let (p, q) = (o.position_m, o.quaternion_xyzw);
    [p[0], p[1], p[2], q[0], q[1], q[2], q[3]]
}

/// The object columns the stage features read, in the order they are written back.
const OBJECT_COLUMNS: [&str; 3] = ["cup_pose", "egg_pose", "latch_angle_rad"];

/// What the belief folds in from one recorded row: its measured TCP, gripper and joints.
fn observation(row: &[f32]) -> Observation {
    let t: [f64; 1] = values(row, "t_s");
    let g: [f64; 1] = values(row, "gripper_m");
    let pose = |name| {
        let p: [f64; 7] = values(row, name);
        Pose {
            position_m: [p[0], p[1], p[2]],
            quaternion_xyzw: [p[3], p[4], p[5], p[6]],
        }
    };
    Observation {
        t_s: t[0],
        joint_stamp_s: t[0],
        q_rad: values(row, "q_rad"),
        qd_rad_s: [0.0; 6],
        gripper_m: g[0],
        ee_pose: pose("ee_pose"),
        ee_target: pose("ee_target"),
        tactile: None,
    }
}

/// Replays `template` (a belief at the nominal poses) over one episode's rows and writes its
/// objects into the columns the stage features read; the other columns are left as recorded.
fn replay(rows: &mut [f32], template: &NominalBelief) {
    let mut belief = template.clone();
    if let Some(first) = rows.chunks_exact(ROW_WIDTH).next() {
        let cup: [f64; 7] = values(first, "cup_pose");
        let recorded = cup[3..].iter().any(|q| *q != 0.0);
        if recorded {
            let latch: [f64; 1] = values(first, "latch_angle_rad");
            let locked: [f64; 1] = values(first, "latch_locked");
            let egg: [f64; 7] = values(first, "egg_pose");
            belief.place_objects(
                [cup[0], cup[1]],
                [egg[0], egg[1]],
                latch[0],
                locked[0] > 0.5,
            );
        }
    }
    for row in rows.chunks_exact_mut(ROW_WIDTH) {
        let s = belief.update(&observation(row));
        let values = [
            pose7(&s.cup).to_vec(),
            pose7(&s.egg).to_vec(),
            vec![s.latch_angle_rad],
        ];
        for (name, v) in OBJECT_COLUMNS.iter().zip(values) {
            crate::collect::put(row, name, &v);
        }
    }
}

/// Replaces the object columns of every episode of `data` with the nominal belief on `scene`
/// replayed over it.
pub fn replace_objects_with_belief(data: &mut Dataset, scene: &SceneConfig) -> Result<()> {
    replace_in(&mut data.episodes, scene)
}

/// [`replace_objects_with_belief`] on episodes' rows.
fn replace_in(episodes: &mut [Vec<f32>], scene: &SceneConfig) -> Result<()> {
    let template = nominal(scene)?;
    for rows in episodes {
        replay(rows, &template);
    }
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use torl_sim::SimRobot;
    use torl_sim::episode::{
        Assist, EpisodeObserver, EpisodeResult, PlanFrom, StepRecord, run_planned_episode,
    };
    use torl_sim::expert::ExpertConfig;
    use torl_sim::task::{Outcome, Task};
    use torl_sim::world::World;

    /// A recorded episode and the belief a router runs beside it, step by step.
    struct Beside {
        scene: SceneConfig,
        rows: Vec<f32>,
        live: Option<NominalBelief>,
        live_latch_rad: Vec<f64>,
        true_latch_rad: Vec<f64>,
    }

    impl EpisodeObserver for Beside {
        fn begin(&mut self, _: u64, world: &World) {
            self.live = Some(belief_at(&self.scene, &world.state()).unwrap());
        }
        fn step(&mut self, r: &StepRecord, _: &World) {
            self.rows.extend(crate::collect::row(r, 0));
            let obs = Observation {
                t_s: r.t_s,
                joint_stamp_s: r.t_s,
                q_rad: r.q_rad,
                qd_rad_s: [0.0; 6],
                gripper_m: r.gripper_m,
                ee_pose: r.ee_pose,
                ee_target: r.ee_target,
                tactile: None,
            };
            let live = self.live.as_mut().unwrap();
            self.live_latch_rad.push(live.update(&obs).latch_angle_rad);
            self.true_latch_rad.push(r.latch_angle_rad);
        }
        fn end(&mut self, _: &EpisodeResult) {}
    }

    /// The expert's Latch episode from the nominal starts, recorded, with the live belief.
    fn latch_episode() -> Beside {
        let scene = SceneConfig::load_default().unwrap();
        let starts = StartPoses::nominal(&scene);
        let mut robot = SimRobot::new(&scene, starts).unwrap();
        let mut beside = Beside {
            scene: scene.clone(),
            rows: Vec::new(),
            live: None,
            live_latch_rad: Vec::new(),
            true_latch_rad: Vec::new(),
        };
        let r = run_planned_episode(
            &mut robot,
            Task::Latch,
            &ExpertConfig::default(),
            0,
            starts,
            PlanFrom::TrueState,
            Assist::Nobody,
            &mut beside,
        )
        .unwrap();
        assert_eq!(r.outcome, Outcome::Success);
        beside
    }

    #[test]
    fn the_belief_replayed_over_a_recording_is_the_one_a_router_runs_beside_it() {
        let mut e = latch_episode();
        let scene = e.scene.clone();
        let mut episodes = vec![e.rows.clone()];
        replace_in(&mut episodes, &scene).unwrap();
        let angle = torl_policy::dataset::column("latch_angle_rad")
            .unwrap()
            .start;
        let replayed: Vec<f64> = episodes[0]
            .chunks_exact(ROW_WIDTH)
            .map(|r| f64::from(r[angle]))
            .collect();
        assert_eq!(replayed.len(), e.live_latch_rad.len());
        for (t, (a, b)) in replayed.iter().zip(&e.live_latch_rad).enumerate() {
            assert!(
                (a - b).abs() < 1e-4,
                "step {t}: replayed {a} rad, live {b} rad"
            );
        }
        // The belief saw the flip: it held the handle and kept it past the lock angle.
        let lock = scene.latch.lock_angle_rad;
        assert!(e.live_latch_rad.iter().any(|a| *a >= lock));
        assert!(*e.live_latch_rad.last().unwrap() >= lock);
        // And it is not the true angle: it leads the handle while held.
        e.true_latch_rad.truncate(e.live_latch_rad.len());
        let gap = e
            .live_latch_rad
            .iter()
            .zip(&e.true_latch_rad)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(gap > 0.01, "largest belief − truth gap {gap} rad");
    }
}
