//! # pbrl-fuzz
//!
//! A seeded, structure-aware mutation fuzzer for every reader of files a user hands pbrl:
//! D4RL and Minari HDF5, npz, pickles (the PT and Uni-RLHF label importers' decoder),
//! preference-set JSON, the label journal, method files and chain configs. Stable Rust, no
//! instrumentation: each target starts from valid files (real h5py/numpy/pickle fixtures and
//! files our writers produce), mutates them (bit flips, interesting integers over length and
//! offset fields, chunk deletion/duplication/splicing, truncation, JSON-number swaps) and runs
//! the reader on each result in-process.
//!
//! What counts as a finding: a **panic** (caught, input kept), a **hang** (an input that takes
//! longer than [`HANG_SECONDS`]; a watchdog aborts the process after [`ABORT_SECONDS`], leaving
//! the input in `current.<ext>`), an **allocation above the bound** (tracked by
//! [`CountingAlloc`], which the fuzz binary and its tests install). A clean `Err` is the
//! reader doing its job.

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use datasets::pickle::{parse_pickle, write_pickle_bytes, NdArray, PyValue};
use datasets::{
    LabelRecord, OfflineDataset, PreferenceLabel, PreferenceSet, Segment, WeightedSegment,
};

/// An input slower than this is reported as a hang.
pub const HANG_SECONDS: f64 = 2.0;
/// An input still running after this aborts the process (its input is left on disk).
pub const ABORT_SECONDS: u64 = 30;
/// The largest single allocation an input may cause (inputs are at most a few hundred KB).
pub const ALLOCATION_BOUND: usize = 256 << 20;
/// A request above this is refused outright (the process aborts, leaving its input), so a
/// runaway size cannot take the machine down.
const REFUSE_ABOVE: usize = 1 << 30;

static LARGEST: AtomicUsize = AtomicUsize::new(0);

/// A global allocator that records the largest single request (and refuses absurd ones).
pub struct CountingAlloc;

// The one unsafe block of this crate: a global allocator is an unsafe trait.
// SAFETY: every call forwards to the system allocator with the caller's layout; the only
// addition is bookkeeping on an atomic and refusing (null) requests above REFUSE_ABOVE, which
// the GlobalAlloc contract allows.
#[allow(unsafe_code)]
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        LARGEST.fetch_max(layout.size(), Ordering::Relaxed);
        if layout.size() > REFUSE_ABOVE {
            return std::ptr::null_mut();
        }
        // SAFETY: forwarded with the caller's valid layout.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `alloc`/`realloc` above with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        LARGEST.fetch_max(new_size, Ordering::Relaxed);
        if new_size > REFUSE_ABOVE {
            return std::ptr::null_mut();
        }
        // SAFETY: forwarded with the caller's valid pointer, layout and size.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// SplitMix64: the mutator's stream (seeded: a run is reproducible).
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        let x = datasets::seed::mix(self.0);
        self.0 = self.0.wrapping_add(datasets::seed::GOLDEN_GAMMA);
        x
    }

    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

/// Integers that break length and offset arithmetic.
const INTERESTING: [u64; 12] = [
    0,
    1,
    2,
    7,
    0x7f,
    0xff,
    0x7fff_ffff,
    0xffff_ffff,
    0x8000_0000_0000_0000,
    u64::MAX,
    1 << 40,
    65_536,
];

/// JSON values that break typed fields.
const JSON_SWAPS: [&str; 10] = [
    "0",
    "-1",
    "1e308",
    "18446744073709551616",
    "999999999999",
    "null",
    "\"x\"",
    "[]",
    "{}",
    "true",
];

