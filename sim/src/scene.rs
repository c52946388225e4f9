//! The scene file: every physical quantity of the latch-box world (geometry, masses, friction,
//! tolerances, thresholds, start regions) and the named shift presets, loaded from TOML and validated.
//! Nothing physical is hard-coded in the world builder; it all comes from here.

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Errors loading or validating a scene. Each names the file and, where it applies, the field.
#[derive(Debug, Error)]
pub enum SceneError {
    /// The file could not be read.
    #[error("cannot read scene file {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The TOML did not parse or did not match the schema (unknown field, wrong type).
    #[error("scene file {path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message (names the field and line).
        message: String,
    },
    /// A value is out of its allowed range.
    #[error("scene file {path}: field `{field}` {detail}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// Dotted field name, e.g. `cup.mass_kg`.
        field: String,
        /// What is wrong.
        detail: String,
    },
    /// No scene file was found where the search looked.
    #[error(transparent)]
    NotFound(#[from] torl_hw::assets::NotFound),
    /// A `--shift` name that the scene does not define.
    #[error("scene file {path} has no shift preset `{name}` (available: {available})")]
    UnknownShift {
        /// The file.
        path: PathBuf,
        /// The requested name.
        name: String,
        /// Comma-separated preset names.
        available: String,
    },
}

/// Physics integration settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhysicsConfig {
    /// Physics step, s (≤ 0.002). Default scene: 0.001.
    pub dt_s: f64,
    /// Solver substeps per step (rapier's `num_solver_iterations`). Default scene: 4.
    pub substeps: usize,
    /// Gravity magnitude along −z, m/s². Default scene: 9.81.
    pub gravity_m_s2: f64,
    /// Contact constraint natural frequency, Hz (rapier default 30; stiffer contacts penetrate less).
    /// Default scene: 30.
    pub contact_natural_frequency_hz: f64,
    /// Contact constraint damping ratio (rapier default 10). Default scene: 10.
    pub contact_damping_ratio: f64,
}

/// Arm drive settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmConfig {
    /// URDF path, relative to the scene file. Default scene: `piper.urdf`.
    pub urdf: PathBuf,
    /// Height of the robot base (on its pedestal) above the table top, m. Default scene: 0.2. The robot
    /// base frame is the world frame shifted up by this much (no rotation).
    pub base_height_m: f64,
    /// Initial joint positions, rad.
    pub q_initial_rad: [f64; 6],
    /// Joint servo stiffness, N·m/rad. Default scene: 3000.
    pub kp_nm_per_rad: f64,
    /// Joint servo damping, N·m·s/rad. Default scene: 60.
    pub kd_nms_per_rad: f64,
    /// Joint torque limits, N·m.
    pub max_torque_nm: [f64; 6],
    /// The joint servo's velocity feed-forward on the last physics step of each control period
    /// (docs/contact-sim.md §2.1). Default scene: `drop_at_period_end`.
    #[serde(default)]
    pub servo_feedforward: ServoFeedForward,
}

/// How [`crate::SimRobot`]'s joint servo treats its velocity feed-forward at the end of a control
/// period (docs/contact-sim.md §2.1). Each 50 ms command is interpolated at the physics step, with
/// the segment's velocity as the motors' velocity target.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ServoFeedForward {
    /// Zero on the period's last step: the arm is braked for one physics step every period, a
    /// 20 Hz jolt no servo following a command stream has. Every figure measured before this
    /// option existed used it, so it stays the default until the studies built on it are re-run.
    #[default]
    DropAtPeriodEnd,
    /// The segment's velocity through the period's last step, zero only once the arm holds past
    /// the period: what a servo following a command stream does, and what the world behind the
    /// emulated rig does (`crate::follower`).
    ThroughPeriod,
}

