//! Knobs and clocks of the timing and accuracy studies (the nlos-render benches and
//! examples): environment variables with defaults, and the process's CPU time.

/// The environment variable `key` parsed as a `T`, or `default` when it is unset or does
/// not parse.
pub fn env_or<T: std::str::FromStr>(key: &str, default: T) -> T {
    std::env::var(key)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// CPU seconds used by this process so far (user + system, all threads;
/// `nlos_core::clock`); 0 where the platform has no process clock.
pub fn cpu_seconds() -> f64 {
    nlos_core::clock::process_cpu_seconds().unwrap_or(0.0)
}

#[cfg(test)]
mod tests {
    #[test]
    fn unset_or_unparsable_knobs_take_the_default() {
        assert_eq!(super::env_or("NLOS_TESTKIT_SURELY_UNSET", 7usize), 7);
        assert!(super::cpu_seconds() >= 0.0);
    }
}
