//! Where a result came from: the code (crate version, the git commit it was built from and
//! whether the sources differed from that commit) and the CPU it ran on (its model name, its
//! family and model numbers, and the family of fp32 matrix kernels it gave: the digits
//! depend on the kernels and on the cache sizes they block by). Recorded in every
//! cell's `result.json`, so a results page can say which code and machine computed it, and
//! timings are read against the machine that produced them.
//!
//! The commit is the binary's to know: the `pbrl` binary's build script reads it from git
//! and the binary calls [`record_build`] once at start. A program of its own that depends on
//! this crate can do the same; without it, results record the version alone.

use std::sync::OnceLock;

use serde::{Deserialize, Serialize};

/// The commit and dirty flag [`record_build`] was given.
static BUILD: OnceLock<(String, bool)> = OnceLock::new();

/// Records the git commit the running program was built from, and whether its sources
/// differed from that commit, for every result this process writes. The first call wins;
/// later ones are ignored (a process has one build).
pub fn record_build(commit: &str, dirty: bool) {
    let _ = BUILD.set((commit.to_string(), dirty));
}

/// The code and machine behind a result.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Provenance {
    /// pbrl's version (the workspace's, shared by every crate).
    pub version: String,
    /// The git commit the binary was built from; absent when it was built outside a git
    /// checkout (from a source archive).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub commit: Option<String>,
    /// The sources (crates, manifests, lock file) differed from `commit` when it was built:
    /// the commit alone does not reproduce the result.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub dirty: bool,
    /// The CPU's model name (Linux's `/proc/cpuinfo`); absent where it cannot be read.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cpu: Option<String>,
    /// The CPU's family and model numbers (`/proc/cpuinfo`'s `cpu family` and `model`, as
    /// `family 26 model 2`), which tell apart CPUs a hypervisor gives one model name (a Zen 4
    /// and a Zen 5 both read `AMD EPYC`, with different cache sizes, which the fp32 kernels
    /// block by); absent where not reported (outside x86 Linux) and in results written
    /// before it was recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cpu_id: Option<String>,
    /// The fp32 matrix products' micro-kernel family on that CPU
    /// ([`nn_kernels::fp32_gemm_kernels`]: `avx512f`, `fma`, …), which the model name does
    /// not always tell (a hypervisor's `AMD EPYC` names CPUs with and without AVX-512);
    /// absent in results written before it was recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fp32_kernels: Option<String>,
}

impl Provenance {
    /// This build (as [`record_build`] recorded it) on this machine.
    pub fn current() -> Self {
        let build = BUILD.get();
        let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
        Self {
            version: env!("CARGO_PKG_VERSION").to_string(),
            commit: build.map(|(c, _)| c.clone()),
            dirty: build.is_some_and(|(_, d)| *d),
            cpu: model_name(&cpuinfo),
            cpu_id: family_and_model(&cpuinfo),
            fp32_kernels: Some(nn_kernels::fp32_gemm_kernels().to_string()),
        }
    }

    /// The code, as one short label: `274aa98`, `274aa98 + uncommitted changes`, or
    /// `version 0.1.0` without a commit.
    pub fn code_label(&self) -> String {
        match &self.commit {
            Some(c) => {
                let short = &c[..c.len().min(7)];
                if self.dirty {
                    format!("{short} + uncommitted changes")
                } else {
                    short.to_string()
                }
            }
            None => format!("version {}", self.version),
        }
    }

    /// The machine, as one short label: `AMD EPYC`, `AMD EPYC (family 26 model 2), avx512f
    /// kernels`, or `None` when nothing of it is recorded.
    pub fn machine_label(&self) -> Option<String> {
        if self.cpu.is_none() && self.cpu_id.is_none() && self.fp32_kernels.is_none() {
            return None;
        }
        let mut label = self.cpu.as_deref().unwrap_or("an unnamed CPU").to_string();
        if let Some(id) = &self.cpu_id {
            label.push_str(&format!(" ({id})"));
        }
        if let Some(k) = &self.fp32_kernels {
            label.push_str(&format!(", {k} kernels"));
        }
        Some(label)
    }
}

/// The first value of `key` in `/proc/cpuinfo`'s text, whitespace collapsed.
fn cpuinfo_field(cpuinfo: &str, key: &str) -> Option<String> {
    cpuinfo.lines().find_map(|line| {
        let (k, value) = line.split_once(':')?;
        (k.trim() == key).then(|| value.split_whitespace().collect::<Vec<_>>().join(" "))
    })
}