/// One mutation of `input` (structure-aware for JSON text), drawing splice material from
/// `seeds`.
fn mutate(input: &[u8], seeds: &[Vec<u8>], json: bool, rng: &mut Rng) -> Vec<u8> {
    let mut v = input.to_vec();
    let rounds = 1 + rng.below(4);
    for _ in 0..rounds {
        let n = v.len();
        match rng.below(if json { 10 } else { 8 }) {
            0 if n > 0 => {
                let i = rng.below(n);
                v[i] ^= 1 << rng.below(8);
            }
            1 if n > 0 => {
                let i = rng.below(n);
                v[i] = [0u8, 0xff, 0x7f, 0x80, b'0', b'9'][rng.below(6)];
            }
            2 if n >= 8 => {
                // An interesting integer over 1, 2, 4 or 8 bytes, either endianness.
                let width = [1usize, 2, 4, 8][rng.below(4)];
                let i = rng.below(n - width + 1);
                let x = INTERESTING[rng.below(INTERESTING.len())];
                let bytes = if rng.below(2) == 0 {
                    x.to_le_bytes()
                } else {
                    x.to_be_bytes()
                };
                v[i..i + width].copy_from_slice(&bytes[..width]);
            }
            3 if n > 1 => {
                let a = rng.below(n);
                let len = 1 + rng.below((n - a).min(512));
                v.drain(a..a + len);
            }
            4 if n > 1 => {
                let a = rng.below(n);
                let len = 1 + rng.below((n - a).min(512));
                let chunk = v[a..a + len].to_vec();
                let at = rng.below(n);
                v.splice(at..at, chunk);
            }
            5 if n > 0 => {
                let cut = rng.below(n);
                v.truncate(cut);
            }
            6 => {
                // Splice: a piece of another seed at the same offset.
                let other = &seeds[rng.below(seeds.len())];
                if !other.is_empty() && n > 0 {
                    let a = rng.below(n.min(other.len()));
                    let len = 1 + rng.below((other.len() - a).min(256));
                    let end = (a + len).min(n);
                    v[a..end].copy_from_slice(&other[a..end]);
                }
            }
            7 => {
                let at = rng.below(n + 1);
                let bytes: Vec<u8> = (0..1 + rng.below(16)).map(|_| rng.next() as u8).collect();
                v.splice(at..at, bytes);
            }
            8 | 9 if json => {
                // Replace a JSON number or literal with a hostile value.
                let starts: Vec<usize> = (0..n)
                    .filter(|&i| {
                        (v[i].is_ascii_digit() || v[i] == b'-' || v[i] == b'n' || v[i] == b't')
                            && (i == 0 || !v[i - 1].is_ascii_alphanumeric())
                    })
                    .collect();
                if !starts.is_empty() {
                    let a = starts[rng.below(starts.len())];
                    let mut b = a + 1;
                    while b < n && (v[b].is_ascii_alphanumeric() || b".+-".contains(&v[b])) {
                        b += 1;
                    }
                    let swap = JSON_SWAPS[rng.below(JSON_SWAPS.len())];
                    v.splice(a..b, swap.bytes());
                }
            }
            _ => {}
        }
    }
    v
}

/// One reader under test.
pub struct Target {
    /// Its name (`pbrl-fuzz --target NAME`).
    pub name: &'static str,
    /// The extension its input file gets.
    pub extension: &'static str,
    /// Whether inputs are JSON text (enables JSON-aware mutations).
    pub json: bool,
    /// Valid inputs to start from.
    pub seeds: Vec<Vec<u8>>,
    /// Runs the reader on the file; `Err` is a clean refusal.
    pub run: fn(&Path) -> Result<(), String>,
}

fn fixture(rel: &str) -> anyhow::Result<Vec<u8>> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../datasets/tests/data")
        .join(rel);
    std::fs::read(&path).map_err(|e| anyhow::anyhow!("reading seed {}: {e}", path.display()))
}

fn written(f: impl FnOnce(&Path) -> datasets::Result<()>, ext: &str) -> anyhow::Result<Vec<u8>> {
    let dir = tempfile::tempdir()?;
    let p = dir.path().join(format!("seed.{ext}"));
    f(&p)?;
    Ok(std::fs::read(&p)?)
}

