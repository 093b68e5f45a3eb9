//! The learning-curve record of every training method (SAPO-RL, SAPO-ReEs, PPO) and its one
//! CSV writer.
//!
//! An [`EvalPoint`] is one periodic evaluation during training: kept in the checkpoint's
//! sidecar (`history` for SAPO-RL / SAPO-ReEs, `stats.curve` for PPO), shown as progress, and
//! written by [`write_csv`] to the curves file that `sapo plot curves` reads. A figure a method
//! does not measure (validation MG and test count for PPO, environment steps and rollout reward
//! for the DQN methods) is NaN or `None`: `null` in JSON, an empty cell in the CSV.

use serde::{Deserialize, Serialize};
use std::path::Path;

/// One periodic evaluation of a training run. Equality treats two NaN figures as equal (both
/// "not measured"), so a curve compares equal to its copy read back from a sidecar.
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
pub struct EvalPoint {
    /// Training episodes done (PPO: environment steps, its episodes being one step).
    pub episode: u64,
    /// Mean MG on the data set's train pairs (NaN without such pairs).
    #[serde(deserialize_with = "nan_if_null")]
    pub train_mg: f64,
    /// Mean RMSG on the train pairs.
    #[serde(deserialize_with = "nan_if_null")]
    pub train_rmsg: f64,
    /// Mean MG on the held-out validation pairings, which selects the DQN checkpoint (NaN for
    /// PPO, which keeps its last policy).
    #[serde(default = "nan", deserialize_with = "nan_if_null")]
    pub val_mg: f64,
    /// Mean MG on the test pairs (reporting only, never used for selection).
    #[serde(deserialize_with = "nan_if_null")]
    pub test_mg: f64,
    /// Mean RMSG on the test pairs.
    #[serde(deserialize_with = "nan_if_null")]
    pub test_rmsg: f64,
    /// Mean RMSG on the validation pairings (NaN where not measured).
    #[serde(default = "nan", deserialize_with = "nan_if_null")]
    pub val_rmsg: f64,
    /// Gradient updates so far, pre-training included (the DQN methods; `None` for PPO and
    /// for sidecars written before it was recorded).
    #[serde(default)]
    pub updates: Option<u64>,
    /// Mean actuator count on the test pairs (M in count mode; NaN where not measured).
    #[serde(default = "nan", deserialize_with = "nan_if_null")]
    pub test_count: f64,
    /// Seconds of training so far, evaluations excluded (on the run's clock).
    pub wall_s: f64,
    /// Mean actuator count in spec mode on the validation pairings (a count-mode DQN run with
    /// `--select-spec`; NaN where not measured).
    #[serde(default = "nan", deserialize_with = "nan_if_null")]
    pub val_count: f64,
    /// Environment steps so far (PPO; `None` for the DQN methods).
    #[serde(default)]
    pub steps: Option<u64>,
    /// Mean reward of the last rollout (PPO's stochastic policy; `None` before the first and
    /// for the DQN methods).
    #[serde(default)]
    pub rollout_reward: Option<f64>,
}

impl PartialEq for EvalPoint {
    fn eq(&self, o: &Self) -> bool {
        let same = |a: f64, b: f64| a == b || (a.is_nan() && b.is_nan());
        self.episode == o.episode
            && same(self.train_mg, o.train_mg)
            && same(self.train_rmsg, o.train_rmsg)
            && same(self.val_mg, o.val_mg)
            && same(self.val_rmsg, o.val_rmsg)
            && self.updates == o.updates
            && same(self.val_count, o.val_count)
            && same(self.test_mg, o.test_mg)
            && same(self.test_rmsg, o.test_rmsg)
            && same(self.test_count, o.test_count)
            && same(self.wall_s, o.wall_s)
            && self.steps == o.steps
            && match (self.rollout_reward, o.rollout_reward) {
                (Some(a), Some(b)) => same(a, b),
                (a, b) => a.is_none() && b.is_none(),
            }
    }
}

fn nan() -> f64 {
    f64::NAN
}

fn nan_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// The curves CSV's header: the six columns every method fills (what `sapo plot curves`
/// reads), then the method-specific ones.
pub const CSV_HEADER: &str =
    "episode,train_mg,train_rmsg,test_mg,test_rmsg,wall_s,val_mg,test_count,steps,rollout_reward,val_count,val_rmsg,updates";

/// The curve as CSV text ([`CSV_HEADER`], one row a point; a figure not measured is an empty
/// cell).
pub fn to_csv(points: &[EvalPoint]) -> String {
    let cell = |v: f64| {
        if v.is_finite() {
            v.to_string()
        } else {
            String::new()
        }
    };
    let mut s = String::from(CSV_HEADER);
    s.push('\n');
    for p in points {
        s.push_str(&format!(
            "{},{},{},{},{},{:.3},{},{},{},{},{},{},{}\n",
            p.episode,
            cell(p.train_mg),
            cell(p.train_rmsg),
            cell(p.test_mg),
            cell(p.test_rmsg),
            p.wall_s,
            cell(p.val_mg),
            cell(p.test_count),
            p.steps.map_or(String::new(), |v| v.to_string()),
            p.rollout_reward.map_or(String::new(), cell),
            cell(p.val_count),
            cell(p.val_rmsg),
            p.updates.map_or(String::new(), |v| v.to_string()),
        ));
    }
    s
}

/// Writes the curve to `path` ([`to_csv`]).
pub fn write_csv(path: &Path, points: &[EvalPoint]) -> std::io::Result<()> {
    std::fs::write(path, to_csv(points))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_dqn_and_a_ppo_point_share_the_columns_and_read_back() {
        let dqn = EvalPoint {
            episode: 50,
            train_mg: 0.02,
            train_rmsg: 0.01,
            val_mg: 0.018,
            test_mg: 0.021,
            test_rmsg: 0.011,
            test_count: 10.0,
            wall_s: 12.5,
            val_count: 4.5,
            val_rmsg: 0.009,
            updates: Some(700),
            steps: None,
            rollout_reward: None,
        };
        let ppo = EvalPoint {
            val_mg: f64::NAN,
            val_count: f64::NAN,
            val_rmsg: f64::NAN,
            updates: None,
            test_count: f64::NAN,
            steps: Some(1536),
            rollout_reward: Some(0.4),
            ..dqn
        };
        let csv = to_csv(&[dqn, ppo]);
        let mut lines = csv.lines();
        assert_eq!(lines.next(), Some(CSV_HEADER));
        assert_eq!(
            lines.next(),
            Some("50,0.02,0.01,0.021,0.011,12.500,0.018,10,,,4.5,0.009,700")
        );
        assert_eq!(
            lines.next(),
            Some("50,0.02,0.01,0.021,0.011,12.500,,,1536,0.4,,,")
        );
        // JSON: NaN is null and reads back as NaN; a sidecar written before the PPO fields
        // existed (no `steps`, no `rollout_reward`) still reads.
        let back: EvalPoint = serde_json::from_str(&serde_json::to_string(&ppo).unwrap()).unwrap();
        assert!(back.val_mg.is_nan() && back.steps == Some(1536));
        assert_eq!(back, ppo, "NaN figures compare equal");
        assert_ne!(back, dqn);
        let old = r#"{"episode":0,"train_mg":0.1,"train_rmsg":0.05,"val_mg":0.09,"test_mg":0.1,"test_rmsg":0.05,"test_count":10.0,"wall_s":0.0}"#;
        let old: EvalPoint = serde_json::from_str(old).unwrap();
        assert_eq!(
            (old.steps, old.rollout_reward, old.val_mg),
            (None, None, 0.09)
        );
    }
}
