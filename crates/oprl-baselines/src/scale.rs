//! The declared scales of every protocol ([`Scale`]), every pipeline knob they set
//! ([`ScaleSettings`]) and a cell's overrides of them ([`SettingsOverride`]): a setting that
//! changes results is a typed field here, printed with the results, never a constant in the
//! pipeline.

use serde::{Deserialize, Serialize};

use envs::sim::MetaWorldDatagenConfig;
use nn_kernels::{ComputeDevice, Precision};
use pref_model::TransformerConfig;
use query_strategy::RetrainSchedule;

use crate::error::{Error, Result};
use crate::labels::LabelSource;

/// A protocol's scale: the paper's, or one that fits a 2-core CPU (always printed with it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Scale {
    /// Calibrated to a 2-core CPU so that the columns measure methods: IQL of the paper's
    /// widths (2×256) on standardised observations, long enough that IQL on the true reward
    /// learns the Meta-World tasks (see the book's calibration page), 50 evaluation
    /// episodes, `|D_aug|` 10 000; a reduced Preference Transformer.
    #[default]
    Cpu,
    /// The `cpu` scale before its calibration (IQL 2×64 for 10 000 steps, 20 evaluation
    /// episodes, 300 candidates): results written then say `cpu` and are read as this.
    #[serde(rename = "cpu-v1")]
    CpuV1,
    /// The paper's settings (1M IQL steps, PT 256-d, 5 seeds).
    Paper,
    /// A smoke-test scale that runs a cell in about a second (tests, quick checks); its
    /// scores mean nothing.
    Tiny,
}

/// How the learned reward relabels the dataset (the window is the segment length).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum RelabelMode {
    /// Consecutive non-overlapping windows (one forward pass per step).
    #[default]
    Blocks,
    /// For every step the window ending at it, as the official Preference Transformer does
    /// (segment-length times the cost).
    Sliding,
}

/// What a scale sets: every pipeline knob of a cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScaleSettings {
    /// Episodes of generated data.
    pub dataset_episodes: usize,
    /// Meta-World data: `(Gaussian action-noise std, ε of random actions)` levels, one drawn
    /// per episode (the generator's recipe).
    pub metaworld_noise: Vec<(f32, f64)>,
    /// IQL gradient steps.
    pub iql_steps: u64,
    /// IQL hidden widths.
    pub iql_hidden: Vec<usize>,
    /// IQL standardises observations with the dataset's mean and standard deviation.
    pub iql_normalize_observations: bool,
    /// Evaluation episodes (final and along the curve).
    pub eval_episodes: usize,
    /// IQL steps between curve evaluations.
    pub eval_every: u64,
    /// Evaluation episodes end at their first success, as Meta-World's own evaluation does:
    /// the same success rate (the score) as whole episodes, for less simulation; the mean
    /// return is then the return up to the success. Off in every scale, so that directories
    /// computed before it resume; omitted from result files when off.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub eval_until_success: bool,
    /// Seeds per cell of a sweep when the command line names none (`--seeds`).
    pub seeds: usize,
    /// Query segment length (steps). The paper does not state its default; Fig. 8/9 use 100
    /// and 200.
    pub segment_length: usize,
    /// Stride between the dataset windows the candidate pool is cut from (`None`: half the
    /// segment length).
    pub window_stride: Option<usize>,
    /// The Preference Transformer's size.
    pub reward_net: TransformerConfig,
    /// Reward-model training per label.
    pub retrain: RetrainSchedule,
    /// Preference pairs per reward-model minibatch.
    pub batch_pairs: usize,
    /// Steps of each OPRL member fit.
    pub oprl_fit_steps: usize,
    /// Candidate segments the queries choose from (a seeded uniform subsample of the
    /// dataset's windows; None: all of them). Bounds the cost of VD's reward inference.
    pub max_pool: Option<usize>,
    /// How the learned reward relabels the dataset.
    pub relabel: RelabelMode,
    /// Arithmetic of IQL's and the reward model's matrix products (fp32 master weights
    /// either way). Omitted from result files when fp32, so files written before it read
    /// the same.
    #[serde(default, skip_serializing_if = "Precision::is_fp32")]
    pub precision: Precision,
    /// Where IQL and the reward model train: `cpu` (the fused kernels) or `cuda:N` (candle's
    /// ops composed on a GPU). Omitted from result files when `cpu`, so files written before
    /// it read the same.
    #[serde(default, skip_serializing_if = "ComputeDevice::is_cpu")]
    pub device: ComputeDevice,
    /// Where the datasets a user has are read from (the AntMaze tasks: D4RL files or a
    /// Minari datasets root; see `oprl_baselines::antmaze`). Omitted from result files when
    /// unset.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub data_dir: Option<std::path::PathBuf>,
    /// Recorded human labels that answer the queries instead of the scripted teacher (see
    /// [`crate::labels`]); the segment length is then the labels'. Omitted when unset.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub labels: Option<LabelSource>,
}

