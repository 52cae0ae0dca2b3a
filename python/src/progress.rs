//! The libraries' `Fn(done, total)` progress callback, forwarded to a Python callable.
//!
//! The libraries call it from their worker threads while the calling thread has released
//! the GIL; each forwarded call takes the GIL for the duration of the Python call. Calls
//! are thinned to one per 50 ms (the first and the last always pass) and `done` never
//! goes backwards, so a tqdm bar can take the values as they come. An exception raised
//! by the callable stops further calls and is raised once the work is done (the
//! libraries cannot be interrupted half-way).

use pyo3::prelude::*;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

const EVERY: Duration = Duration::from_millis(50);

pub struct Progress {
    callback: Option<Py<PyAny>>,
    last: Mutex<Option<Instant>>,
    max_done: AtomicU64,
    error: Mutex<Option<PyErr>>,
}

impl Progress {
    pub fn new(callback: Option<Py<PyAny>>) -> Self {
        Self {
            callback,
            last: Mutex::new(None),
            max_done: AtomicU64::new(0),
            error: Mutex::new(None),
        }
    }

    /// The callback to hand to a library.
    pub fn report(&self, done: u64, total: u64) {
        let Some(cb) = &self.callback else {
            return;
        };
        let done = self.max_done.fetch_max(done, Ordering::Relaxed).max(done);
        {
            let Ok(mut last) = self.last.lock() else {
                return;
            };
            let due = last.is_none_or(|t| t.elapsed() >= EVERY);
            if !(due || done >= total) {
                return;
            }
            *last = Some(Instant::now());
        }
        if self.error.lock().map(|e| e.is_some()).unwrap_or(true) {
            return;
        }
        Python::attach(|py| {
            if let Err(e) = cb.call1(py, (done, total)) {
                if let Ok(mut slot) = self.error.lock() {
                    slot.get_or_insert(e);
                }
            }
        });
    }

    /// The callback's exception, if it raised one.
    pub fn finish(self) -> PyResult<()> {
        match self.error.into_inner() {
            Ok(Some(e)) => Err(e),
            _ => Ok(()),
        }
    }
}