/// Gripper drive and pad settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GripperConfig {
    /// Leading-finger position stiffness, N/m. Default scene: 2000.
    pub kp_n_per_m: f64,
    /// Leading-finger damping, N·s/m. Default scene: 20.
    pub kd_ns_per_m: f64,
    /// Squeeze force limit of the leading finger, N. Default scene: 15.
    pub max_force_n: f64,
    /// Stiffness of the following finger that mirrors the leader, N/m. Default scene: 20000.
    pub mimic_kp_n_per_m: f64,
    /// Damping of the following finger, N·s/m. Default scene: 200.
    pub mimic_kd_ns_per_m: f64,
    /// Opening speed limit of the commanded opening, m/s. Default scene: 0.08.
    pub speed_m_s: f64,
    /// Initial opening between the pads, m. Default scene: 0.06.
    pub initial_opening_m: f64,
    /// Pad size `[width (finger x), length (along the finger), thickness]`, m. Default scene: [0.0185, 0.021, 0.004].
    pub pad_size_m: [f64; 3],
    /// Pad friction coefficient. Default scene: 0.8.
    pub pad_friction: f64,
}

/// Table settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TableConfig {
    /// Table friction coefficient. Default scene: 0.6.
    pub friction: f64,
}

/// A rectangular start region: centre and half extents in the base frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StartRegion {
    /// Centre `[x, y]`, m.
    pub center_xy_m: [f64; 2],
    /// Half extents `[x, y]`, m (0 = fixed start).
    pub half_extent_xy_m: [f64; 2],
}

/// The coffee cup and its holder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CupConfig {
    /// Cup radius, m. Default scene: 0.025.
    pub radius_m: f64,
    /// Cup height, m. Default scene: 0.08.
    pub height_m: f64,
    /// Cup mass, kg. Default scene: 0.12.
    pub mass_kg: f64,
    /// Cup friction coefficient. Default scene: 0.8.
    pub friction: f64,
    /// Where the cup starts.
    pub start: StartRegion,
    /// Holder centre `[x, y]`, m.
    pub holder_xy_m: [f64; 2],
    /// Radial clearance between cup and holder wall, m (> 0). Default scene: 0.003.
    pub holder_clearance_m: f64,
    /// Holder depth (wall height above the table), m. Default scene: 0.04.
    pub holder_depth_m: f64,
    /// Holder wall thickness, m. Default scene: 0.006.
    pub holder_wall_m: f64,
    /// Radial width (= height) of the 45° lead-in chamfer at the top of the holder wall, m. Default scene: 0.003.
    pub holder_chamfer_m: f64,
    /// Wall segments making up the holder ring. Default scene: 16.
    pub holder_segments: usize,
    /// Holder friction coefficient. Default scene: 0.4.
    pub holder_friction: f64,
    /// Per-episode registration error `[x, y]` of the holder: each episode draws its offset from
    /// `holder_xy_m` uniformly in ±this, seeded, while the reference still plans with
    /// `holder_xy_m` (a fixture re-clamped or bumped between episodes), m. Default scene: [0, 0].
    pub holder_jitter_xy_m: [f64; 2],
}

