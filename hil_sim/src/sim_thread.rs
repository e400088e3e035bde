//! A background thread of the simulator (camera feed, rendered frames) that runs until told
//! to stop, and is stopped and joined when its handle is dropped.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;

/// The stop flag and the join handle of one simulator thread.
#[derive(Debug)]
pub(crate) struct SimThread {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl SimThread {
    /// Starts `body` on a thread named `name`; `body` polls the flag it is given and returns
    /// once it is set.
    pub(crate) fn spawn(
        name: &str,
        body: impl FnOnce(Arc<AtomicBool>) + Send + 'static,
    ) -> Result<SimThread, crate::SimError> {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::Builder::new()
            .name(name.into())
            .spawn(move || body(flag))
            .map_err(|e| crate::SimError::Thread(e.to_string()))?;
        Ok(SimThread {
            stop,
            thread: Some(thread),
        })
    }

    /// Waits for the thread to end by itself (e.g. after a failed start-up).
    pub(crate) fn join(mut self) {
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }

    /// Sets the flag and waits for the thread.
    pub(crate) fn stop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for SimThread {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Whether a thread's stop flag is set.
pub(crate) fn stopping(flag: &AtomicBool) -> bool {
    flag.load(Ordering::Relaxed)
}
