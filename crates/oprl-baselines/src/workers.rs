//! The one thread policy: how many threads the kernels of a worker get, whatever runs them.
//!
//! Work items (sweep cells, chain instances) run on [`parallel_map`]'s workers; with several
//! workers each is one single-threaded learner on its own core, which beats two threads per
//! learner on this hardware. Our kernels take their parallelism from the rayon pool they run
//! in, so a worker's pool is all they need; candle sizes its elementwise pool once per process
//! from the environment, so [`limit_candle_pool`] sets that before candle's first kernel.
//! Seeds never depend on threads: results are the same for any worker count.

/// The environment variable candle sizes its elementwise pool from (before `RAYON_NUM_THREADS`).
pub const CANDLE_THREADS_ENV: &str = "CANDLE_NUM_THREADS";

/// Sizes candle's per-process elementwise pool to `threads` unless the user set
/// `CANDLE_NUM_THREADS` or `RAYON_NUM_THREADS` (their choice stands). Takes effect only before
/// candle's first pooled kernel, so callers run it at start-up.
pub fn limit_candle_pool(threads: usize) {
    let user_set = std::env::var_os(CANDLE_THREADS_ENV).is_some()
        || std::env::var_os("RAYON_NUM_THREADS").is_some();
    if !user_set {
        std::env::set_var(CANDLE_THREADS_ENV, threads.max(1).to_string());
    }
}

/// The policy for `workers` concurrent learners (0: one per core): with more than one, every
/// pool sized from the environment (rayon's global pool, candle's matmul threads and its
/// elementwise pool) gets one thread, unless the user set `RAYON_NUM_THREADS`. Run it before
/// the first kernel.
pub fn one_thread_per_worker(workers: usize) {
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    let workers = if workers == 0 { cores } else { workers };
    if workers > 1 && std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
}

/// Runs `f` on a rayon pool of `threads` threads (candle's kernels and ours take their
/// parallelism from the pool they run in), each flushing denormals as training does.
pub fn on_threads<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> crate::Result<T> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .start_handler(|_| nn_kernels::flush_denormals())
        .build()
        .map_err(|e| crate::Error::Worker(format!("thread pool of {threads}: {e}")))?;
    Ok(pool.install(f))
}

/// What a pool of workers does once an item has failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum OnFailure {
    /// No new item starts (the running ones finish): a broken setup shows at once.
    #[default]
    Stop,
    /// Every item still runs; the failures are reported together at the end (for a long
    /// unattended sweep, where one broken cell should not idle the machine).
    KeepGoing,
}

/// Runs `f(i)` for `i in 0..n` on up to `threads` worker threads (0: one per core) and
/// returns each item's outcome in index order: `None` for an item that never started because
/// an earlier one failed under [`OnFailure::Stop`].
///
/// With several workers each runs inside a rayon pool of its own single thread, which
/// flushes denormals: the parallel loops inside the fused ops then stay on the worker's
/// core, one single-threaded learner per core, instead of queueing on rayon's shared global
/// pool from every worker at once. One worker runs on the calling setup (the global pool,
/// both cores for large products).
pub fn parallel_outcomes<T, F>(
    n: usize,
    threads: usize,
    on_failure: OnFailure,
    f: F,
) -> crate::Result<Vec<Option<crate::Result<T>>>>
where
    T: Send,
    F: Fn(usize) -> crate::Result<T> + Sync,
{
    let threads = if threads == 0 {
        std::thread::available_parallelism().map_or(1, usize::from)
    } else {
        threads
    }
    .clamp(1, n.max(1));
    let next = std::sync::atomic::AtomicUsize::new(0);
    let failed = std::sync::atomic::AtomicBool::new(false);
    let slots: Vec<std::sync::Mutex<Option<crate::Result<T>>>> =
        (0..n).map(|_| std::sync::Mutex::new(None)).collect();
    let work = || loop {
        if on_failure == OnFailure::Stop && failed.load(std::sync::atomic::Ordering::SeqCst) {
            break;
        }
        let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        if i >= n {
            break;
        }
        let r = f(i);
        if r.is_err() {
            failed.store(true, std::sync::atomic::Ordering::SeqCst);
        }
        if let Ok(mut slot) = slots[i].lock() {
            *slot = Some(r);
        }
    };
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads)
            .map(|_| {
                scope.spawn(|| -> crate::Result<()> {
                    if threads == 1 {
                        work();
                        return Ok(());
                    }
                    let pool = rayon::ThreadPoolBuilder::new()
                        .num_threads(1)
                        .start_handler(|_| nn_kernels::flush_denormals())
                        .build()
                        .map_err(|e| crate::Error::Worker(format!("worker thread pool: {e}")))?;
                    pool.install(work);
                    Ok(())
                })
            })
            .collect();
        for h in handles {
            h.join()
                .map_err(|_| crate::Error::Worker("a worker panicked".into()))??;
        }
        Ok::<(), crate::Error>(())
    })?;
    Ok(slots
        .into_iter()
        .map(|s| s.into_inner().ok().flatten())
        .collect())
}