/// The first `model name`.
fn model_name(cpuinfo: &str) -> Option<String> {
    cpuinfo_field(cpuinfo, "model name")
}

/// `family F model M` from the first `cpu family` and `model` (x86 reports both).
fn family_and_model(cpuinfo: &str) -> Option<String> {
    let family = cpuinfo_field(cpuinfo, "cpu family")?;
    let model = cpuinfo_field(cpuinfo, "model")?;
    Some(format!("family {family} model {model}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_model_name_is_the_first_one_collapsed() {
        let text = "processor\t: 0\nmodel name\t: AMD EPYC  7B13 64-Core Processor\n\
                    processor\t: 1\nmodel name\t: something else\n";
        assert_eq!(
            model_name(text).as_deref(),
            Some("AMD EPYC 7B13 64-Core Processor")
        );
        assert_eq!(model_name("processor : 0\n"), None);
    }

    #[test]
    fn the_family_and_model_are_the_first_ones_and_need_both_fields() {
        let text = "processor\t: 0\ncpu family\t: 26\nmodel\t\t: 2\n\
                    model name\t: AMD EPYC\nprocessor\t: 1\ncpu family\t: 25\nmodel\t\t: 17\n";
        assert_eq!(family_and_model(text).as_deref(), Some("family 26 model 2"));
        // `model name` is not `model`; an ARM cpuinfo has neither field.
        assert_eq!(family_and_model("cpu family : 6\nmodel name : X\n"), None);
        assert_eq!(family_and_model("processor : 0\nCPU part : 0xd0c\n"), None);
    }

    #[test]
    fn the_recorded_build_is_the_current_one_and_the_first_call_wins() {
        // The only test of this crate that records a build (the record is per process).
        let commit = "274aa98c0ffee00000000000000000000000beef";
        record_build(commit, true);
        record_build("another", false);
        let p = Provenance::current();
        assert_eq!(p.version, env!("CARGO_PKG_VERSION"));
        assert_eq!(p.commit.as_deref(), Some(commit));
        assert!(p.dirty);
        assert_eq!(
            p.fp32_kernels.as_deref(),
            Some(nn_kernels::fp32_gemm_kernels())
        );
    }

    #[test]
    fn the_machine_label_names_the_kernels_where_recorded() {
        let mut p = Provenance {
            version: "0.1.0".into(),
            commit: None,
            dirty: false,
            cpu: None,
            cpu_id: None,
            fp32_kernels: None,
        };
        assert_eq!(p.machine_label(), None);
        p.fp32_kernels = Some("fma".into());
        assert_eq!(
            p.machine_label().as_deref(),
            Some("an unnamed CPU, fma kernels")
        );
        p.cpu = Some("AMD EPYC".into());
        assert_eq!(p.machine_label().as_deref(), Some("AMD EPYC, fma kernels"));
        p.cpu_id = Some("family 26 model 2".into());
        assert_eq!(
            p.machine_label().as_deref(),
            Some("AMD EPYC (family 26 model 2), fma kernels")
        );
        p.fp32_kernels = None;
        assert_eq!(
            p.machine_label().as_deref(),
            Some("AMD EPYC (family 26 model 2)")
        );
        // Results written before the field existed read as the CPU alone.
        let old: Provenance =
            serde_json::from_str(r#"{"version":"0.1.0","cpu":"AMD EPYC"}"#).unwrap();
        assert_eq!((&old.cpu_id, &old.fp32_kernels), (&None, &None));
        assert_eq!(old.machine_label().as_deref(), Some("AMD EPYC"));
    }

    #[test]
    fn labels_say_what_reproduces_the_result() {
        let mut p = Provenance {
            version: "0.1.0".into(),
            commit: Some("274aa98c0ffee00000000000000000000000beef".into()),
            dirty: false,
            cpu: None,
            cpu_id: None,
            fp32_kernels: None,
        };
        assert_eq!(p.code_label(), "274aa98");
        p.dirty = true;
        assert_eq!(p.code_label(), "274aa98 + uncommitted changes");
        p.commit = None;
        assert_eq!(p.code_label(), "version 0.1.0");
        // Clean, commit-less records leave the optional fields out of the file.
        p.dirty = false;
        assert_eq!(serde_json::to_string(&p).unwrap(), r#"{"version":"0.1.0"}"#);
    }
}
