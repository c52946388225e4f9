//! The one way the command line names a value of a domain enum (task, policy, backend, device,
//! reference variant, window, router, adaptation variant, perturbation, operator profile). Each
//! type implements [`Choice`] once, here; every option takes it through [`choice`], so `--help`
//! lists the accepted values and a bad one fails with clap's error naming them. The domain crates
//! stay free of clap.

use clap::builder::{PossibleValue, PossibleValuesParser, TypedValueParser};
use std::marker::PhantomData;
use torl_experiments::adapt::config::{Router, Variant, Window};
use torl_experiments::run::PolicyKind;
use torl_policy::backend::Backend;
use torl_policy::wrench_ref::config::RefVariant;
use torl_sim::expert::Perturbation;
use torl_sim::operator::OperatorProfile;
use torl_sim::task::Task;

/// A domain enum as the command line names it.
pub trait Choice: Copy + Send + Sync + 'static {
    /// Every value the command line accepts, in the order `--help` lists them.
    const ALL: &'static [Self];
    /// Its name on the command line.
    fn name(self) -> &'static str;
    /// What it means, where `--help` should say it.
    fn help(self) -> Option<&'static str> {
        None
    }
}

/// The value named `name`, or an error listing the accepted names (for values inside another
/// syntax, like `--seeds-of variant=N`).
pub fn from_name<T: Choice>(name: &str) -> Result<T, String> {
    T::ALL
        .iter()
        .copied()
        .find(|v| v.name() == name)
        .ok_or_else(|| {
            let names: Vec<&str> = T::ALL.iter().map(|v| v.name()).collect();
            format!("unknown value `{name}`; one of {}", names.join(", "))
        })
}

/// The parser of a [`Choice`] option: `#[arg(long, value_parser = choice::<Task>())]`.
pub fn choice<T: Choice>() -> ChoiceParser<T> {
    ChoiceParser(PhantomData)
}

/// See [`choice`].
pub struct ChoiceParser<T>(PhantomData<T>);

impl<T> Clone for ChoiceParser<T> {
    fn clone(&self) -> Self {
        ChoiceParser(PhantomData)
    }
}

fn possible_values<T: Choice>() -> Vec<PossibleValue> {
    T::ALL
        .iter()
        .map(|v| PossibleValue::new(v.name()).help(v.help()))
        .collect()
}

impl<T: Choice> TypedValueParser for ChoiceParser<T> {
    type Value = T;

    fn parse_ref(
        &self,
        cmd: &clap::Command,
        arg: Option<&clap::Arg>,
        value: &std::ffi::OsStr,
    ) -> Result<T, clap::Error> {
        // clap's own parser of a fixed set of names gives its usual error and suggestions.
        let name = PossibleValuesParser::new(possible_values::<T>()).parse_ref(cmd, arg, value)?;
        from_name(&name).map_err(|e| clap::Error::raw(clap::error::ErrorKind::InvalidValue, e))
    }

    fn possible_values(&self) -> Option<Box<dyn Iterator<Item = PossibleValue> + '_>> {
        Some(Box::new(possible_values::<T>().into_iter()))
    }
}

impl Choice for Task {
    const ALL: &'static [Task] = &[Task::Cup, Task::Latch, Task::Egg, Task::Full];
    fn name(self) -> &'static str {
        Task::name(self)
    }
}

impl Choice for Variant {
    const ALL: &'static [Variant] = &Variant::ALL;
    fn name(self) -> &'static str {
        Variant::name(self)
    }
    fn help(self) -> Option<&'static str> {
        Some(match self {
            Variant::Full => "The method: wrench context and the intervention-censored critic",
            Variant::NoIc => "No Q_ic and no IC hinge (the task critic alone)",
            Variant::NoWrench => "No measured or predicted wrench in the refiner's context",
            Variant::Rlt => "RLT: neither wrench context nor the IC critic",
            Variant::RefOnly => "The reference alone: no refinement (the \"w/o RL\" row)",
        })
    }
}