/// The dataset label files refer to in the label targets.
fn label_dataset() -> OfflineDataset {
    datasets::testing::tiny()
}

fn label_set(ds: &OfflineDataset) -> anyhow::Result<PreferenceSet> {
    let mut set = PreferenceSet::new();
    for (round, (a, b, label)) in [
        (0usize, 1usize, PreferenceLabel::First),
        (1, 0, PreferenceLabel::Second),
    ]
    .into_iter()
    .enumerate()
    {
        set.push(LabelRecord {
            first: WeightedSegment::unweighted(Segment::new(a, 0, 2)),
            second: WeightedSegment::weighted(Segment::new(b, 1, 2), vec![0.5, -1.0])?,
            label,
            dataset_hash: ds.hash().into(),
            segment_length: 2,
            teacher: "fuzz".into(),
            strategy: "seed".into(),
            round,
            seed: 3,
        })?;
    }
    Ok(set)
}

fn text(path: &Path) -> Result<String, String> {
    std::fs::read_to_string(path).map_err(|e| e.to_string())
}

/// Every target with its seeds.
pub fn targets() -> anyhow::Result<Vec<Target>> {
    let tiny = datasets::testing::tiny();
    let labels = label_set(&label_dataset())?;
    let pickle_seed = write_pickle_bytes(&PyValue::Dict(vec![
        (
            PyValue::Str("indices".into()),
            PyValue::Array(
                NdArray::from_i64(&[0, 5, 70_000, -3], false).map_err(anyhow::Error::msg)?,
            ),
        ),
        (
            PyValue::Str("rest".into()),
            PyValue::Tuple(vec![
                PyValue::Float(1.5),
                PyValue::Bool(true),
                PyValue::None,
            ]),
        ),
    ]))
    .map_err(anyhow::Error::msg)?;
    let journal_seed = {
        let dir = tempfile::tempdir()?;
        let p = dir.path().join("journal.jsonl");
        let ds = label_dataset();
        let (mut j, _) = datasets::journal::LabelJournal::open(&p, &ds)?;
        for r in labels.records() {
            j.append(r)?;
        }
        drop(j);
        std::fs::read(&p)?
    };
    let method = |name: &str| -> anyhow::Result<Vec<u8>> {
        Ok(serde_json::to_vec_pretty(
            &oprl_baselines::MethodConfig::resolve(name)?,
        )?)
    };
    Ok(vec![
        Target {
            name: "d4rl-hdf5",
            extension: "hdf5",
            json: false,
            seeds: vec![
                fixture("formats/d4rl_h5py.hdf5")?,
                written(|p| datasets::write_d4rl_hdf5(&tiny, p), "hdf5")?,
            ],
            run: |p| {
                datasets::read_d4rl_hdf5(p)
                    .map(drop)
                    .map_err(|e| e.to_string())
            },
        },
        Target {
            name: "minari-hdf5",
            extension: "hdf5",
            json: false,
            seeds: vec![fixture("formats/minari_h5py.hdf5")?],
            run: |p| {
                datasets::read_minari_hdf5(p)
                    .map(drop)
                    .map_err(|e| e.to_string())
            },
        },
        Target {
            name: "npz",
            extension: "npz",
            json: false,
            seeds: vec![
                fixture("formats/d4rl_numpy.npz")?,
                written(|p| datasets::write_npz(&tiny, p, false), "npz")?,
                written(|p| datasets::write_npz(&tiny, p, true), "npz")?,
            ],
            run: |p| datasets::read_npz(p).map(drop).map_err(|e| e.to_string()),
        },
        Target {
            name: "pickle",
            extension: "pkl",
            json: false,
            seeds: vec![
                fixture("labels/pt-antmaze-medium-play-v2/label_human")?,
                fixture("labels/pt-antmaze-medium-play-v2/indices_num1000")?,
                pickle_seed,
            ],
            run: |p| {
                let bytes = std::fs::read(p).map_err(|e| e.to_string())?;
                parse_pickle(&bytes).map(drop)
            },
        },
        Target {
            name: "preference-json",
            extension: "json",
            json: true,
            seeds: vec![labels.to_json().into_bytes()],
            run: |p| {
                let set = PreferenceSet::from_json(&text(p)?, p).map_err(|e| e.to_string())?;
                set.validate_for(&label_dataset())
                    .map_err(|e| e.to_string())
            },
        },
        Target {
            name: "journal",
            extension: "jsonl",
            json: true,
            seeds: vec![journal_seed],
            run: |p| {
                datasets::journal::LabelJournal::open(p, &label_dataset())
                    .map(drop)
                    .map_err(|e| e.to_string())
            },
        },
        Target {
            name: "method-json",
            extension: "json",
            json: true,
            seeds: vec![method("opride")?, method("oprl")?, method("pt-pds")?],
            run: |p| {
                oprl_baselines::MethodConfig::parse(&text(p)?, "fuzz")
                    .map(drop)
                    .map_err(|e| e.to_string())
            },
        },
        Target {
            name: "chain-config",
            extension: "json",
            json: true,
            seeds: vec![serde_json::to_vec_pretty(
                &oprl_baselines::ChainExperimentConfig::default(),
            )?],
            run: |p| {
                let c: oprl_baselines::ChainExperimentConfig =
                    serde_json::from_str(&text(p)?).map_err(|e| e.to_string())?;
                c.validate().map_err(|e| e.to_string())
            },
        },
    ])
}

