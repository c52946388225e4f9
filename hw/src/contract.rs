//! The `Robot` contract: behaviour every backend must show, as one reusable check. Run it against each
//! implementation (`MockRobot`, `SimRobot`, the Piper emulator) so they stay interchangeable.

use crate::robot::{Lifecycle, Robot, RobotError};
use crate::types::{Action, LimitEvent};
use thiserror::Error;

/// A broken promise of the `Robot` contract.
#[derive(Debug, Error)]
#[error("robot contract violated at `{check}`: {detail}")]
pub struct ContractViolation {
    /// Which check failed.
    pub check: &'static str,
    /// What was observed.
    pub detail: String,
}

fn ensure(
    ok: bool,
    check: &'static str,
    detail: impl FnOnce() -> String,
) -> Result<(), ContractViolation> {
    if ok {
        Ok(())
    } else {
        Err(ContractViolation {
            check,
            detail: detail(),
        })
    }
}

fn must<T>(r: Result<T, RobotError>, check: &'static str) -> Result<T, ContractViolation> {
    r.map_err(|e| ContractViolation {
        check,
        detail: e.to_string(),
    })
}

/// Tolerances of the contract (backends with physics track less exactly than the mock).
#[derive(Debug, Clone, Copy)]
pub struct ContractTolerances {
    /// How far the TCP may drift while holding for one second, m.
    pub hold_drift_m: f64,
    /// How far the TCP may miss a commanded 5 cm rise after settling, m.
    pub tracking_m: f64,
    /// How far one second of `advance` calls may miss one second on the robot clock, s (simulated
    /// clocks are exact; a real-time backend sleeps to deadlines).
    pub clock_s: f64,
}

impl Default for ContractTolerances {
    fn default() -> Self {
        ContractTolerances {
            hold_drift_m: 0.002,
            tracking_m: 0.004,
            clock_s: 1e-6,
        }
    }
}

/// Runs the whole contract on a fresh, unconfigured robot.
pub fn robot_contract<R: Robot>(
    robot: &mut R,
    tol: ContractTolerances,
) -> Result<(), ContractViolation> {
    lifecycle_gates(robot)?;
    must(robot.activate(), "activate")?;
    invalid_actions_change_nothing(robot)?;
    holds_and_tracks(robot, tol)?;
    limits_are_reported(robot)?;
    must(robot.deactivate(), "deactivate")?;
    ensure(
        robot.write(&Action::hold(0.05)).is_err(),
        "write after deactivate",
        || "was accepted".into(),
    )
}

fn lifecycle_gates<R: Robot>(robot: &mut R) -> Result<(), ContractViolation> {
    ensure(
        robot.lifecycle() == Lifecycle::Unconfigured,
        "starts unconfigured",
        || format!("{:?}", robot.lifecycle()),
    )?;
    ensure(robot.read().is_err(), "read before configure", || {
        "was accepted".into()
    })?;
    ensure(
        robot.activate().is_err(),
        "activate before configure",
        || "was accepted".into(),
    )?;
    must(robot.configure(), "configure")?;
    ensure(
        robot.write(&Action::hold(0.05)).is_err(),
        "write while inactive",
        || "was accepted".into(),
    )?;
    let obs = must(robot.read(), "read while inactive")?;
    let spec = robot.spec().clone();
    ensure(
        obs.q_rad.iter().all(|q| q.is_finite()),
        "finite state",
        || format!("{:?}", obs.q_rad),
    )?;
    ensure(
        obs.q_rad
            .iter()
            .zip(spec.joint_limits_rad.iter())
            .all(|(q, (lo, hi))| *q >= lo - 1e-3 && *q <= hi + 1e-3),
        "state inside joint limits",
        || format!("{:?}", obs.q_rad),
    )?;
    ensure(
        obs.joint_stamp_s <= obs.t_s,
        "stamp not in the future",
        || format!("{} > {}", obs.joint_stamp_s, obs.t_s),
    )?;
    ensure(
        robot.advance(0.0).is_err() && robot.advance(f64::NAN).is_err(),
        "bad period refused",
        || "zero or NaN period accepted".into(),
    )
}

