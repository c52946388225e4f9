//! The operator's console on the rig: verdicts typed after each episode (`s` / `f` + Enter) and
//! the take-over keys (`t` / `h` + Enter), read on one thread in the order typed.
use anyhow::Result;
use serde::{Deserialize, Serialize};
use std::io::BufRead;
use std::sync::mpsc::{Receiver, channel};
use torl_hw::intervention::{TakeoverSwitch, switch_command};

// ---------------------------------------------------------------------------------------------
// The operator's verdicts
// ---------------------------------------------------------------------------------------------

/// The operator's call on an episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// The latch flipped and locked.
    Success,
    /// Anything else.
    Failure,
}

impl Verdict {
    /// The outcome label the run log keeps.
    pub fn label(self) -> &'static str {
        match self {
            Verdict::Success => "success",
            Verdict::Failure => "failure",
        }
    }
}

/// The verdict rule for one typed line: after trimming, `s`, `success` or `y` is a success and
/// `f`, `failure` or `n` a failure (either case); anything else is `None`.
pub fn parse_verdict(line: &str) -> Option<Verdict> {
    let l = line.trim().to_ascii_lowercase();
    match l.as_str() {
        "s" | "success" | "y" => Some(Verdict::Success),
        "f" | "failure" | "n" => Some(Verdict::Failure),
        _ => None,
    }
}

/// Where the verdicts come from.
pub trait Judge {
    /// The verdict on episode `episode` (`what` names it in a prompt).
    fn verdict(&mut self, what: &str) -> Result<Verdict>;
}

/// The operator at the console: one reader of the typed lines feeds both the take-over switch
/// (`t`, `h`, Enter alone) and the verdicts (`s`, `f`).
pub struct OperatorConsole {
    verdicts: Receiver<Verdict>,
}

/// What the console prints for a line that is neither a switch command nor a verdict.
const CONSOLE_HINT: &str = "operator console: `s` or `f` + Enter judges the episode (success / failure); `t` + Enter takes over with the leader arm, `h` + Enter hands back";

impl OperatorConsole {
    /// Starts the reader thread on `input`; switch commands go to `switch` (ignored, with a hint,
    /// when there is no leader arm). The thread ends at EOF.
    pub fn spawn(input: impl BufRead + Send + 'static, switch: Option<TakeoverSwitch>) -> Self {
        let (tx, verdicts) = channel();
        std::thread::spawn(move || {
            for line in input.lines() {
                let Ok(line) = line else { break };
                if let Some(v) = parse_verdict(&line) {
                    if tx.send(v).is_err() {
                        break;
                    }
                    continue;
                }
                match (switch_command(&line), &switch) {
                    (Some(c), Some(s)) => {
                        let human = s.apply(c);
                        eprintln!(
                            "take-over switch: {}",
                            if human { "human" } else { "policy" }
                        );
                    }
                    _ => eprintln!("{CONSOLE_HINT}"),
                }
            }
        });
        OperatorConsole { verdicts }
    }
}

impl Judge for OperatorConsole {
    fn verdict(&mut self, what: &str) -> Result<Verdict> {
        eprintln!("{what}: success? type `s` or `f` + Enter");
        self.verdicts.recv().map_err(|_| {
            anyhow::anyhow!(
                "no verdict for {what}: the console input closed (nothing of it was stored)"
            )
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn verdict_lines_parse_and_switch_lines_do_not() {
        assert_eq!(parse_verdict(" S\r\n"), Some(Verdict::Success));
        assert_eq!(parse_verdict("success"), Some(Verdict::Success));
        assert_eq!(parse_verdict("f"), Some(Verdict::Failure));
        assert_eq!(parse_verdict("N"), Some(Verdict::Failure));
        for line in ["t", "h", "", "maybe"] {
            assert_eq!(parse_verdict(line), None, "{line:?}");
        }
    }

    #[test]
    fn the_console_takes_verdicts_in_order_and_flips_the_switch() {
        let input = std::io::Cursor::new(b"t\ns\nbogus\nh\nf\n".to_vec());
        let switch = TakeoverSwitch::new();
        let mut c = OperatorConsole::spawn(input, Some(switch.clone()));
        assert_eq!(c.verdict("a").unwrap(), Verdict::Success);
        assert_eq!(c.verdict("b").unwrap(), Verdict::Failure);
        let e = c.verdict("episode 9").unwrap_err().to_string();
        assert!(e.contains("episode 9") && e.contains("closed"), "{e}");
        assert!(!switch.is_human(), "t then h leaves the policy in control");
    }
}
