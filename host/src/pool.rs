//! The host's one worker pool: [`par_map`] maps a function over `0..len` on scoped threads,
//! each taking the next index from a shared counter, and returns the results in index order,
//! so a result never depends on the thread count. The LP campaign (`sapo bench lp-campaign`)
//! runs on it; the demonstration builders (`rl::demofile`, `rl::demos`) keep their own until
//! they move to it.

use std::sync::atomic::{AtomicUsize, Ordering};

/// The default thread count: every core (1 where that is unknown).
pub fn default_threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Maps `f` over `0..len` on `threads` threads (at least 1, at most `len`); results in index
/// order. `tick` is called from the workers with the number finished so far. The first error
/// in index order among the indices run is returned (a failure stops the other workers at
/// their next index); a worker's panic is re-raised in the caller (a panic is a bug, not a
/// result).
pub fn par_map<T: Send, E: Send>(
    len: usize,
    threads: usize,
    f: &(dyn Fn(usize) -> Result<T, E> + Sync),
    tick: &(dyn Fn(usize) + Sync),
) -> Result<Vec<T>, E> {
    let threads = threads.clamp(1, len.max(1));
    let next = AtomicUsize::new(0);
    let finished = AtomicUsize::new(0);
    let parts = std::thread::scope(|s| {
        let workers: Vec<_> = (0..threads)
            .map(|_| {
                s.spawn(|| {
                    let mut done = Vec::new();
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        if i >= len {
                            break;
                        }
                        let r = f(i);
                        let failed = r.is_err();
                        done.push((i, r));
                        tick(finished.fetch_add(1, Ordering::Relaxed) + 1);
                        if failed {
                            next.store(len, Ordering::Relaxed);
                            break;
                        }
                    }
                    done
                })
            })
            .collect();
        workers
            .into_iter()
            .map(|w| w.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
            .collect::<Vec<_>>()
    });
    let mut slots: Vec<Option<Result<T, E>>> = (0..len).map(|_| None).collect();
    for (i, r) in parts.into_iter().flatten() {
        slots[i] = Some(r);
    }
    // Indices after a failure may not have run: the first failure comes before any of them.
    let mut out = Vec::with_capacity(len);
    for s in slots {
        match s {
            Some(Ok(v)) => out.push(v),
            Some(Err(e)) => return Err(e),
            None => break,
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn results_are_in_index_order_for_any_thread_count() {
        let f = |i: usize| Ok::<_, ()>(i * i);
        for threads in [1, 2, 7, 64] {
            let v = par_map(50, threads, &f, &|_| {}).unwrap();
            assert_eq!(v, (0..50).map(|i| i * i).collect::<Vec<_>>());
        }
        assert!(par_map(0, 4, &f, &|_| {}).unwrap().is_empty());
    }

    #[test]
    fn the_first_failure_is_returned() {
        let f = |i: usize| if i == 3 { Err(i) } else { Ok(i) };
        assert_eq!(par_map(10, 1, &f, &|_| {}), Err(3));
        assert_eq!(par_map(10, 4, &f, &|_| {}).unwrap_err(), 3);
    }
}