/// What one target's run found.
#[derive(Debug, Clone, Default)]
pub struct Report {
    /// The target.
    pub target: String,
    /// Inputs run.
    pub inputs: u64,
    /// Inputs the reader accepted.
    pub accepted: u64,
    /// Inputs it refused with an error.
    pub refused: u64,
    /// Inputs that panicked (kept under `crashes/`).
    pub panics: u64,
    /// Inputs slower than [`HANG_SECONDS`] (kept under `hangs/`).
    pub hangs: u64,
    /// Inputs with an allocation above [`ALLOCATION_BOUND`] (kept under `allocations/`).
    pub big_allocations: u64,
    /// The largest single allocation any input caused, in bytes.
    pub largest_allocation: usize,
    /// The slowest input, in seconds.
    pub slowest_seconds: f64,
    /// Wall time.
    pub seconds: f64,
}

static BEAT: AtomicU64 = AtomicU64::new(0);

/// Aborts the process when one input runs past [`ABORT_SECONDS`] (a true hang cannot be
/// interrupted in-process); its input stays in the work directory.
fn watchdog() {
    static STARTED: std::sync::Once = std::sync::Once::new();
    STARTED.call_once(|| {
        std::thread::spawn(|| {
            let mut last = (u64::MAX, Instant::now());
            loop {
                std::thread::sleep(Duration::from_millis(500));
                let beat = BEAT.load(Ordering::Relaxed);
                if beat != last.0 {
                    last = (beat, Instant::now());
                } else if beat % 2 == 1 && last.1.elapsed().as_secs() >= ABORT_SECONDS {
                    eprintln!("pbrl-fuzz: one input ran {ABORT_SECONDS} s: a hang; its input is the work directory's current.* file");
                    std::process::abort();
                }
            }
        });
    });
}

fn keep(out: &Path, kind: &str, target: &Target, n: u64, input: &[u8]) -> anyhow::Result<PathBuf> {
    let dir = out.join(kind);
    std::fs::create_dir_all(&dir)?;
    let p = dir.join(format!("{}-{n}.{}", target.name, target.extension));
    std::fs::write(&p, input)?;
    Ok(p)
}

