//! A nominal cup grasp (closing to the cup diameter − 10 mm, as the expert does) holds the lifted cup
//! without slipping: over five seconds of holding still, the cup does not move relative to the TCP.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests may unwrap

use nalgebra::{Point3, Vector3};
use torl_hw::robot::Robot;
use torl_hw::types::Action;
use torl_sim::SimRobot;
use torl_sim::expert::{ExpertConfig, down_orientation};
use torl_sim::robot::CONTROL_PERIOD_S;
use torl_sim::scene::SceneConfig;
use torl_sim::world::StartPoses;

fn wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI
}

/// Drives the TCP through the `Robot` trait like the expert: straight moves of a commanded position and
/// yaw (world frame), one delta action per control step.
struct Script<'a> {
    robot: &'a mut SimRobot,
    position_m: Vector3<f64>,
    yaw_rad: f64,
    gripper_m: f64,
}

impl Script<'_> {
    fn step(&mut self, position_m: Vector3<f64>, yaw_rad: f64) {
        let rot = down_orientation(yaw_rad) * down_orientation(self.yaw_rad).inverse();
        let action = Action {
            delta_position_m: (position_m - self.position_m).into(),
            delta_rotation_rad: rot.scaled_axis().into(),
            gripper_m: self.gripper_m,
        };
        let applied = self.robot.write(&action).unwrap();
        assert!(
            applied.unmodified(),
            "a limit changed the scripted action: {:?}",
            applied.limits
        );
        self.robot.advance(CONTROL_PERIOD_S).unwrap();
        self.position_m = position_m;
        self.yaw_rad = yaw_rad;
    }

    fn move_to(&mut self, target: Vector3<f64>, yaw_rad: f64, speed_m_s: f64) {
        let (step, max_yaw) = (speed_m_s * CONTROL_PERIOD_S, 1.0 * CONTROL_PERIOD_S);
        loop {
            let dp = target - self.position_m;
            let dyaw = wrap(yaw_rad - self.yaw_rad);
            if dp.norm() <= 1e-12 && dyaw.abs() <= 1e-12 {
                return;
            }
            let p = if dp.norm() <= step {
                target
            } else {
                self.position_m + dp * (step / dp.norm())
            };
            self.step(p, self.yaw_rad + dyaw.clamp(-max_yaw, max_yaw));
        }
    }

    fn hold(&mut self, seconds: f64) {
        for _ in 0..(seconds / CONTROL_PERIOD_S).round() as usize {
            self.step(self.position_m, self.yaw_rad);
        }
    }

    /// The cup centre in the TCP frame of the simulated arm, m.
    fn cup_in_tcp(&self) -> Vector3<f64> {
        let w = self.robot.world();
        let p = Point3::from(w.state().cup.position_m);
        w.tcp_pose().inverse_transform_point(&p).coords
    }
}

#[test]
fn lifted_cup_does_not_slip_in_a_nominal_grasp() {
    let scene = SceneConfig::load_default().unwrap();
    let expert = ExpertConfig::default();
    let mut robot = SimRobot::new(&scene, StartPoses::nominal(&scene)).unwrap();
    robot.configure().unwrap();
    robot.activate().unwrap();
    let tcp = robot.world().tcp_pose();
    let x = tcp.rotation * Vector3::x();
    let cup = robot.world().state().cup.position_m;
    let mut s = Script {
        position_m: tcp.translation.vector,
        yaw_rad: (-x.y).atan2(-x.x),
        gripper_m: expert.open_m,
        robot: &mut robot,
    };
    let bottom = cup[2] - scene.cup.height_m / 2.0;
    let grasp = Vector3::new(cup[0], cup[1], bottom + expert.cup_grasp_height_m);
    let yaw = cup[1].atan2(cup[0]);
    let hover = grasp + Vector3::z() * expert.hover_m;
    s.move_to(
        Vector3::new(s.position_m.x, s.position_m.y, s.position_m.z.max(hover.z)),
        yaw,
        expert.travel_speed_m_s,
    );
    s.move_to(hover, yaw, expert.travel_speed_m_s);
    s.hold(0.2);
    s.move_to(grasp, yaw, 2.0 * expert.contact_speed_m_s);
    s.hold(0.2);
    s.gripper_m = 2.0 * scene.cup.radius_m - expert.cup_squeeze_m;
    s.hold(1.0);
    let state = s.robot.world().state();
    assert_eq!(
        state.pads_on_cup,
        [true, true],
        "both pads should be on the cup after closing"
    );
    s.move_to(
        grasp + Vector3::z() * 0.05,
        yaw,
        2.0 * expert.contact_speed_m_s,
    );
    // Let the lift transient die out, then measure the hold.
    s.hold(0.5);
    let state = s.robot.world().state();
    assert_eq!(
        state.pads_on_cup,
        [true, true],
        "the cup left the pads during the lift"
    );
    let lifted = state.cup.position_m[2] - scene.cup.height_m / 2.0;
    assert!(
        lifted > 0.04,
        "cup bottom only {lifted} m above the table after a 5 cm lift"
    );

    let start = s.cup_in_tcp();
    let mut worst: f64 = 0.0;
    for i in 1..=(5.0 / CONTROL_PERIOD_S).round() as usize {
        s.hold(CONTROL_PERIOD_S);
        let d = s.cup_in_tcp() - start;
        worst = worst.max(d.norm());
        if i % 20 == 0 {
            println!(
                "  after {:.0} s: cup moved {:.3?} mm in the TCP frame",
                i as f64 * CONTROL_PERIOD_S,
                d * 1e3
            );
        }
    }
    let end = s.cup_in_tcp();
    let slip = (end - start).norm();
    let state = s.robot.world().state();
    println!(
        "grip opening {:.2} mm on a {:.1} mm cup; cup-in-TCP change over 5 s: {:.3} mm (worst {:.3} mm), Δ = {:.3?} mm",
        state.gripper_m * 1e3,
        2e3 * scene.cup.radius_m,
        slip * 1e3,
        worst * 1e3,
        (end - start) * 1e3
    );
    assert_eq!(
        state.pads_on_cup,
        [true, true],
        "the cup left the pads during the hold"
    );
    assert!(
        worst < 0.002,
        "cup slipped {:.3} mm relative to the TCP within 5 s",
        worst * 1e3
    );
}