/// The items that failed in a [`parallel_outcomes`] run, and how many never started.
#[derive(Debug)]
pub struct Failures {
    /// Items in all.
    pub items: usize,
    /// Each failed item's index and error, in index order.
    pub errors: Vec<(usize, crate::Error)>,
    /// Items that never started (after a failure under [`OnFailure::Stop`]).
    pub not_started: usize,
}

impl Failures {
    /// `k of n <what> failed (m not started after the first failure): <name(i)>: <error>; …`.
    pub fn describe(&self, what: &str, name: impl Fn(usize) -> String) -> String {
        format!(
            "{} of {} {what} failed{}: {}",
            self.errors.len(),
            self.items,
            if self.not_started > 0 {
                format!(
                    " ({} not started after the first failure)",
                    self.not_started
                )
            } else {
                String::new()
            },
            self.errors
                .iter()
                .map(|(i, e)| format!("{}: {e}", name(*i)))
                .collect::<Vec<_>>()
                .join("; ")
        )
    }
}

/// The items' results in index order, or what failed and what never started.
pub fn collect_outcomes<T>(
    outcomes: Vec<Option<crate::Result<T>>>,
) -> std::result::Result<Vec<T>, Failures> {
    let items = outcomes.len();
    let mut results = Vec::with_capacity(items);
    let mut errors = Vec::new();
    let mut not_started = 0;
    for (i, o) in outcomes.into_iter().enumerate() {
        match o {
            Some(Ok(r)) => results.push(r),
            Some(Err(e)) => errors.push((i, e)),
            None => not_started += 1,
        }
    }
    if errors.is_empty() && not_started == 0 {
        Ok(results)
    } else {
        Err(Failures {
            items,
            errors,
            not_started,
        })
    }
}

/// [`parallel_outcomes`] under [`OnFailure::Stop`], collected: the results in index order,
/// or an error naming every failed item by index.
pub fn parallel_map<T, F>(n: usize, threads: usize, f: F) -> crate::Result<Vec<T>>
where
    T: Send,
    F: Fn(usize) -> crate::Result<T> + Sync,
{
    collect_outcomes(parallel_outcomes(n, threads, OnFailure::Stop, f)?).map_err(|mut failures| {
        // A lone failure among items that all started is returned as it is.
        if failures.errors.len() == 1 && failures.not_started == 0 {
            failures.errors.remove(0).1
        } else {
            crate::Error::Worker(failures.describe("items", |i| format!("item {i}")))
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failure_stops_new_items_and_every_failure_is_reported() {
        let started = std::sync::atomic::AtomicUsize::new(0);
        let r = parallel_map(100, 1, |i| {
            started.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
            if i == 3 {
                Err(crate::Error::Worker("cell 3 broke".into()))
            } else {
                Ok(i)
            }
        });
        let e = r.unwrap_err().to_string();
        assert_eq!(started.into_inner(), 4, "nothing starts after the failure");
        assert!(
            e.contains("1 of 100") && e.contains("cell 3 broke") && e.contains("96 not started"),
            "{e}"
        );
        // Two workers, two failures (both running at once): both named.
        let both = std::sync::Barrier::new(2);
        let e = parallel_map(2, 2, |i| -> crate::Result<usize> {
            both.wait();
            Err(crate::Error::Worker(format!("broke {i}")))
        })
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("2 of 2") && e.contains("broke 0") && e.contains("broke 1"),
            "{e}"
        );
        // One failure among items that all ran: that error itself.
        let e = parallel_map(1, 1, |_| -> crate::Result<usize> {
            Err(crate::Error::Worker("only".into()))
        })
        .unwrap_err()
        .to_string();
        assert_eq!(e, "worker thread failed: only");
        assert_eq!(parallel_map(5, 2, Ok).unwrap(), vec![0, 1, 2, 3, 4]);
    }

    #[test]
    fn keep_going_runs_every_item_past_failures_and_reports_them_all() {
        for threads in [1, 2] {
            let started = std::sync::atomic::AtomicUsize::new(0);
            let outcomes = parallel_outcomes(10, threads, OnFailure::KeepGoing, |i| {
                started.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                if i % 4 == 1 {
                    Err(crate::Error::Worker(format!("broke {i}")))
                } else {
                    Ok(i)
                }
            })
            .unwrap();
            assert_eq!(started.into_inner(), 10, "every item ran");
            assert!(outcomes.iter().all(Option::is_some));
            let failures = collect_outcomes(outcomes).unwrap_err();
            assert_eq!(failures.not_started, 0);
            let failed: Vec<usize> = failures.errors.iter().map(|(i, _)| *i).collect();
            assert_eq!(failed, vec![1, 5, 9]);
            assert_eq!(
                failures.describe("cells", |i| format!("cell {i}")),
                "3 of 10 cells failed: cell 1: worker thread failed: broke 1; \
                 cell 5: worker thread failed: broke 5; cell 9: worker thread failed: broke 9"
            );
        }
    }
}
