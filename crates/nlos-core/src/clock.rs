//! CPU clocks for the figures a run reports about itself (the render pilot, `nlos fit`'s
//! CPU seconds, the timing studies): CPU time, not the wall clock, so that a loaded
//! machine does not inflate them (BENCHMARKS.md reports CPU seconds for that reason).

/// CPU seconds (user + system) used so far by the calling thread; `None` where the
/// platform has no per-thread clock.
pub fn thread_cpu_seconds() -> Option<f64> {
    cpu_time::ThreadTime::try_now()
        .ok()
        .map(|t| t.as_duration().as_secs_f64())
}

/// CPU seconds (user + system, every thread) used so far by this process; `None` where
/// the platform has no process clock.
pub fn process_cpu_seconds() -> Option<f64> {
    cpu_time::ProcessTime::try_now()
        .ok()
        .map(|t| t.as_duration().as_secs_f64())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_thread_clock_counts_this_threads_work_only() {
        let busy = |ms: u64| {
            let t = std::time::Instant::now();
            let mut x = 0u64;
            while t.elapsed().as_millis() < u128::from(ms) {
                x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
            }
            std::hint::black_box(x);
        };
        let (t0, p0) = (
            thread_cpu_seconds().expect("clock"),
            process_cpu_seconds().expect("clock"),
        );
        busy(50);
        let t1 = thread_cpu_seconds().expect("clock");
        assert!(t1 > t0, "{t0} -> {t1}");
        // Sleeping costs no CPU.
        std::thread::sleep(std::time::Duration::from_millis(50));
        let t2 = thread_cpu_seconds().expect("clock");
        assert!(t2 - t1 < 0.02, "{t1} -> {t2}");
        // Another thread's work shows in the process clock, not in this thread's.
        std::thread::spawn(move || busy(50)).join().expect("thread");
        let (t3, p3) = (
            thread_cpu_seconds().expect("clock"),
            process_cpu_seconds().expect("clock"),
        );
        assert!(t3 - t2 < 0.02, "{t2} -> {t3}");
        assert!(p3 - p0 >= t3 - t0, "{p0} -> {p3}");
    }
}
