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

/// Runs `f(i)` for `i in 0..n` on up to `threads` worker threads (0: one per core) and
/// returns the results in index order.
///
/// With several workers each runs inside a rayon pool of its own single thread, which
/// flushes denormals: the parallel loops inside the fused ops then stay on the worker's
/// core, one single-threaded learner per core, instead of queueing on rayon's shared global
/// pool from every worker at once. One worker runs on the calling setup (the global pool,
/// both cores for large products).
pub fn parallel_map<T, F>(n: usize, threads: usize, f: F) -> crate::Result<Vec<T>>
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
    // After a failure no new item starts (the running ones finish), and every failure is
    // reported, not only the first.
    let work = || loop {
        if failed.load(std::sync::atomic::Ordering::SeqCst) {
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
    let results: Vec<Option<crate::Result<T>>> = slots
        .into_iter()
        .map(|s| s.into_inner().ok().flatten())
        .collect();
    if failed.into_inner() {
        let mut errors: Vec<(usize, crate::Error)> = results
            .into_iter()
            .enumerate()
            .filter_map(|(i, r)| match r {
                Some(Err(e)) => Some((i, e)),
                _ => None,
            })
            .collect();
        let not_started = n - next.into_inner().min(n);
        return Err(match errors.len() {
            1 if not_started == 0 => errors.remove(0).1,
            _ => crate::Error::Worker(format!(
                "{} of {n} items failed{}: {}",
                errors.len(),
                if not_started > 0 {
                    format!(" ({not_started} not started after the first failure)")
                } else {
                    String::new()
                },
                errors
                    .iter()
                    .map(|(i, e)| format!("item {i}: {e}"))
                    .collect::<Vec<_>>()
                    .join("; ")
            )),
        });
    }
    results
        .into_iter()
        .enumerate()
        .map(|(i, r)| {
            r.unwrap_or_else(|| Err(crate::Error::Worker(format!("no result for item {i}"))))
        })
        .collect()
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
}