impl ScaleSettings {
    /// The stride between candidate windows.
    pub fn stride(&self) -> usize {
        self.window_stride.unwrap_or(self.segment_length / 2).max(1)
    }

    /// The candle device of [`ScaleSettings::device`], or an error saying why this build or
    /// machine cannot give it (checked before a cell does any work).
    pub fn candle_device(&self) -> Result<candle_core::Device> {
        self.device.candle().map_err(|problem| Error::Config {
            config: "settings",
            field: "device",
            problem,
        })
    }

    /// These settings with `o`'s fields in place of theirs, checked.
    pub fn with(mut self, o: &SettingsOverride) -> Result<ScaleSettings> {
        macro_rules! set {
            ($($field:ident),*) => {$(
                if let Some(v) = &o.$field {
                    self.$field = v.clone();
                }
            )*};
        }
        set!(
            dataset_episodes,
            metaworld_noise,
            iql_steps,
            iql_hidden,
            iql_normalize_observations,
            eval_episodes,
            eval_every,
            eval_until_success,
            segment_length,
            batch_pairs,
            oprl_fit_steps,
            relabel,
            precision,
            device
        );
        if let Some(l) = &o.labels {
            self.labels = Some(l.clone());
        }
        if let Some(d) = &o.data_dir {
            self.data_dir = Some(d.clone());
        }
        if let Some(s) = o.window_stride {
            self.window_stride = Some(s);
        }
        if let Some(p) = o.max_pool {
            self.max_pool = (p > 0).then_some(p);
        }
        if let Some(steps_per_label) = o.steps_per_label {
            self.retrain = RetrainSchedule::PerLabel { steps_per_label };
        }
        self.validate()?;
        Ok(self)
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        let fail = |field: &'static str, problem: String| {
            Err(Error::Config {
                config: "settings",
                field,
                problem,
            })
        };
        if self.dataset_episodes == 0 {
            return fail("dataset_episodes", "must be at least 1, found 0".into());
        }
        if let Some(problem) = self.device.precision_problem(self.precision) {
            return fail("precision", problem);
        }
        if self.metaworld_noise.is_empty()
            || self
                .metaworld_noise
                .iter()
                .any(|&(s, e)| !(s >= 0.0 && s.is_finite() && (0.0..=1.0).contains(&e)))
        {
            return fail(
                "metaworld_noise",
                format!(
                    "expected at least one [std >= 0, epsilon in [0, 1]] pair, found {:?}",
                    self.metaworld_noise
                ),
            );
        }
        if self.iql_steps == 0 {
            return fail("iql_steps", "must be at least 1, found 0".into());
        }
        if self.iql_hidden.is_empty() || self.iql_hidden.iter().any(|&w| w == 0 || w > 8192) {
            return fail(
                "iql_hidden",
                format!(
                    "expected one or more widths in 1..=8192, found {:?}",
                    self.iql_hidden
                ),
            );
        }
        if self.eval_episodes == 0 || self.eval_episodes > 100_000 {
            return fail(
                "eval_episodes",
                format!("must lie in 1..=100000, found {}", self.eval_episodes),
            );
        }
        if !(2..=10_000).contains(&self.segment_length) {
            return fail(
                "segment_length",
                format!("must lie in 2..=10000, found {}", self.segment_length),
            );
        }
        if self.window_stride == Some(0) {
            return fail("window_stride", "must be at least 1, found 0".into());
        }
        if self.batch_pairs == 0 || self.batch_pairs > 65_536 {
            return fail(
                "batch_pairs",
                format!("must lie in 1..=65536, found {}", self.batch_pairs),
            );
        }
        if self.max_pool == Some(1) {
            return fail(
                "max_pool",
                "must be at least 2 (0: every window), found 1".into(),
            );
        }
        Ok(())
    }
}

