//! Virtual 6 × 8 tactile pads on both fingertips (docs/design.md §5). Each physics step's solver contacts on a pad
//! collider (point, normal impulse and friction impulse ÷ dt) are expressed in the pad frame, spread onto
//! the taxel grid ([`model`]) and read through a sensor with its own rate, noise, drift, gain error and
//! saturation ([`sensor`]). The fingertip wrench is the sum of taxel forces and their moments about the pad
//! centre.
//!
//! # Pad frame
//! Origin at the centre of the pad's contact face; **x** across the finger (18.5 mm), **y** along the
//! finger toward its tip (21 mm), **z** the normal *into* the pad. A pressing object gives `fz > 0`;
//! `fx`, `fy` are the shear forces. Forces are those exerted *on* the pad, in N; torques in N·m.
//! Taxels are row-major: 6 rows along x, 8 columns along y.

pub mod bench;
pub mod model;
pub mod sensor;

use crate::seed::{Stream, derive};
use crate::world::convert::to_isometry;
use model::{PadContact, PadGeometry, spread, wrench};
use nalgebra::{Isometry3, Point3, Vector3};
use rapier3d::prelude::*;
use sensor::{PadReading, PadSensor, SensorConfig};
use serde::{Deserialize, Serialize};

/// The tactile section of the scene file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TactileConfig {
    /// Taxel rows across the finger (pad x). Default scene: 6.
    pub rows: usize,
    /// Taxel columns along the finger (pad y). Default scene: 8.
    pub cols: usize,
    /// Width of the elastomer spreading kernel (Gaussian σ), m. Default scene: 0.0015.
    pub kernel_sigma_m: f64,
    /// The sensor model.
    pub sensor: SensorConfig,
}

/// The taxel grid of the scene's `tactile` section on pads of `pad_size_m` (`[width, length,
/// thickness]`), and both pads' sensors with their noise drawn from `seed`.
pub fn pad_sensors(
    cfg: &TactileConfig,
    pad_size_m: [f64; 3],
    seed: u64,
) -> (PadGeometry, [PadSensor; 2]) {
    let geometry = PadGeometry {
        width_m: pad_size_m[0],
        length_m: pad_size_m[1],
        rows: cfg.rows,
        cols: cfg.cols,
        kernel_sigma_m: cfg.kernel_sigma_m,
    };
    let sensors = [0, 1].map(|k| {
        PadSensor::new(
            &cfg.sensor,
            k,
            &geometry,
            derive(seed, Stream::Sensor, k as u64),
        )
    });
    (geometry, sensors)
}

/// The pads of one world: geometry, where each pad sits on its finger, and the two sensors.
pub struct Pads {
    geometry: PadGeometry,
    sensors: [PadSensor; 2],
    truth: [Vec<[f64; 3]>; 2],
    contacts: [Vec<PadContact>; 2],
}

impl Pads {
    /// Pads of `pad_size_m = [width, length, thickness]` with the scene's grid and sensor; `seed` seeds the noise.
    pub fn new(cfg: &TactileConfig, pad_size_m: [f64; 3], seed: u64) -> Self {
        let (geometry, sensors) = pad_sensors(cfg, pad_size_m, seed);
        let n = geometry.taxels();
        Pads {
            geometry,
            sensors,
            truth: [vec![[0.0; 3]; n], vec![[0.0; 3]; n]],
            contacts: [Vec::new(), Vec::new()],
        }
    }

    /// The taxel grid.
    pub fn geometry(&self) -> &PadGeometry {
        &self.geometry
    }

    /// True when a sensor sample is due at `t_s` (both pads sample together).
    pub fn due(&self, t_s: f64) -> bool {
        self.sensors[0].due(t_s)
    }

    /// Reads pad `k`'s solver contacts, spreads them onto its taxels (the truth) and samples its sensor.
    /// `pad_frame` is the pad frame in the world.
    pub fn update(
        &mut self,
        k: usize,
        t_s: f64,
        physics: &PhysicsWorld,
        pad: ColliderHandle,
        pad_frame: &Isometry3<f64>,
    ) {
        self.contacts[k].clear();
        read_contacts(physics, pad, pad_frame, &mut self.contacts[k]);
        spread(&self.geometry, &self.contacts[k], &mut self.truth[k]);
        self.sensors[k].sample(t_s, &self.geometry, &self.truth[k]);
    }

    /// The true (noise-free) taxel map of pad `k` at the last update, N.
    pub fn true_taxels(&self, k: usize) -> &[[f64; 3]] {
        &self.truth[k]
    }

    /// The solver contacts on pad `k` at the last update (pad frame).
    pub fn contacts(&self, k: usize) -> &[PadContact] {
        &self.contacts[k]
    }

    /// The true wrench of pad `k` at the last update `[fx, fy, fz, τx, τy, τz]`.
    pub fn true_wrench(&self, k: usize) -> [f64; 6] {
        wrench(&self.geometry, &self.truth[k])
    }

    /// The latest sensor reading of pad `k` (None before the first sample).
    pub fn reading(&self, k: usize) -> Option<&PadReading> {
        self.sensors[k].latest()
    }
}

/// Solver contacts on `pad` as forces on the pad, in the pad frame. Normal: impulse ÷ dt along the manifold
/// normal (the per-step total). Friction: pairs with a multibody link use per-point Coulomb friction, whose
/// last-substep impulse is `warmstart_tangent_world`; × substeps ÷ dt gives the step's force (exact in steady
/// state, approximate during impacts — docs/contact-sim.md §2).
pub fn read_contacts(
    physics: &PhysicsWorld,
    pad: ColliderHandle,
    pad_frame: &Isometry3<f64>,
    out: &mut Vec<PadContact>,
) {
    let dt = physics.integration_parameters.dt as f64;
    let substeps = physics.integration_parameters.num_solver_iterations as f64;
    let Some(pad_collider) = physics.colliders.get(pad) else {
        return;
    };
    let collider_pose = to_isometry(pad_collider.position());
    let to_pad = pad_frame.inverse();
    for pair in physics.narrow_phase.contact_pairs_with(pad) {
        let pad_is_first = pair.collider1 == pad;
        // Impulses push collider2 along +normal; friction impulses are those applied to collider1.
        let (normal_sign, friction_sign) = if pad_is_first {
            (-1.0, 1.0)
        } else {
            (1.0, -1.0)
        };
        for m in pair.solver_manifolds() {
            let n = m.data.normal;
            let normal = Vector3::new(n.x as f64, n.y as f64, n.z as f64);
            for p in m.points.iter().filter(|p| p.data.impulse > 0.0) {
                let local = if pad_is_first { p.local_p1 } else { p.local_p2 };
                let world_point =
                    collider_pose * Point3::new(local.x as f64, local.y as f64, local.z as f64);
                let w = p.data.warmstart_tangent_world;
                let friction = Vector3::new(w.x as f64, w.y as f64, w.z as f64)
                    * (friction_sign * substeps / dt);
                let force = normal * (normal_sign * p.data.impulse as f64 / dt) + friction;
                let point = to_pad * world_point;
                let force = to_pad * force;
                out.push(PadContact {
                    point_m: [point.x, point.y, point.z],
                    force_n: [force.x, force.y, force.z],
                });
            }
        }
    }
}
