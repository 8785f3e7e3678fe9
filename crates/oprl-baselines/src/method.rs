//! The methods of the paper as data: a [`MethodConfig`] composes a query strategy, a reward
//! model ensemble, a relabelling rule and IQL. The built-in methods ship as JSON files
//! (`crates/oprl-baselines/methods/`), so a new combination is a new file, not new code.

use std::path::Path;

use serde::{Deserialize, Serialize};

use pref_model::RewardAggregate;
use query_strategy::{Disagreement, OprideConfig};

use crate::error::{Error, Result};

/// How the queries are chosen.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum QuerySpec {
    /// Uniformly random pairs of segments (PT).
    Uniform,
    /// OPRIDE's modules (RW, OB, VD; each may be off).
    Opride(OprideConfig),
    /// OPRL's schedule: one random query per member, then disagreement rounds.
    Oprl {
        /// The disagreement measure.
        disagreement: Disagreement,
    },
}

/// Where the IQL rewards come from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", deny_unknown_fields)]
pub enum RewardSpec {
    /// The dataset's ground-truth reward (no queries).
    TrueReward,
    /// A Preference-Transformer ensemble learned from `budget` queries.
    Learned {
        /// Ensemble members (seeds).
        members: usize,
        /// The query strategy.
        queries: QuerySpec,
        /// How the members are combined for relabelling (mean, μ + kσ, μ − kσ).
        relabel: RewardAggregate,
        /// Queries in all (10 in the paper).
        budget: usize,
    },
}

/// One method of the comparison.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MethodConfig {
    /// Short name, e.g. `opride`.
    pub name: String,
    /// One line on what it is.
    #[serde(default)]
    pub description: String,
    /// Its reward.
    pub reward: RewardSpec,
}

const BUILT_IN: [(&str, &str); 10] = [
    ("opride", include_str!("../methods/opride.json")),
    (
        "opride-centred",
        include_str!("../methods/opride-centred.json"),
    ),
    (
        "opride-centred-unweighted",
        include_str!("../methods/opride-centred-unweighted.json"),
    ),
    (
        "opride-centred-bernoulli",
        include_str!("../methods/opride-centred-bernoulli.json"),
    ),
    ("pt-ob", include_str!("../methods/pt-ob.json")),
    ("pt-ob-vd", include_str!("../methods/pt-ob-vd.json")),
    ("oprl", include_str!("../methods/oprl.json")),
    ("pt", include_str!("../methods/pt.json")),
    ("pt-pds", include_str!("../methods/pt-pds.json")),
    ("true-reward", include_str!("../methods/true-reward.json")),
];

/// The paper's query budget: 10 preference labels.
pub const PAPER_BUDGET: usize = 10;

/// The most ensemble members a method may ask for.
pub const MAX_MEMBERS: usize = 64;
/// The most queries a method may ask.
pub const MAX_BUDGET: usize = 10_000;
/// The most weightings per base segment (RW).
pub const MAX_WEIGHTINGS: usize = 1_000;
/// The largest `|D_aug|` (RW).
pub const MAX_AUGMENTED: usize = 1_000_000;

