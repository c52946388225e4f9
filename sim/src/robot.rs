//! `SimRobot`: the latch-box world behind the shared `Robot` trait. Actions go through the same
//! `CartesianCommander` (safety limits + IK) as on the rig; joint targets are interpolated across the
//! control period like the arm's own trajectory smoothing, and the gripper target ramps at its speed limit.

use crate::scene::{SceneConfig, ServoFeedForward, StartRegion};
use crate::seed::{Stream, derive, rng};
use crate::world::{StartPoses, World, WorldError};
use rand::Rng;
use torl_hw::commander::CartesianCommander;
use torl_hw::description::{DescriptionError, RobotDescription};
use torl_hw::kinematics::{ArmKinematics, IkConfig, KinematicsError};
use torl_hw::robot::{
    Lifecycle, Robot, RobotError, RobotSpec, check_period, require, require_configured,
};
use torl_hw::types::{ARM_DOF, Action, Applied, Observation, Pose};

/// Control period of the sim backend, s (20 Hz, as in the paper).
pub const CONTROL_PERIOD_S: f64 = 0.05;

/// Errors creating the simulator.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The URDF could not be read.
    #[error(transparent)]
    Description(#[from] DescriptionError),
    /// The URDF lacks the Piper chain.
    #[error(transparent)]
    Kinematics(#[from] KinematicsError),
    /// The world could not be built.
    #[error(transparent)]
    World(#[from] WorldError),
}

impl StartPoses {
    /// The start poses of episode `index` of the run seeded `seed`, uniform in the scene's start regions.
    pub fn sample(scene: &SceneConfig, seed: u64, index: u64) -> Self {
        let mut r = rng(seed, Stream::Starts, index);
        let mut draw = |region: &StartRegion| {
            let [cx, cy] = region.center_xy_m;
            let [hx, hy] = region.half_extent_xy_m;
            [
                cx + hx * r.random_range(-1.0..=1.0),
                cy + hy * r.random_range(-1.0..=1.0),
            ]
        };
        let cup_xy_m = draw(&scene.cup.start);
        let egg_nest_xy_m = draw(&scene.egg.start);
        StartPoses {
            cup_xy_m,
            egg_nest_xy_m,
            sensor_seed: derive(seed, Stream::Sensor, index),
            latch_lock_offset_rad: uniform(&mut r, scene.latch.lock_jitter_rad),
            // Drawn after the earlier fields, so a scene without these variations samples the
            // same starts as before they existed.
            cup_holder_offset_xy_m: scene
                .cup
                .holder_jitter_xy_m
                .map(|h| uniform(&mut r, [-h, h])),
            egg_holder_offset_xy_m: scene
                .egg
                .holder_jitter_xy_m
                .map(|h| uniform(&mut r, [-h, h])),
            egg_radius_offset_m: uniform(&mut r, scene.egg.radius_jitter_m),
        }
    }

    /// The centres of the start regions.
    pub fn nominal(scene: &SceneConfig) -> Self {
        StartPoses {
            cup_xy_m: scene.cup.start.center_xy_m,
            egg_nest_xy_m: scene.egg.start.center_xy_m,
            sensor_seed: 0,
            latch_lock_offset_rad: 0.0,
            cup_holder_offset_xy_m: [0.0; 2],
            egg_holder_offset_xy_m: [0.0; 2],
            egg_radius_offset_m: 0.0,
        }
    }
}

/// A uniform draw in `[lo, hi]` (`lo` itself when the range is empty).
fn uniform(r: &mut impl Rng, [lo, hi]: [f64; 2]) -> f64 {
    if lo < hi { r.random_range(lo..=hi) } else { lo }
}

/// The simulated Piper in the latch-box world.
pub struct SimRobot {
    spec: RobotSpec,
    scene: SceneConfig,
    description: RobotDescription,
    world: World,
    commander: CartesianCommander,
    state: Lifecycle,
    q_from: [f64; ARM_DOF],
    since_write_s: f64,
    gripper_command_m: f64,
    gripper_ramp_m: f64,
    profiling: bool,
}

impl SimRobot {
    /// A simulator for `scene` with objects at `starts` (unconfigured; call `configure`).
    pub fn new(scene: &SceneConfig, starts: StartPoses) -> Result<Self, SimError> {
        let limits = scene.safety.clone();
        let description = RobotDescription::from_urdf_file(&scene.urdf_path())?;
        let kinematics = ArmKinematics::piper(&description)?;
        let q0 = scene.arm.q_initial_rad;
        let world = World::new(scene, &description, &q0, starts)?;
        let spec = RobotSpec {
            name: "sim".into(),
            joint_limits_rad: kinematics.joint_limits(),
            gripper_range_m: limits.gripper_range_m,
            control_period_s: CONTROL_PERIOD_S,
        };
        let commander = CartesianCommander::new(kinematics, limits, IkConfig::default(), &q0);
        let opening = scene.gripper.initial_opening_m;
        Ok(SimRobot {
            spec,
            scene: scene.clone(),
            description,
            world,
            commander,
            state: Lifecycle::Unconfigured,
            q_from: q0,
            since_write_s: 0.0,
            gripper_command_m: opening,
            gripper_ramp_m: opening,
            profiling: false,
        })
    }

    /// Rebuilds the world for a new episode (objects at `starts`, arm at its initial pose); the robot
    /// returns to Inactive if it was configured.
    pub fn reset(&mut self, starts: StartPoses) -> Result<(), SimError> {
        let q0 = self.scene.arm.q_initial_rad;
        self.world = World::new(&self.scene, &self.description, &q0, starts)?;
        if self.profiling {
            self.world.enable_profiling();
        }
        self.commander.reset(&q0);
        self.q_from = q0;
        self.since_write_s = 0.0;
        self.gripper_command_m = self.scene.gripper.initial_opening_m;
        self.gripper_ramp_m = self.gripper_command_m;
        if self.state == Lifecycle::Active {
            self.state = Lifecycle::Inactive;
        }
        Ok(())
    }

    /// The simulated world (privileged state for the expert, predicates and tests).
    pub fn world(&self) -> &World {
        &self.world
    }

    /// The simulated world, mutable (tests and tools: probe bodies, changed sensor settings).
    pub fn world_mut(&mut self) -> &mut World {
        &mut self.world
    }

    /// Turns on the world's stage timers (kept across resets).
    pub fn enable_profiling(&mut self) {
        self.profiling = true;
        self.world.enable_profiling();
    }

    /// The commander (kinematics and limits in use).
    pub fn commander(&self) -> &CartesianCommander {
        &self.commander
    }

    fn physics_step(&mut self) {
        let dt = self.scene.physics.dt_s;
        self.since_write_s += dt;
        let target = *self.commander.q_target();
        let alpha = (self.since_write_s / CONTROL_PERIOD_S).min(1.0);
        // The motors' velocity target is the segment's velocity while the segment runs; whether
        // that includes the period's last step is the scene's servo rule (docs/contact-sim.md §2.1).
        let moving = match self.scene.arm.servo_feedforward {
            ServoFeedForward::DropAtPeriodEnd => alpha < 1.0,
            ServoFeedForward::ThroughPeriod => self.since_write_s <= CONTROL_PERIOD_S + 0.5 * dt,
        };
        let mut q = [0.0; ARM_DOF];
        let mut qd = [0.0; ARM_DOF];
        for i in 0..ARM_DOF {
            q[i] = self.q_from[i] + alpha * (target[i] - self.q_from[i]);
            qd[i] = if moving {
                (target[i] - self.q_from[i]) / CONTROL_PERIOD_S
            } else {
                0.0
            };
        }
        self.world.set_arm_targets(&q, &qd);
        let max_step = self.scene.gripper.speed_m_s * dt;
        self.gripper_ramp_m +=
            (self.gripper_command_m - self.gripper_ramp_m).clamp(-max_step, max_step);
        self.world.set_gripper_target(self.gripper_ramp_m);
        self.world.step();
    }
}

impl Robot for SimRobot {
    fn spec(&self) -> &RobotSpec {
        &self.spec
    }

    fn lifecycle(&self) -> Lifecycle {
        self.state
    }

    fn configure(&mut self) -> Result<(), RobotError> {
        require("configure", Lifecycle::Unconfigured, self.state)?;
        self.state = Lifecycle::Inactive;
        Ok(())
    }

    fn activate(&mut self) -> Result<(), RobotError> {
        require("activate", Lifecycle::Inactive, self.state)?;
        let (q, _) = self.world.joint_state();
        self.commander.reset(&q);
        self.q_from = q;
        self.since_write_s = CONTROL_PERIOD_S;
        self.state = Lifecycle::Active;
        Ok(())
    }

    fn read(&mut self) -> Result<Observation, RobotError> {
        require_configured(self.state)?;
        let (q, qd) = self.world.joint_state();
        let t = self.world.time_s();
        Ok(Observation {
            t_s: t,
            joint_stamp_s: t,
            q_rad: q,
            qd_rad_s: qd,
            gripper_m: self.world.gripper_opening_m(),
            ee_pose: Pose::from_isometry(&self.commander.kinematics().fk(&q)),
            ee_target: Pose::from_isometry(self.commander.target()),
            tactile: self.world.tactile_frame(),
        })
    }

    fn write(&mut self, action: &Action) -> Result<Applied, RobotError> {
        require("write", Lifecycle::Active, self.state)?;
        let before = *self.commander.q_target();
        let applied = self.commander.apply(action)?;
        // Continue smoothly from wherever the interpolation had reached.
        let alpha = (self.since_write_s / CONTROL_PERIOD_S).min(1.0);
        for (from, b) in self.q_from.iter_mut().zip(before) {
            *from += alpha * (b - *from);
        }
        self.since_write_s = 0.0;
        self.gripper_command_m = applied.gripper_target_m;
        Ok(applied)
    }

    fn advance(&mut self, period_s: f64) -> Result<(), RobotError> {
        check_period(period_s)?;
        require_configured(self.state)?;
        let steps = (period_s / self.scene.physics.dt_s).round().max(1.0) as usize;
        for _ in 0..steps {
            self.physics_step();
        }
        Ok(())
    }

    fn deactivate(&mut self) -> Result<(), RobotError> {
        require("deactivate", Lifecycle::Active, self.state)?;
        // Hold where the arm is.
        let (q, _) = self.world.joint_state();
        self.commander.reset(&q);
        self.q_from = q;
        self.state = Lifecycle::Inactive;
        Ok(())
    }

    fn now_s(&self) -> f64 {
        self.world.time_s()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::scene::default_scene_path;

    fn scene(shift: Option<&str>) -> SceneConfig {
        SceneConfig::load(&default_scene_path(), shift).unwrap()
    }

    #[test]
    fn episode_variations_are_drawn_within_their_ranges_after_the_earlier_fields() {
        let nominal = scene(None);
        let all = scene(Some("all_windows"));
        let mut moved = [false; 3];
        for i in 0..20 {
            let (a, b) = (
                StartPoses::sample(&nominal, 3, i),
                StartPoses::sample(&all, 3, i),
            );
            // The new draws come after the old ones: the same objects' starts.
            assert_eq!((a.cup_xy_m, a.egg_nest_xy_m), (b.cup_xy_m, b.egg_nest_xy_m));
            assert_eq!(a.cup_holder_offset_xy_m, [0.0; 2]);
            assert_eq!(a.egg_radius_offset_m, 0.0);
            for k in 0..2 {
                assert!(b.cup_holder_offset_xy_m[k].abs() <= 0.004);
                assert!(b.egg_holder_offset_xy_m[k].abs() <= 0.002);
            }
            assert!((-0.002..=0.002).contains(&b.egg_radius_offset_m));
            moved[0] |= b.cup_holder_offset_xy_m != [0.0; 2];
            moved[1] |= b.egg_holder_offset_xy_m != [0.0; 2];
            moved[2] |= b.egg_radius_offset_m != 0.0;
        }
        assert_eq!(moved, [true; 3]);
    }

    #[test]
    fn the_episode_scene_moves_the_holders_and_sizes_the_egg_and_perception_sees_none_of_it() {
        let s = scene(None);
        let starts = StartPoses {
            cup_holder_offset_xy_m: [0.003, -0.001],
            egg_holder_offset_xy_m: [-0.002, 0.001],
            egg_radius_offset_m: 0.002,
            ..StartPoses::nominal(&s)
        };
        let e = starts.episode_scene(&s);
        assert!((e.cup.holder_xy_m[0] - s.cup.holder_xy_m[0] - 0.003).abs() < 1e-12);
        assert!((e.egg.holder_xy_m[1] - s.egg.holder_xy_m[1] - 0.001).abs() < 1e-12);
        assert!((e.egg.radius_m - s.egg.radius_m - 0.002).abs() < 1e-12);
        let volume = (e.egg.radius_m / s.egg.radius_m).powi(3);
        assert!((e.egg.mass_kg / s.egg.mass_kg - volume).abs() < 1e-9);
        assert_eq!(starts.perceived().episode_scene(&s), s);
        assert_eq!(starts.perceived().cup_xy_m, starts.cup_xy_m);
    }
}