/// The hinged latch with keeper and detent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LatchConfig {
    /// Hinge axis position `[x, y]`, m (the axis is vertical).
    pub hinge_xy_m: [f64; 2],
    /// Direction of the latch arm at angle 0, rad about +z.
    pub rest_yaw_rad: f64,
    /// Height of the arm's underside above the table, m. Default scene: 0.04.
    pub arm_height_m: f64,
    /// Hinge-to-handle distance, m. Default scene: 0.08.
    pub arm_length_m: f64,
    /// Arm cross-section `[width, thickness]`, m. Default scene: [0.015, 0.01].
    pub arm_section_m: [f64; 2],
    /// Handle (vertical peg at the arm tip) radius, m. Default scene: 0.006.
    pub handle_radius_m: f64,
    /// Handle height above the arm, m. Default scene: 0.04.
    pub handle_height_m: f64,
    /// Latch mass, kg. Default scene: 0.05.
    pub mass_kg: f64,
    /// Hinge travel limit, rad (angle 0 = open). Default scene: 1.4.
    pub travel_rad: f64,
    /// Angle past which the keeper catches the latch (the detent edge), rad. Default scene: 1.2.
    pub lock_angle_rad: f64,
    /// Per-episode offset `[lo, hi]` of the keeper's locking edge from `lock_angle_rad`, rad (a
    /// worn or re-seated keeper): each episode draws its own offset uniformly from it, seeded; the
    /// reference still plans with `lock_angle_rad`. Default scene: [0, 0].
    pub lock_jitter_rad: [f64; 2],
    /// Return-spring stiffness toward open, N·m/rad. Default scene: 0.5.
    pub spring_nm_per_rad: f64,
    /// Return-spring damping, N·m·s/rad. Default scene: 0.01.
    pub spring_damping_nms_per_rad: f64,
    /// Largest torque of the return spring / detent, N·m. Default scene: 0.2.
    pub detent_torque_nm: f64,
    /// Latch friction coefficient. Default scene: 0.8.
    pub friction: f64,
}

/// The fragile egg, its start nest and its holder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EggConfig {
    /// Radius (the egg is a ball with angular damping), m. Default scene: 0.022.
    pub radius_m: f64,
    /// Mass, kg. Default scene: 0.06.
    pub mass_kg: f64,
    /// Friction coefficient. Default scene: 0.8.
    pub friction: f64,
    /// Break threshold: mean contact force from any one contact partner over the window, N. Default scene: 8.
    pub break_force_n: f64,
    /// Window of the break rule, s (a whole number of steps). Default scene: 0.01.
    pub break_window_s: f64,
    /// Where the egg's nest starts.
    pub start: StartRegion,
    /// Holder centre `[x, y]`, m.
    pub holder_xy_m: [f64; 2],
    /// Radius of the circle of seat balls the egg rests on (nest and holder), m. Default scene: 0.018.
    pub seat_radius_m: f64,
    /// Radius of each seat ball, m. Default scene: 0.006.
    pub seat_ball_radius_m: f64,
    /// Number of seat balls. Default scene: 6.
    pub seat_balls: usize,
    /// Per-episode registration error `[x, y]` of the holder (the nest the egg is placed on): each
    /// episode draws its offset from `holder_xy_m` uniformly in ±this, seeded; the reference still
    /// plans with `holder_xy_m`, m. Default scene: [0, 0].
    pub holder_jitter_xy_m: [f64; 2],
    /// Per-episode size variation `[lo, hi]` of the egg radius from `radius_m` (eggs differ from
    /// one to the next; the mass scales with the volume): each episode draws its offset uniformly,
    /// seeded; the reference still plans its grip for `radius_m`, m. Default scene: [0, 0].
    pub radius_jitter_m: [f64; 2],
}

/// Success/failure thresholds of the task predicates (docs/design.md §4.5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CriteriaConfig {
    /// A seated cup's bottom is at most this far above the holder floor, m. Default scene: 0.004.
    pub seat_tolerance_m: f64,
    /// Tilt beyond which an object counts as tilted over, rad. Default scene: 0.26 (15°).
    pub large_tilt_rad: f64,
    /// Speed below which an object counts as at rest, m/s. Default scene: 0.01.
    pub rest_speed_m_s: f64,
    /// Time an outcome must hold with the gripper off the object before it counts, s. Default scene: 0.5.
    pub settle_s: f64,
    /// Windowed contact force between the robot and a fixture that counts as unsafe, N. Default scene: 40.
    pub unsafe_contact_force_n: f64,
    /// Windowed egg–holder contact force while the egg is still grasped that counts as a holder collision, N.
    /// Default scene: 2.2 (a seated egg weighs 0.59 N).
    pub holder_collision_force_n: f64,
    /// Window over which contact forces are averaged for the unsafe rule, s. Default scene: 0.01.
    pub force_window_s: f64,
    /// Fraction of the lock angle a latch must have reached before a return counts as a rebound. Default scene: 0.4.
    pub rebound_fraction: f64,
    /// Episode time limits `[cup, latch, egg, full]`, s.
    pub time_limit_s: [f64; 4],
}