/// Fuzzes `target` for `iterations` inputs or `seconds`, whichever ends first, from `seed`;
/// findings go under `out`.
pub fn fuzz(
    target: &Target,
    iterations: u64,
    seconds: f64,
    seed: u64,
    out: &Path,
) -> anyhow::Result<Report> {
    watchdog();
    std::fs::create_dir_all(out)?;
    let input_path = out.join(format!("current.{}", target.extension));
    let mut rng = Rng(datasets::seed::derive(seed, target.name.len() as u64));
    let mut report = Report {
        target: target.name.into(),
        ..Report::default()
    };
    // Findings are reported, not printed as panics.
    let quiet = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let start = Instant::now();
    let mut corpus: Vec<Vec<u8>> = target.seeds.clone();
    while report.inputs < iterations && start.elapsed().as_secs_f64() < seconds {
        let base = &corpus[rng.below(corpus.len())];
        let input = if report.inputs < target.seeds.len() as u64 {
            base.clone()
        } else {
            mutate(base, &target.seeds, target.json, &mut rng)
        };
        std::fs::write(&input_path, &input)?;
        LARGEST.store(0, Ordering::Relaxed);
        BEAT.fetch_add(1, Ordering::Relaxed);
        let t = Instant::now();
        let outcome = std::panic::catch_unwind(|| (target.run)(&input_path));
        let took = t.elapsed().as_secs_f64();
        BEAT.fetch_add(1, Ordering::Relaxed);
        let largest = LARGEST.load(Ordering::Relaxed);
        report.inputs += 1;
        report.largest_allocation = report.largest_allocation.max(largest);
        report.slowest_seconds = report.slowest_seconds.max(took);
        match outcome {
            Ok(Ok(())) => {
                report.accepted += 1;
                // Accepted mutants are valid files too: a small corpus grows from them.
                if corpus.len() < 64 && input.len() < 1 << 20 {
                    corpus.push(input.clone());
                }
            }
            Ok(Err(_)) => report.refused += 1,
            Err(_) => {
                report.panics += 1;
                keep(out, "crashes", target, report.panics, &input)?;
            }
        }
        if took > HANG_SECONDS {
            report.hangs += 1;
            keep(out, "hangs", target, report.hangs, &input)?;
        }
        if largest > ALLOCATION_BOUND {
            report.big_allocations += 1;
            keep(out, "allocations", target, report.big_allocations, &input)?;
        }
    }
    std::panic::set_hook(quiet);
    report.seconds = start.elapsed().as_secs_f64();
    Ok(report)
}

/// One reader run on one file.
#[derive(Debug, Clone)]
pub struct Replay {
    /// `accepted`, `refused: <message>` or `panicked`.
    pub outcome: String,
    /// Wall time.
    pub seconds: f64,
    /// The largest single allocation, in bytes.
    pub largest_allocation: usize,
}

/// Runs `target`'s reader once on `file` (a kept finding, to debug it).
pub fn replay(target: &Target, file: &Path) -> Replay {
    LARGEST.store(0, Ordering::Relaxed);
    let t = Instant::now();
    let outcome = match std::panic::catch_unwind(|| (target.run)(file)) {
        Ok(Ok(())) => "accepted".to_string(),
        Ok(Err(e)) => format!("refused: {e}"),
        Err(_) => "panicked".to_string(),
    };
    Replay {
        outcome,
        seconds: t.elapsed().as_secs_f64(),
        largest_allocation: LARGEST.load(Ordering::Relaxed),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mutation_is_seeded_and_changes_the_input() {
        let seed = b"{\"a\": 12, \"b\": [1, 2, 3], \"c\": true}".to_vec();
        let run = |s| {
            let mut rng = Rng(s);
            (0..20)
                .map(|_| mutate(&seed, std::slice::from_ref(&seed), true, &mut rng))
                .collect::<Vec<_>>()
        };
        assert_eq!(run(1), run(1));
        assert_ne!(run(1), run(2));
        assert!(run(1).iter().any(|m| m != &seed));
    }
}