fn invalid_actions_change_nothing<R: Robot>(robot: &mut R) -> Result<(), ContractViolation> {
    let before = must(robot.read(), "read")?;
    let mut nan = Action::hold(before.gripper_m.clamp(0.0, 0.07));
    nan.delta_position_m[1] = f64::NAN;
    ensure(
        matches!(robot.write(&nan), Err(RobotError::InvalidAction(_))),
        "NaN action refused",
        || "accepted".into(),
    )?;
    let wide = Action::hold(robot.spec().gripper_range_m.1 + 0.01);
    ensure(
        matches!(robot.write(&wide), Err(RobotError::InvalidAction(_))),
        "gripper range refused",
        || "accepted".into(),
    )?;
    let after = must(robot.read(), "read")?;
    // Real-time backends' clocks move on between the reads; the state must not.
    let moved = before
        .q_rad
        .iter()
        .zip(after.q_rad)
        .map(|(a, b)| (a - b).abs())
        .fold((before.gripper_m - after.gripper_m).abs(), f64::max);
    ensure(moved <= STILL_RAD, "refused action changed nothing", || {
        format!("state moved by {moved}")
    })
}

/// How much the measured joints (rad) and gripper (m) may differ between two reads of a robot
/// that was commanded nothing (feedback quantisation: 0.001° and 0.001 mm on the Piper).
const STILL_RAD: f64 = 1e-4;

fn settle<R: Robot>(robot: &mut R, action: &Action, steps: usize) -> Result<(), ContractViolation> {
    let period = robot.spec().control_period_s;
    for _ in 0..steps {
        must(robot.write(action), "write")?;
        must(robot.advance(period), "advance")?;
    }
    Ok(())
}

fn holds_and_tracks<R: Robot>(
    robot: &mut R,
    tol: ContractTolerances,
) -> Result<(), ContractViolation> {
    let period = robot.spec().control_period_s;
    let start = must(robot.read(), "read")?;
    let hold = Action::hold(start.gripper_m.clamp(0.0, 0.07));
    let t0 = robot.now_s();
    let steps = (1.0 / period).round() as usize;
    settle(robot, &hold, steps)?;
    let held = must(robot.read(), "read")?;
    ensure(
        (robot.now_s() - t0 - steps as f64 * period).abs() < tol.clock_s,
        "advance moves the clock",
        || {
            format!(
                "clock moved {} s for {} s",
                robot.now_s() - t0,
                steps as f64 * period
            )
        },
    )?;
    let drift = (held.ee_pose.position() - start.ee_pose.position()).norm();
    ensure(drift < tol.hold_drift_m, "holds pose", || {
        format!("drifted {drift:.4} m in 1 s")
    })?;
    let mut up = hold;
    up.delta_position_m = [0.0, 0.0, 0.005];
    settle(robot, &up, 10)?;
    settle(robot, &hold, steps)?;
    let risen = must(robot.read(), "read")?;
    let dz = risen.ee_pose.position_m[2] - held.ee_pose.position_m[2];
    ensure(
        (dz - 0.05).abs() < tol.tracking_m,
        "tracks a Cartesian step",
        || format!("rose {dz:.4} m of 0.05"),
    )
}

fn limits_are_reported<R: Robot>(robot: &mut R) -> Result<(), ContractViolation> {
    let obs = must(robot.read(), "read")?;
    let mut big = Action::hold(obs.gripper_m.clamp(0.0, 0.07));
    big.delta_position_m = [0.0, 0.0, 1.0];
    let applied = must(robot.write(&big), "write")?;
    ensure(
        applied.limits.contains(&LimitEvent::TranslationStep),
        "clamping is reported",
        || format!("{:?}", applied.limits),
    )?;
    let mut down = big;
    down.delta_position_m = [0.0, 0.0, -1.0];
    must(robot.write(&down), "write").map(|_| ())
}