/// The whole scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneConfig {
    /// Scene name.
    pub name: String,
    /// Physics integration.
    pub physics: PhysicsConfig,
    /// Arm drive.
    pub arm: ArmConfig,
    /// Gripper drive and pads.
    pub gripper: GripperConfig,
    /// Table.
    pub table: TableConfig,
    /// Cup and holder.
    pub cup: CupConfig,
    /// Latch.
    pub latch: LatchConfig,
    /// Egg, nest and holder.
    pub egg: EggConfig,
    /// Task criteria.
    pub criteria: CriteriaConfig,
    /// Tactile pads: taxel grid and sensor model.
    pub tactile: crate::tactile::TactileConfig,
    /// Host-side safety limits applied to every command (robot base frame).
    #[serde(default)]
    pub safety: torl_hw::safety::SafetyLimits,
    /// Named shift presets: partial scenes merged over this one by `--shift NAME`.
    #[serde(default)]
    pub shifts: toml::Table,
    /// Directory the scene was loaded from (to resolve the URDF); not part of the file.
    #[serde(skip)]
    pub base_dir: PathBuf,
}

/// File name of the default scene.
pub const DEFAULT_SCENE_FILE: &str = "latch_box.toml";

/// The built-in default scene, `<built-in>/latch_box.toml`: the copy of the workspace's
/// `scenes/latch_box.toml` compiled into the binary, whose `piper.urdf` is the built-in copy too
/// (see [`torl_hw::assets`]). What tests load; the command line's default is [`find_scene`].
pub fn default_scene_path() -> PathBuf {
    torl_hw::assets::builtin_path(DEFAULT_SCENE_FILE)
}

/// The default scene file as the command line finds it: `latch_box.toml` in the `TORL_SCENES`
/// directories when that is set, else in `./scenes/`, `<exe dir>/../share/torl/scenes/`,
/// `<exe dir>/scenes/`, else the built-in copy ([`torl_hw::assets`] has the details). An error
/// names every place looked.
pub fn find_scene() -> Result<PathBuf, SceneError> {
    Ok(torl_hw::assets::find(DEFAULT_SCENE_FILE)?)
}

impl SceneConfig {
    /// Loads a scene file, optionally applies a shift preset, and validates every field.
    pub fn load(path: &Path, shift: Option<&str>) -> Result<Self, SceneError> {
        let text = torl_hw::assets::read_to_string(path).map_err(|source| SceneError::Io {
            path: path.into(),
            source,
        })?;
        let parse_error = |e: toml::de::Error| SceneError::Parse {
            path: path.into(),
            message: e.to_string(),
        };
        // Deserialise the file itself first, so schema errors carry its line and column.
        let mut scene: SceneConfig = toml::from_str(&text).map_err(parse_error)?;
        if let Some(name) = shift {
            let mut table: toml::Table = text.parse().map_err(parse_error)?;
            apply_shift(&mut table, name, path)?;
            scene = toml::Value::Table(table).try_into().map_err(parse_error)?;
        }
        scene.base_dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        scene.validate(path)?;
        Ok(scene)
    }

    /// Loads the built-in default scene ([`default_scene_path`]).
    pub fn load_default() -> Result<Self, SceneError> {
        Self::load(&default_scene_path(), None)
    }

    /// The URDF file the arm is built from (relative paths are relative to the scene file).
    pub fn urdf_path(&self) -> PathBuf {
        self.base_dir.join(&self.arm.urdf)
    }

    /// What the rig takes from this scene: its safety limits, its start pose
    /// (`arm.q_initial_rad`) and its URDF.
    pub fn rig_config(&self) -> torl_hw::rig::RigConfig {
        torl_hw::rig::RigConfig {
            safety: self.safety.clone(),
            start_pose_rad: self.arm.q_initial_rad,
            urdf: self.urdf_path(),
        }
    }