/// A cell's changes to its scale's settings: every field left out keeps the scale's value.
/// Saved with the cell (and so part of what a resumed sweep checks), and printed by the
/// report.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SettingsOverride {
    /// Episodes of generated data.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dataset_episodes: Option<usize>,
    /// Meta-World noise levels.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub metaworld_noise: Option<Vec<(f32, f64)>>,
    /// IQL gradient steps.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub iql_steps: Option<u64>,
    /// IQL hidden widths.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub iql_hidden: Option<Vec<usize>>,
    /// IQL observation standardisation.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub iql_normalize_observations: Option<bool>,
    /// Evaluation episodes.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eval_episodes: Option<usize>,
    /// IQL steps between curve evaluations.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eval_every: Option<u64>,
    /// Evaluation episodes end at their first success.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eval_until_success: Option<bool>,
    /// Query segment length.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub segment_length: Option<usize>,
    /// Stride between candidate windows.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub window_stride: Option<usize>,
    /// Candidate pool size (0: every window).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_pool: Option<usize>,
    /// Reward-model training steps per label.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub steps_per_label: Option<usize>,
    /// Preference pairs per reward-model minibatch.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub batch_pairs: Option<usize>,
    /// Steps of each OPRL member fit.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub oprl_fit_steps: Option<usize>,
    /// Relabelling window.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub relabel: Option<RelabelMode>,
    /// Arithmetic of the matrix products.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub precision: Option<Precision>,
    /// Where the learners train.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub device: Option<ComputeDevice>,
    /// Where user datasets (AntMaze) are read from.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub data_dir: Option<std::path::PathBuf>,
    /// Recorded human labels as the teacher.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub labels: Option<LabelSource>,
}

impl SettingsOverride {
    /// Whether it changes nothing.
    pub fn is_empty(&self) -> bool {
        self == &SettingsOverride::default()
    }

    /// `key=value` pairs of the fields it sets, sorted by name (for headers and logs).
    pub fn describe(&self) -> String {
        match serde_json::to_value(self) {
            Ok(serde_json::Value::Object(map)) => map
                .iter()
                .map(|(k, v)| format!("{k}={v}"))
                .collect::<Vec<_>>()
                .join(", "),
            _ => String::new(),
        }
    }
}

impl Scale {
    /// Every scale.
    pub const ALL: [Scale; 4] = [Scale::Cpu, Scale::CpuV1, Scale::Paper, Scale::Tiny];

    /// Name for report headers.
    pub fn name(self) -> &'static str {
        match self {
            Scale::Cpu => "cpu",
            Scale::CpuV1 => "cpu-v1",
            Scale::Paper => "paper",
            Scale::Tiny => "tiny",
        }
    }

    /// The settings.
    pub fn settings(self) -> ScaleSettings {
        let metaworld_noise = MetaWorldDatagenConfig::default().noise_levels;
        match self {
            Scale::Cpu => ScaleSettings {
                dataset_episodes: 150,
                metaworld_noise,
                iql_steps: 50_000,
                iql_hidden: vec![256, 256],
                iql_normalize_observations: true,
                eval_episodes: 50,
                eval_every: 10_000,
                eval_until_success: false,
                seeds: 5,
                segment_length: 25,
                window_stride: None,
                reward_net: TransformerConfig {
                    embed_dim: 32,
                    heads: 1,
                    ff_dim: 64,
                    pref_attn_dim: 32,
                    ..TransformerConfig::small()
                },
                // Measured on the medium maze: the label loss after the last round is the
                // same at 50 and 150 steps per label (0.416), higher at 10 in early rounds.
                retrain: RetrainSchedule::PerLabel {
                    steps_per_label: 50,
                },
                batch_pairs: 16,
                oprl_fit_steps: 500,
                // 1 000 base segments x 10 weightings: |D_aug| is the 10 000 it says.
                max_pool: Some(2000),
                relabel: RelabelMode::Blocks,
                precision: Precision::Fp32,
                device: ComputeDevice::Cpu,
                data_dir: None,
                labels: None,
            },
            // The differences from `cpu`, field by field.
            Scale::CpuV1 => ScaleSettings {
                iql_steps: 10_000,
                iql_hidden: vec![64, 64],
                iql_normalize_observations: false,
                eval_episodes: 20,
                eval_every: 2500,
                eval_until_success: false,
                seeds: 3,
                retrain: RetrainSchedule::PerLabel {
                    steps_per_label: 10,
                },
                oprl_fit_steps: 50,
                max_pool: Some(300),
                ..Scale::Cpu.settings()
            },
            Scale::Tiny => ScaleSettings {
                dataset_episodes: 30,
                iql_steps: 300,
                iql_hidden: vec![16, 16],
                iql_normalize_observations: false,
                eval_episodes: 4,
                eval_every: 100,
                eval_until_success: false,
                seeds: 2,
                reward_net: TransformerConfig {
                    embed_dim: 8,
                    heads: 1,
                    ff_dim: 16,
                    pref_attn_dim: 8,
                    ..TransformerConfig::small()
                },
                retrain: RetrainSchedule::PerLabel { steps_per_label: 2 },
                oprl_fit_steps: 3,
                max_pool: Some(40),
                ..Scale::Cpu.settings()
            },
            Scale::Paper => ScaleSettings {
                dataset_episodes: 1000,
                metaworld_noise,
                iql_steps: 1_000_000,
                iql_hidden: vec![256, 256],
                iql_normalize_observations: false,
                eval_episodes: 100,
                eval_every: 50_000,
                eval_until_success: false,
                seeds: 5,
                segment_length: 25,
                window_stride: None,
                reward_net: TransformerConfig::paper(),
                retrain: RetrainSchedule::PAPER,
                batch_pairs: 16,
                oprl_fit_steps: 10_000,
                max_pool: None,
                relabel: RelabelMode::Blocks,
                precision: Precision::Fp32,
                device: ComputeDevice::Cpu,
                data_dir: None,
                labels: None,
            },
        }
    }
}