impl Choice for OperatorProfile {
    const ALL: &'static [OperatorProfile] = &OperatorProfile::ALL;
    fn name(self) -> &'static str {
        OperatorProfile::name(self)
    }
    fn help(self) -> Option<&'static str> {
        Some(match self {
            OperatorProfile::Restart => "Redoes the subtask in progress, then hands back",
            OperatorProfile::Nudge => {
                "Finishes a stalled flip past the keeper and hands back at the lock (1-2 chunks)"
            }
            OperatorProfile::Predictive => {
                "Re-makes a fading grip (pad force under the prediction) and hands back at once"
            }
        })
    }
}

impl Choice for Window {
    const ALL: &'static [Window] = &Window::ALL;
    fn name(self) -> &'static str {
        Window::name(self)
    }
    fn help(self) -> Option<&'static str> {
        Some(match self {
            Window::Cup => "Cup insertion into the holder, 3/3-layer refiner, Cup episodes",
            Window::Latch => "Latch engagement and locking (flip + lock), 4/4-layer refiner",
            Window::EggGrasp => "Egg grasping, 3/3-layer refiner, Egg episodes",
            Window::EggPlace => "Egg placement on the nest, 3/3-layer refiner, Egg episodes",
        })
    }
}

impl Choice for Router {
    const ALL: &'static [Router] = &Router::ALL;
    fn name(self) -> &'static str {
        Router::name(self)
    }
    fn help(self) -> Option<&'static str> {
        Some(match self {
            Router::Oracle => {
                "The ground-truth stage of the simulated physical state (no gate: it is never unsure)"
            }
            Router::Learned => {
                "The stage estimator of `torl train-stage` (`learned_router.model`), through the route gate"
            }
            Router::Belief => {
                "Rig only: the stage the scripted reference's own belief is in (its plan's progress on the nominal model), with no gate"
            }
        })
    }
}

impl Choice for RefVariant {
    const ALL: &'static [RefVariant] = &RefVariant::ALL;
    fn name(self) -> &'static str {
        RefVariant::name(self)
    }
}

impl Choice for Backend {
    const ALL: &'static [Backend] = &[Backend::Cpu, Backend::Wgpu];
    fn name(self) -> &'static str {
        match self {
            Backend::Cpu => "cpu",
            Backend::Wgpu => "wgpu",
        }
    }
}

/// `--policy`: the scripted ones (the learned reference is `--policy reference --checkpoint`).
impl Choice for PolicyKind {
    const ALL: &'static [PolicyKind] = &[PolicyKind::Expert, PolicyKind::Reference];
    fn name(self) -> &'static str {
        PolicyKind::name(self)
    }
    fn help(self) -> Option<&'static str> {
        match self {
            PolicyKind::Expert => {
                Some("The privileged scripted expert (true object poses every chunk)")
            }
            PolicyKind::Reference => Some(
                "The scripted reference: the expert planning on the nominal belief (objects as perceived at the start, then moving only with the gripper; nominal physics). Imperfect under --shift",
            ),
            PolicyKind::Learned => None,
        }
    }
}

/// Where episodes run (`--backend`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunOn {
    /// The rapier latch-box world.
    Sim,
    /// The AgileX Piper over SocketCAN (or its emulator).
    Piper,
}

impl Choice for RunOn {
    const ALL: &'static [RunOn] = &[RunOn::Sim, RunOn::Piper];
    fn name(self) -> &'static str {
        match self {
            RunOn::Sim => "sim",
            RunOn::Piper => "piper",
        }
    }
    fn help(self) -> Option<&'static str> {
        Some(match self {
            RunOn::Sim => "The rapier latch-box world",
            RunOn::Piper => {
                "The AgileX Piper over SocketCAN (or its emulator with --piper-emulator)"
            }
        })
    }
}

/// `--perturb`: the expert's failure on purpose; `--perturb-amount` sizes the ones with a size.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Perturb {
    /// Behave nominally.
    None,
    /// Close fully.
    OverSqueeze,
    /// Place beside the holder.
    LateralOffset,
    /// Stop short of the detent.
    ShallowPress,
    /// Open in mid-air.
    OpenMidAir,
    /// Grasp beside the object.
    GraspOffset,
    /// Push past the planned height.
    PressDown,
}