    /// Names of the shift presets.
    pub fn shift_names(&self) -> Vec<String> {
        self.shifts.keys().cloned().collect()
    }

    /// Checks every range constraint; the first violation is returned with its field name.
    pub fn validate(&self, path: &Path) -> Result<(), SceneError> {
        let mut v = Validator { path, error: None };
        self.validate_physics(&mut v);
        self.validate_arm(&mut v);
        self.validate_objects(&mut v);
        self.validate_criteria(&mut v);
        self.validate_tactile(&mut v);
        v.error.map_or(Ok(()), Err)
    }

    fn validate_physics(&self, v: &mut Validator) {
        let p = &self.physics;
        v.range("physics.dt_s", p.dt_s, 1e-5, 0.002);
        v.check(
            "physics.substeps",
            p.substeps >= 1 && p.substeps <= 32,
            "must be in 1..=32",
            p.substeps,
        );
        v.nonneg("physics.gravity_m_s2", p.gravity_m_s2);
        v.positive(
            "physics.contact_natural_frequency_hz",
            p.contact_natural_frequency_hz,
        );
        v.positive("physics.contact_damping_ratio", p.contact_damping_ratio);
    }

    fn validate_arm(&self, v: &mut Validator) {
        let a = &self.arm;
        v.nonneg("arm.base_height_m", a.base_height_m);
        v.positive("arm.kp_nm_per_rad", a.kp_nm_per_rad);
        v.nonneg("arm.kd_nms_per_rad", a.kd_nms_per_rad);
        for t in a.max_torque_nm {
            v.positive("arm.max_torque_nm", t);
        }
        let g = &self.gripper;
        v.positive("gripper.kp_n_per_m", g.kp_n_per_m);
        v.nonneg("gripper.kd_ns_per_m", g.kd_ns_per_m);
        v.positive("gripper.max_force_n", g.max_force_n);
        v.positive("gripper.mimic_kp_n_per_m", g.mimic_kp_n_per_m);
        v.nonneg("gripper.mimic_kd_ns_per_m", g.mimic_kd_ns_per_m);
        v.positive("gripper.speed_m_s", g.speed_m_s);
        v.range("gripper.initial_opening_m", g.initial_opening_m, 0.0, 0.07);
        for s in g.pad_size_m {
            v.positive("gripper.pad_size_m", s);
        }
        v.nonneg("gripper.pad_friction", g.pad_friction);
        v.nonneg("table.friction", self.table.friction);
    }