impl std::str::FromStr for Scale {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        Scale::ALL
            .into_iter()
            .find(|scale| scale.name() == s)
            .ok_or_else(|| Error::Config {
                config: "scale",
                field: "name",
                problem: format!(
                    "unknown scale `{s}`; expected one of {}",
                    Scale::ALL.map(Scale::name).join(", ")
                ),
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_empty_override_changes_nothing_and_fields_replace_values() {
        let base = Scale::Cpu.settings();
        assert_eq!(
            base.clone().with(&SettingsOverride::default()).ok(),
            Some(base.clone())
        );
        let o = SettingsOverride {
            segment_length: Some(100),
            iql_hidden: Some(vec![256, 256]),
            max_pool: Some(0),
            steps_per_label: Some(40),
            ..SettingsOverride::default()
        };
        let s = base.with(&o).expect("valid");
        assert_eq!(s.segment_length, 100);
        assert_eq!(s.stride(), 50);
        assert_eq!(s.iql_hidden, vec![256, 256]);
        assert_eq!(s.max_pool, None);
        assert_eq!(s.retrain.steps(2), Some(80));
        assert_eq!(
            o.describe(),
            "iql_hidden=[256,256], max_pool=0, segment_length=100, steps_per_label=40"
        );
    }

    #[test]
    fn precision_is_a_setting_and_old_files_read_as_fp32() {
        let base = Scale::Cpu.settings();
        let text = serde_json::to_string(&base).unwrap();
        assert!(!text.contains("precision"), "fp32 is omitted: {text}");
        let back: ScaleSettings = serde_json::from_str(&text).unwrap();
        assert_eq!(back.precision, Precision::Fp32);
        let o: SettingsOverride = serde_json::from_str(r#"{"precision": "bf16"}"#).unwrap();
        assert_eq!(o.describe(), "precision=\"bf16\"");
        let s = base.with(&o).unwrap();
        assert_eq!(s.precision, Precision::Bf16);
        assert!(serde_json::to_string(&s)
            .unwrap()
            .contains(r#""precision":"bf16""#));
        assert!(serde_json::from_str::<SettingsOverride>(r#"{"precision": "fp16"}"#).is_err());
    }

    #[test]
    fn device_is_a_setting_old_files_read_as_cpu_and_bf16_stays_on_the_cpu() {
        let base = Scale::Cpu.settings();
        let text = serde_json::to_string(&base).unwrap();
        assert!(!text.contains("device"), "cpu is omitted: {text}");
        let o: SettingsOverride = serde_json::from_str(r#"{"device": "cuda:1"}"#).unwrap();
        assert_eq!(o.describe(), "device=\"cuda:1\"");
        let s = base.clone().with(&o).unwrap();
        assert_eq!(s.device, ComputeDevice::Cuda(1));
        assert!(serde_json::to_string(&s)
            .unwrap()
            .contains(r#""device":"cuda:1""#));
        let e = serde_json::from_str::<SettingsOverride>(r#"{"device": "gpu"}"#).unwrap_err();
        assert!(e.to_string().contains("cuda:N"), "{e}");
        let both = SettingsOverride {
            precision: Some(Precision::Bf16),
            ..o
        };
        let e = base.with(&both).unwrap_err().to_string();
        assert!(e.contains("precision") && e.contains("cuda:1"), "{e}");
    }

    #[test]
    fn bad_overrides_name_their_field() {
        for (o, field) in [
            (
                SettingsOverride {
                    segment_length: Some(1),
                    ..Default::default()
                },
                "segment_length",
            ),
            (
                SettingsOverride {
                    iql_hidden: Some(vec![]),
                    ..Default::default()
                },
                "iql_hidden",
            ),
            (
                SettingsOverride {
                    eval_episodes: Some(0),
                    ..Default::default()
                },
                "eval_episodes",
            ),
        ] {
            let e = Scale::Cpu.settings().with(&o).expect_err("rejected");
            assert!(e.to_string().contains(field), "{e}");
        }
        let e = serde_json::from_str::<SettingsOverride>(r#"{"iql_step": 5}"#)
            .expect_err("unknown field");
        assert!(e.to_string().contains("iql_step"), "{e}");
    }
}