impl Perturb {
    /// The perturbation, sized by `amount` or this one's default size.
    pub fn perturbation(self, amount: Option<f64>) -> Perturbation {
        match self {
            Perturb::None => Perturbation::None,
            Perturb::OverSqueeze => Perturbation::OverSqueeze,
            Perturb::LateralOffset => Perturbation::LateralOffset(amount.unwrap_or(0.006)),
            Perturb::ShallowPress => Perturbation::ShallowPress(amount.unwrap_or(0.7)),
            Perturb::OpenMidAir => Perturbation::OpenMidAir,
            Perturb::GraspOffset => Perturbation::GraspOffset(amount.unwrap_or(0.02)),
            Perturb::PressDown => Perturbation::PressDown(amount.unwrap_or(0.03)),
        }
    }
}

impl Choice for Perturb {
    const ALL: &'static [Perturb] = &[
        Perturb::None,
        Perturb::OverSqueeze,
        Perturb::LateralOffset,
        Perturb::ShallowPress,
        Perturb::OpenMidAir,
        Perturb::GraspOffset,
        Perturb::PressDown,
    ];
    fn name(self) -> &'static str {
        match self {
            Perturb::None => "none",
            Perturb::OverSqueeze => "over-squeeze",
            Perturb::LateralOffset => "lateral-offset",
            Perturb::ShallowPress => "shallow-press",
            Perturb::OpenMidAir => "open-mid-air",
            Perturb::GraspOffset => "grasp-offset",
            Perturb::PressDown => "press-down",
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use clap::Parser;

    /// Every value's name is unique and parses back to it.
    fn round_trips<T: Choice + PartialEq + std::fmt::Debug>() {
        for v in T::ALL {
            assert_eq!(from_name::<T>(v.name()).unwrap(), *v);
        }
        let mut names: Vec<&str> = T::ALL.iter().map(|v| v.name()).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), T::ALL.len());
    }

    #[test]
    fn every_choice_round_trips_by_name() {
        round_trips::<Task>();
        round_trips::<Variant>();
        round_trips::<Window>();
        round_trips::<Router>();
        round_trips::<RefVariant>();
        round_trips::<Backend>();
        round_trips::<PolicyKind>();
        round_trips::<RunOn>();
        round_trips::<Perturb>();
        // The names are the ones the configuration files use.
        for v in RefVariant::ALL {
            assert_eq!(RefVariant::parse(Choice::name(v)), Some(v));
        }
        for b in <Backend as Choice>::ALL {
            let json = serde_json::to_string(b).unwrap();
            assert_eq!(json, format!("\"{}\"", Choice::name(*b)));
        }
        for w in Window::ALL {
            let json = serde_json::to_string(&w).unwrap();
            assert_eq!(json, format!("\"{}\"", w.name()));
        }
    }

    #[test]
    fn perturbations_take_their_default_sizes_or_the_amount() {
        assert_eq!(Perturb::None.perturbation(None), Perturbation::None);
        assert_eq!(
            Perturb::LateralOffset.perturbation(None),
            Perturbation::LateralOffset(0.006)
        );
        assert_eq!(
            Perturb::ShallowPress.perturbation(Some(0.3)),
            Perturbation::ShallowPress(0.3)
        );
    }

    #[derive(Debug, Parser)]
    struct Probe {
        #[arg(long, value_parser = choice::<Task>(), default_value = "full")]
        task: Task,
        #[arg(long, value_parser = choice::<RefVariant>(), value_delimiter = ',')]
        variants: Vec<RefVariant>,
    }

    #[test]
    fn a_bad_value_is_clap_s_error_listing_the_accepted_ones() {
        let p = Probe::try_parse_from(["probe", "--variants", "full,no-moe"]).unwrap();
        assert_eq!(p.task, Task::Full);
        assert_eq!(p.variants, [RefVariant::Full, RefVariant::NoMoe]);
        let e = Probe::try_parse_from(["probe", "--task", "soup"]).unwrap_err();
        assert_eq!(e.kind(), clap::error::ErrorKind::InvalidValue);
        let text = e.to_string();
        assert!(
            text.contains("soup") && text.contains("cup, latch, egg, full"),
            "{text}"
        );
    }
}