    fn validate_objects(&self, v: &mut Validator) {
        let c = &self.cup;
        v.positive("cup.radius_m", c.radius_m);
        v.positive("cup.height_m", c.height_m);
        v.positive("cup.mass_kg", c.mass_kg);
        v.nonneg("cup.friction", c.friction);
        v.region("cup.start", &c.start);
        v.positive("cup.holder_clearance_m", c.holder_clearance_m);
        v.positive("cup.holder_depth_m", c.holder_depth_m);
        v.positive("cup.holder_wall_m", c.holder_wall_m);
        v.range(
            "cup.holder_chamfer_m",
            c.holder_chamfer_m,
            0.0,
            0.5 * c.holder_depth_m,
        );
        v.check(
            "cup.holder_segments",
            c.holder_segments >= 6,
            "must be at least 6",
            c.holder_segments,
        );
        v.nonneg("cup.holder_friction", c.holder_friction);
        for (i, h) in c.holder_jitter_xy_m.iter().enumerate() {
            v.range(
                &format!("cup.holder_jitter_xy_m[{i}]"),
                *h,
                0.0,
                c.holder_wall_m + c.holder_clearance_m,
            );
        }
        let l = &self.latch;
        v.positive("latch.arm_length_m", l.arm_length_m);
        v.positive("latch.arm_height_m", l.arm_height_m);
        v.positive("latch.handle_radius_m", l.handle_radius_m);
        v.positive("latch.handle_height_m", l.handle_height_m);
        v.positive("latch.mass_kg", l.mass_kg);
        v.positive("latch.travel_rad", l.travel_rad);
        v.range("latch.lock_angle_rad", l.lock_angle_rad, 1e-3, l.travel_rad);
        let [lo, hi] = l.lock_jitter_rad;
        v.range(
            "latch.lock_jitter_rad[0]",
            lo,
            1e-3 - l.lock_angle_rad,
            0.0_f64.min(hi),
        );
        v.range(
            "latch.lock_jitter_rad[1]",
            hi,
            lo.max(0.0),
            l.travel_rad - l.lock_angle_rad,
        );
        v.nonneg("latch.spring_nm_per_rad", l.spring_nm_per_rad);
        v.nonneg("latch.detent_torque_nm", l.detent_torque_nm);
        let e = &self.egg;
        v.positive("egg.radius_m", e.radius_m);
        v.positive("egg.mass_kg", e.mass_kg);
        v.positive("egg.break_force_n", e.break_force_n);
        v.positive("egg.break_window_s", e.break_window_s);
        v.region("egg.start", &e.start);
        v.range("egg.seat_radius_m", e.seat_radius_m, 1e-3, e.radius_m);
        v.positive("egg.seat_ball_radius_m", e.seat_ball_radius_m);
        v.check(
            "egg.seat_balls",
            e.seat_balls >= 3,
            "must be at least 3",
            e.seat_balls,
        );
        for (i, h) in e.holder_jitter_xy_m.iter().enumerate() {
            v.range(&format!("egg.holder_jitter_xy_m[{i}]"), *h, 0.0, e.radius_m);
        }
        let [lo, hi] = e.radius_jitter_m;
        v.range(
            "egg.radius_jitter_m[0]",
            lo,
            e.seat_radius_m - e.radius_m + 1e-3,
            0.0_f64.min(hi),
        );
        v.range("egg.radius_jitter_m[1]", hi, lo.max(0.0), 0.5 * e.radius_m);
    }

    fn validate_tactile(&self, v: &mut Validator) {
        let t = &self.tactile;
        v.check("tactile.rows", t.rows >= 1, "must be at least 1", t.rows);
        v.check("tactile.cols", t.cols >= 1, "must be at least 1", t.cols);
        v.positive("tactile.kernel_sigma_m", t.kernel_sigma_m);
        if let Err((field, detail)) = t.sensor.check() {
            v.fail(&format!("tactile.sensor.{field}"), detail);
        }
    }

    fn validate_criteria(&self, v: &mut Validator) {
        let c = &self.criteria;
        v.positive("criteria.seat_tolerance_m", c.seat_tolerance_m);
        v.positive("criteria.large_tilt_rad", c.large_tilt_rad);
        v.positive("criteria.rest_speed_m_s", c.rest_speed_m_s);
        v.nonneg("criteria.settle_s", c.settle_s);
        v.positive("criteria.unsafe_contact_force_n", c.unsafe_contact_force_n);
        v.positive("criteria.force_window_s", c.force_window_s);
        v.positive(
            "criteria.holder_collision_force_n",
            c.holder_collision_force_n,
        );
        v.range("criteria.rebound_fraction", c.rebound_fraction, 0.0, 1.0);
        for t in c.time_limit_s {
            v.positive("criteria.time_limit_s", t);
        }
    }
}

/// Collects the first validation error.
struct Validator<'a> {
    path: &'a Path,
    error: Option<SceneError>,
}