impl MethodConfig {
    /// Names of the built-in methods, in table order.
    pub fn built_in_names() -> Vec<&'static str> {
        BUILT_IN.iter().map(|(n, _)| *n).collect()
    }

    /// Every built-in method.
    pub fn built_in() -> Result<Vec<MethodConfig>> {
        BUILT_IN
            .iter()
            .map(|(n, text)| Self::parse(text, &format!("built-in method `{n}`")))
            .collect()
    }

    /// A built-in method by name, or a method file by path; unknown names list the valid ones.
    pub fn resolve(name_or_path: &str) -> Result<MethodConfig> {
        if let Some((_, text)) = BUILT_IN.iter().find(|(n, _)| *n == name_or_path) {
            return Self::parse(text, &format!("built-in method `{name_or_path}`"));
        }
        let path = Path::new(name_or_path);
        if path.extension().is_some_and(|e| e == "json") || path.exists() {
            let text = std::fs::read_to_string(path).map_err(|e| Error::Config {
                config: "method",
                field: "file",
                problem: format!("cannot read {}: {e}", path.display()),
            })?;
            return Self::parse(&text, &path.display().to_string());
        }
        Err(Error::Config {
            config: "method",
            field: "name",
            problem: format!(
                "unknown method `{name_or_path}`; expected one of {} or a path to a .json method file",
                Self::built_in_names().join(", ")
            ),
        })
    }

    /// Parses and validates a method from JSON text; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<MethodConfig> {
        let mut m: MethodConfig = datasets::json::from_str(text).map_err(|e| Error::Config {
            config: "method",
            field: "json",
            problem: format!("{origin}: {e}"),
        })?;
        let written = serde_json::from_str::<serde_json::Value>(text)
            .ok()
            .is_some_and(|v| v.pointer("/reward/queries/optimism").is_some());
        m.share_bonus(written)
            .and_then(|()| m.validate())
            .map_err(|e| Error::Config {
                config: "method",
                field: "reward",
                problem: format!("{origin}: {e}"),
            })?;
        Ok(m)
    }

    /// This method with another query budget (Fig. 4's sweep). The name stays; the budget is
    /// a field, and [`MethodConfig::label`] shows it where it is not the paper's.
    pub fn with_budget(&self, new_budget: usize) -> Result<MethodConfig> {
        let mut m = self.clone();
        match &mut m.reward {
            RewardSpec::TrueReward => return Ok(m),
            RewardSpec::Learned { budget, .. } => *budget = new_budget,
        }
        m.validate()?;
        Ok(m)
    }

    /// The query budget (`None` for IQL on the true reward).
    pub fn budget(&self) -> Option<usize> {
        match self.reward {
            RewardSpec::Learned { budget, .. } => Some(budget),
            RewardSpec::TrueReward => None,
        }
    }

    /// The method's name without the `-q<budget>` that versions before the budget was a field
    /// wrote into it (kept result files still carry such names).
    pub fn base_name(&self) -> &str {
        match self.budget() {
            Some(b) => self
                .name
                .strip_suffix(&format!("-q{b}"))
                .unwrap_or(&self.name),
            None => &self.name,
        }
    }

    /// What tables and cell directories call this method: its name, with `-q<budget>` when
    /// the budget is not the paper's [`PAPER_BUDGET`] (and as written in older names).
    pub fn label(&self) -> String {
        match self.budget() {
            Some(b) if b != PAPER_BUDGET && self.base_name() == self.name => {
                format!("{}-q{b}", self.name)
            }
            _ => self.name.clone(),
        }
    }

    /// OB is one module with one coefficient: the `k` of the optimistic relabelling
    /// `μ + kσ` is also the bonus of the selection values, so a method writes it once, in
    /// `relabel`. A query `optimism` left out takes it; one written (`written`, older files
    /// and results) must equal it; `null` switches the bonus off in selection only.
    fn share_bonus(&mut self, written: bool) -> Result<()> {
        if let RewardSpec::Learned {
            queries: QuerySpec::Opride(c),
            relabel: RewardAggregate::Optimistic { k },
            ..
        } = &mut self.reward
        {
            match c.optimism {
                Some(q) if written && q != *k => {
                    return Err(Error::Config {
                        config: "method",
                        field: "queries.optimism",
                        problem: format!(
                            "the bonus k is written twice and differs: queries.optimism {q}, \
                             relabel.k {k}; write it once, in relabel"
                        ),
                    })
                }
                Some(_) => c.optimism = Some(*k),
                None => {}
            }
        }
        Ok(())
    }

    /// Checks the combination.
    pub fn validate(&self) -> Result<()> {
        let fail = |field: &'static str, problem: String| {
            Err(Error::Config {
                config: "method",
                field,
                problem,
            })
        };
        if self.name.is_empty()
            || !self
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
        {
            return fail(
                "name",
                format!("must be non-empty [a-z0-9_-], found {:?}", self.name),
            );
        }
        if let RewardSpec::Learned {
            members,
            queries,
            relabel,
            budget,
        } = self.reward
        {
            if members == 0 || budget == 0 {
                return fail(
                    "members / budget",
                    format!("must be at least 1, found {members} / {budget}"),
                );
            }
            // Upper bounds: far beyond any experiment, well before an allocation fails.
            if members > MAX_MEMBERS {
                return fail(
                    "members",
                    format!("must be at most {MAX_MEMBERS}, found {members}"),
                );
            }
            if budget > MAX_BUDGET {
                return fail(
                    "budget",
                    format!("must be at most {MAX_BUDGET} queries, found {budget}"),
                );
            }
            if let QuerySpec::Opride(c) = queries {
                if let Some(rw) = c.random_weights {
                    if rw.per_segment > MAX_WEIGHTINGS || rw.pool_size > MAX_AUGMENTED {
                        return fail(
                            "queries.random_weights",
                            format!(
                                "per_segment must be at most {MAX_WEIGHTINGS} and pool_size at \
                                 most {MAX_AUGMENTED}, found {} / {}",
                                rw.per_segment, rw.pool_size
                            ),
                        );
                    }
                }
            }
            let needs_ensemble = match queries {
                QuerySpec::Opride(c) => c.value_difference.is_some() || c.optimism.is_some(),
                QuerySpec::Oprl { .. } => true,
                QuerySpec::Uniform => false,
            } || !matches!(relabel, RewardAggregate::Mean);
            if needs_ensemble && members < 2 {
                return fail(
                    "members",
                    format!(
                        "VD, OB, disagreement and μ ± kσ need at least 2 members, found {members}"
                    ),
                );
            }
            if let QuerySpec::Oprl { .. } = queries {
                if budget < members {
                    return fail(
                        "budget",
                        format!("OPRL spends one query per member first: budget {budget} < {members} members"),
                    );
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn built_in_methods_parse_round_trip_and_validate() {
        let all = MethodConfig::built_in().unwrap();
        assert_eq!(all.len(), 10);
        for m in &all {
            let back: MethodConfig =
                serde_json::from_str(&serde_json::to_string(m).unwrap()).unwrap();
            assert_eq!(&back, m);
        }
        let opride = MethodConfig::resolve("opride").unwrap();
        let RewardSpec::Learned {
            members,
            queries: QuerySpec::Opride(c),
            ..
        } = opride.reward
        else {
            panic!("opride is learned with OPRIDE queries")
        };
        assert_eq!(members, 5);
        assert!(
            c.random_weights.is_some() && c.optimism == Some(0.1) && c.value_difference.is_some()
        );
    }

    #[test]
    fn the_budget_is_a_field_and_labels_show_it_off_the_papers_ten() {
        let opride = MethodConfig::resolve("opride").unwrap();
        let five = opride.with_budget(5).unwrap();
        assert_eq!((five.name.as_str(), five.budget()), ("opride", Some(5)));
        assert_eq!(five.label(), "opride-q5");
        assert_eq!(opride.with_budget(10).unwrap().label(), "opride");
        // Names of older result files carry the budget; they keep their label.
        let mut legacy = five.clone();
        legacy.name = "opride-q5".into();
        assert_eq!(
            (legacy.base_name(), legacy.label().as_str()),
            ("opride", "opride-q5")
        );
        legacy.name = "opride-q10".into();
        legacy.reward = opride.with_budget(10).unwrap().reward;
        assert_eq!(
            (legacy.base_name(), legacy.label().as_str()),
            ("opride", "opride-q10")
        );
        let truth = MethodConfig::resolve("true-reward").unwrap();
        assert_eq!(
            (truth.budget(), truth.label().as_str()),
            (None, "true-reward")
        );
    }

    #[test]
    fn a_wrong_json_type_names_its_field() {
        let e = MethodConfig::parse(
            r#"{"name": 5, "reward": {"kind": "true_reward"}}"#,
            "m.json",
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("m.json") && e.contains("at name: invalid type"),
            "{e}"
        );
    }

    #[test]
    fn the_bonus_k_is_written_once_in_relabel() {
        let with = |queries: &str, k: f32| {
            format!(
                r#"{{"name": "ob", "reward": {{"kind": "learned", "members": 5, "queries": {queries}, "relabel": {{"kind": "optimistic", "k": {k}}}, "budget": 10}}}}"#
            )
        };
        let bonus = |m: MethodConfig| match m.reward {
            RewardSpec::Learned {
                queries: QuerySpec::Opride(c),
                ..
            } => c.optimism,
            _ => panic!("opride queries"),
        };
        // Left out: the relabelling's k.
        let m = MethodConfig::parse(&with(r#"{"kind": "opride"}"#, 0.3), "t").unwrap();
        assert_eq!(bonus(m), Some(0.3));
        // Written and equal (older files, result files): accepted as is.
        let m = MethodConfig::parse(&with(r#"{"kind": "opride", "optimism": 0.3}"#, 0.3), "t");
        assert_eq!(bonus(m.unwrap()), Some(0.3));
        // Written and different: refused, naming both.
        let e = MethodConfig::parse(
            &with(r#"{"kind": "opride", "optimism": 0.1}"#, 0.3),
            "f.json",
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("f.json") && e.contains("queries.optimism") && e.contains("relabel.k"),
            "{e}"
        );
        // Off in selection only.
        let m = MethodConfig::parse(&with(r#"{"kind": "opride", "optimism": null}"#, 0.3), "t");
        assert_eq!(bonus(m.unwrap()), None);
    }

    #[test]
    fn absurd_sizes_are_rejected_before_anything_is_allocated() {
        let base = serde_json::to_value(MethodConfig::resolve("opride").unwrap()).unwrap();
        for (pointer, value, field) in [
            ("/reward/members", 100_000_000u64, "members"),
            ("/reward/budget", 100_000, "budget"),
            (
                "/reward/queries/random_weights/per_segment",
                1_000_000_000,
                "random_weights",
            ),
        ] {
            let mut m = base.clone();
            *m.pointer_mut(pointer).unwrap() = value.into();
            let e = MethodConfig::parse(&m.to_string(), "test").expect_err(pointer);
            assert!(e.to_string().contains(field), "{e}");
        }
    }

    #[test]
    fn unknown_names_and_bad_files_are_clear_errors() {
        let err = MethodConfig::resolve("oprdie").unwrap_err().to_string();
        assert!(
            err.contains("unknown method `oprdie`") && err.contains("true-reward"),
            "{err}"
        );
        let err = MethodConfig::parse(r#"{"name": "x", "reward": {"kind": "learned", "members": 1, "queries": {"kind": "oprl", "disagreement": "variance"}, "relabel": {"kind": "mean"}, "budget": 10}}"#, "x.json").unwrap_err().to_string();
        assert!(
            err.contains("x.json") && err.contains("at least 2 members"),
            "{err}"
        );
        let err = MethodConfig::parse(
            r#"{"name": "x", "reward": {"kind": "true_reward"}, "extra": 1}"#,
            "y.json",
        )
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("y.json") && err.contains("unknown field"),
            "{err}"
        );
    }
}
