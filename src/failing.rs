//! A peer's failures as its log says them: each reason once, at the 1st,
//! 2nd, 4th ... failure in a row (a reason that keeps changing, an angle
//! in its text, is not said every time), and its recovery. Used by the
//! face's ends and the avatar's publisher.

/// What a try's result says to log.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum Said {
    Nothing,
    /// A failure to say now, with the count in this run of failures.
    Failed {
        why: String,
        failures: u64,
    },
    /// The first success after failures.
    Recovered,
}

/// One peer's run of failures.
#[derive(Debug, Default)]
pub(crate) struct Failing {
    reason: Option<String>,
    failures: u64,
}

impl Failing {
    /// Takes a try's result: what to say of it.
    pub(crate) fn after(&mut self, result: Result<(), String>) -> Said {
        match result {
            Ok(()) => {
                self.failures = 0;
                match self.reason.take() {
                    Some(_) => Said::Recovered,
                    None => Said::Nothing,
                }
            }
            Err(why) => {
                self.failures += 1;
                let new = self.reason.as_deref() != Some(why.as_str());
                self.reason = Some(why.clone());
                if new && self.failures.is_power_of_two() {
                    Said::Failed {
                        why,
                        failures: self.failures,
                    }
                } else {
                    Said::Nothing
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reason_is_said_once_then_at_powers_of_two_and_the_recovery_once() {
        let mut f = Failing::default();
        let fail = |f: &mut Failing, why: &str| f.after(Err(why.to_owned()));
        assert_eq!(
            fail(&mut f, "a"),
            Said::Failed {
                why: "a".into(),
                failures: 1
            }
        );
        assert_eq!(fail(&mut f, "a"), Said::Nothing, "the same reason again");
        // Changing reasons: said at the 4th and 8th failure only.
        let said: Vec<u64> = (3..=9)
            .filter_map(|n| match fail(&mut f, &format!("angle {n}")) {
                Said::Failed { failures, .. } => Some(failures),
                _ => None,
            })
            .collect();
        assert_eq!(said, [4, 8]);
        assert_eq!(f.after(Ok(())), Said::Recovered);
        assert_eq!(f.after(Ok(())), Said::Nothing);
        // A new run of failures starts its count again.
        assert_eq!(
            fail(&mut f, "angle 9"),
            Said::Failed {
                why: "angle 9".into(),
                failures: 1
            }
        );
    }
}