impl Validator<'_> {
    fn check(&mut self, field: &str, ok: bool, rule: &str, value: impl std::fmt::Display) {
        if !ok && self.error.is_none() {
            self.error = Some(SceneError::Invalid {
                path: self.path.into(),
                field: field.into(),
                detail: format!("{rule} (got {value})"),
            });
        }
    }
    fn fail(&mut self, field: &str, detail: String) {
        if self.error.is_none() {
            self.error = Some(SceneError::Invalid {
                path: self.path.into(),
                field: field.into(),
                detail,
            });
        }
    }
    fn positive(&mut self, field: &str, x: f64) {
        self.check(field, x.is_finite() && x > 0.0, "must be > 0", x);
    }
    fn nonneg(&mut self, field: &str, x: f64) {
        self.check(field, x.is_finite() && x >= 0.0, "must be >= 0", x);
    }
    fn range(&mut self, field: &str, x: f64, lo: f64, hi: f64) {
        self.check(
            field,
            x.is_finite() && x >= lo && x <= hi,
            &format!("must be in [{lo}, {hi}]"),
            x,
        );
    }
    fn region(&mut self, field: &str, r: &StartRegion) {
        for h in r.half_extent_xy_m {
            self.nonneg(&format!("{field}.half_extent_xy_m"), h);
        }
    }
}

/// Deep-merges the shift preset `name` over the scene table.
fn apply_shift(table: &mut toml::Table, name: &str, path: &Path) -> Result<(), SceneError> {
    let shifts = table
        .get("shifts")
        .and_then(toml::Value::as_table)
        .cloned()
        .unwrap_or_default();
    let Some(toml::Value::Table(preset)) = shifts.get(name) else {
        let available = shifts.keys().cloned().collect::<Vec<_>>().join(", ");
        return Err(SceneError::UnknownShift {
            path: path.into(),
            name: name.into(),
            available,
        });
    };
    merge_toml(table, preset, "").map_err(|field| SceneError::Invalid {
        path: path.into(),
        field: format!("shifts.*.{field}"),
        detail: "overrides a field the scene does not have".into(),
    })
}

/// Deep-merges `over` into `base`: tables merge key by key, any other value replaces the old one.
/// A key `base` does not have is refused: the error is its dotted path (after `prefix`). Shared
/// by shift presets and every TOML settings override.
pub fn merge_toml(base: &mut toml::Table, over: &toml::Table, prefix: &str) -> Result<(), String> {
    for (key, value) in over {
        let field = if prefix.is_empty() {
            key.clone()
        } else {
            format!("{prefix}.{key}")
        };
        match (base.get_mut(key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge_toml(b, o, &field)?,
            (Some(slot), v) => *slot = v.clone(),
            (None, _) => return Err(field),
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_scene_loads_and_validates() {
        let s = SceneConfig::load_default().unwrap();
        assert!(torl_hw::description::RobotDescription::from_urdf_file(&s.urdf_path()).is_ok());
        assert!(!s.shift_names().is_empty());
    }

    #[test]
    fn the_built_in_scene_is_the_workspace_file() {
        let on_disk = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenes/latch_box.toml");
        let from_disk = SceneConfig::load(Path::new(on_disk), None).unwrap();
        let built_in = SceneConfig::load_default().unwrap();
        assert_eq!(
            SceneConfig {
                base_dir: PathBuf::new(),
                ..from_disk
            },
            SceneConfig {
                base_dir: PathBuf::new(),
                ..built_in
            }
        );
    }

    #[test]
    fn the_built_in_scene_gives_the_rig_its_defaults() {
        let rig = SceneConfig::load_default().unwrap().rig_config();
        assert_eq!(rig, torl_hw::rig::RigConfig::default());
    }

    #[test]
    fn every_shift_preset_applies() {
        let s = SceneConfig::load_default().unwrap();
        for name in s.shift_names() {
            let shifted = SceneConfig::load(&default_scene_path(), Some(&name)).unwrap();
            assert!(
                shifted != s || name == "nominal",
                "shift {name} changed nothing"
            );
        }
    }

    #[test]
    fn unknown_shift_names_the_available_ones() {
        let e = SceneConfig::load(&default_scene_path(), Some("nope")).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("nope") && msg.contains("latch_box.toml"),
            "{msg}"
        );
    }
}
