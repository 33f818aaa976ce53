//! Health checks: NaN or inf in a loss or a parameter means training diverged. The run stops
//! with a diagnostic and writes no checkpoint, so the last good one stays the newest.

use crate::rl::shared_td3::UpdateStats;
use std::path::Path;

/// Training diverged (NaN or inf): exit code 1, no checkpoint written.
#[derive(Debug)]
pub struct HealthError(pub String);

impl std::fmt::Display for HealthError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for HealthError {}

/// The first loss of an iteration that is not finite, as `"<name> is <value>"`.
pub fn bad_loss(s: &UpdateStats) -> Option<String> {
    [
        ("critic loss", Some(s.critic_loss)),
        ("Q estimate", Some(s.q1_mean)),
        ("actor loss", s.actor_loss),
        ("decoder loss", s.decoder_loss),
    ]
    .into_iter()
    .find_map(|(name, v)| {
        v.filter(|v| !v.is_finite())
            .map(|v| format!("{name} is {v}"))
    })
}

/// The first parameter value that is not finite, as `"parameter value #<index> is not finite"`.
pub fn bad_parameter(parameters: &[f32]) -> Option<String> {
    let bad = parameters.iter().position(|v| !v.is_finite())?;
    Some(format!("parameter value #{bad} is not finite"))
}

/// The diagnostic of a divergence found at learner iteration `iteration` of epoch `epoch`.
pub fn diverged(what: &str, iteration: u64, epoch: u64, last_good: Option<&Path>) -> HealthError {
    let keep = last_good.map_or("no checkpoint was written yet".into(), |d| {
        format!("the last good checkpoint is {}", d.display())
    });
    HealthError(format!(
        "training diverged at learner iteration {iteration} (epoch {epoch}): {what}; {keep}; try a lower learner.lr"
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_the_first_non_finite_value() {
        assert_eq!(bad_parameter(&[0.0, 1.0]), None);
        assert_eq!(
            bad_parameter(&[0.0, f32::INFINITY, f32::NAN]).as_deref(),
            Some("parameter value #1 is not finite")
        );
        let e = diverged(
            "critic loss is NaN",
            7,
            2,
            Some(Path::new("r/checkpoints/5")),
        );
        assert_eq!(
            e.to_string(),
            "training diverged at learner iteration 7 (epoch 2): critic loss is NaN; the last good checkpoint is r/checkpoints/5; try a lower learner.lr"
        );
    }
}
