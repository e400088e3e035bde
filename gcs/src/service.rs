//! The running mission as the GCS shells share it: one [`MissionControl`] behind a lock,
//! a mission clock, and a revision counter that wakes live views.
//!
//! The MQTT shell feeds drone envelopes and ticks through [`MissionService::update`] and
//! publishes what the core queues; the oversight HTTP API reads state with
//! [`MissionService::read`] and submits operator decisions with `update`. Every `update`
//! bumps the revision, so a server-sent-events stream can wait on
//! [`MissionService::subscribe`] instead of polling.

use crate::journal::Journal;
use crate::mission::{MissionControl, MissionError, MissionInput, StampedInput};
use crate::reasoner::runner::{CallRunner, ReasoningConfig};
use crate::recording::{Output, Recording};
use cairn_proto::MissionTime;
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use tokio::sync::watch;

/// The one mission clock (proto), shared with the onboard shell.
pub use cairn_proto::MissionClock;

/// The shared mission: see the module docs.
pub struct MissionService {
    mission: Mutex<Core>,
    clock: MissionClock,
    revision: watch::Sender<u64>,
    broker_connected: AtomicBool,
    log_errors: AtomicU64,
    slow_inputs: AtomicU64,
    /// Runs the core's model calls once attached (after a restart's replay).
    runner: Mutex<Option<CallRunner>>,
}

/// An input the core takes longer than this on is logged at WARN and counted.
pub const SLOW_INPUT: std::time::Duration = std::time::Duration::from_millis(1000);

/// The core with what it queued for the drones and where its inputs are written down.
struct Core {
    mc: MissionControl,
    outbox: VecDeque<Output>,
    log: InputLog,
}

/// Where [`MissionService::apply`] writes each input before the core acts on it (both
/// optional: an in-process test mission keeps neither).
#[derive(Debug, Default)]
pub struct InputLog {
    pub journal: Option<Journal>,
    pub recording: Option<Recording>,
}

/// Why writing the journal or the recording failed; the mission goes on (counted in
/// [`MissionService::log_errors`] and logged at ERROR).
fn log_error(what: &str, e: impl std::fmt::Display) {
    tracing::error!(error = %e, "{what} failed; the mission goes on without it");
}

impl std::fmt::Debug for MissionService {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MissionService")
            .field("revision", &*self.revision.borrow())
            .finish_non_exhaustive()
    }
}

impl MissionService {
    pub fn new(mission: MissionControl, clock: MissionClock) -> Arc<MissionService> {
        MissionService::with_log(mission, clock, InputLog::default())
    }

    /// A service that journals and records every input ([`MissionService::apply`]).
    pub fn with_log(
        mission: MissionControl,
        clock: MissionClock,
        log: InputLog,
    ) -> Arc<MissionService> {
        Arc::new(MissionService {
            mission: Mutex::new(Core {
                mc: mission,
                outbox: VecDeque::new(),
                log,
            }),
            clock,
            revision: watch::Sender::new(0),
            broker_connected: AtomicBool::new(false),
            log_errors: AtomicU64::new(0),
            slow_inputs: AtomicU64::new(0),
            runner: Mutex::new(None),
        })
    }

    pub fn clock(&self) -> &MissionClock {
        &self.clock
    }

    pub fn now(&self) -> MissionTime {
        self.clock.now()
    }

    /// A poisoned lock still holds a consistent core (every core method leaves it whole),
    /// so a panic elsewhere must not take the ground station down with it.
    fn lock(&self) -> MutexGuard<'_, Core> {
        self.mission.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Reads the mission; does not wake subscribers.
    pub fn read<R>(&self, f: impl FnOnce(&MissionControl) -> R) -> R {
        f(&self.lock().mc)
    }

    /// Applies one input at the clock's current time: journalled and recorded first, then
    /// applied; what the core queues waits in the outbox for [`MissionService::take_outbox`].
    /// An operator's input is fsynced before this returns. Wakes subscribers.
    pub fn apply(&self, input: MissionInput) -> (Result<String, MissionError>, MissionTime) {
        let now = self.clock.now();
        let out = self.apply_at(input, now);
        (out, now)
    }

    /// [`MissionService::apply`] at a given mission time (a journal's catch-up, tests).
    pub fn apply_at(&self, input: MissionInput, now: MissionTime) -> Result<String, MissionError> {
        let mut core = self.lock();
        let core = &mut *core;
        let stamped = StampedInput { at: now, input };
        if let Some(j) = &mut core.log.journal {
            let r = j.append(&stamped).and_then(|()| {
                if stamped.input.is_operator() {
                    j.sync()
                } else {
                    Ok(())
                }
            });
            if let Err(e) = r {
                self.log_errors.fetch_add(1, Ordering::Relaxed);
                log_error("journal write", e);
            }
        }
        let started = std::time::Instant::now();
        let (result, fx) = core.mc.apply_collect(&stamped.input, now);
        let took = started.elapsed();
        if took > SLOW_INPUT {
            // The core holds its lock this long: ticks, the console and the drones wait.
            self.slow_inputs.fetch_add(1, Ordering::Relaxed);
            tracing::warn!(
                input = stamped.input.kind(),
                at = %now,
                took_ms = took.as_millis() as u64,
                "the mission core took too long on one input"
            );
        }
        if let Some(rec) = &mut core.log.recording {
            let r = rec.input(&stamped).and_then(|()| rec.effects(now, &fx));
            if let Err(e) = r {
                self.log_errors.fetch_add(1, Ordering::Relaxed);
                log_error("recording write", e);
                core.log.recording = None;
            }
        }
        core.outbox.extend(fx.outputs);
        self.dispatch_model_calls(core);
        self.revision.send_modify(|r| *r += 1);
        result
    }

    /// Hands the core's new model calls to the runner, if one is attached.
    fn dispatch_model_calls(&self, core: &mut Core) {
        let runner = self.runner.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(r) = runner.as_ref() {
            for call in core.mc.take_model_calls() {
                tracing::debug!(clue = %call.clue, seq = call.seq, stage = %call.stage, "model call");
                r.dispatch(call);
            }
        }
    }

    /// Starts running the core's model calls with its reasoner (off the core's lock, each
    /// under `cfg`'s deadline; answers come back as [`MissionInput::ModelAnswer`]), the
    /// ones a replay left unanswered first. Nothing to do for the deterministic reasoner.
    pub fn attach_reasoner(self: &Arc<Self>, cfg: &ReasoningConfig) -> std::io::Result<()> {
        let backend = self.read(|mc| mc.reasoner().clone());
        if !backend.is_model() {
            return Ok(());
        }
        let weak = Arc::downgrade(self);
        let sink: crate::reasoner::runner::AnswerSink = Arc::new(move |a| {
            if let Some(service) = weak.upgrade() {
                let (r, _) = service.apply(MissionInput::ModelAnswer(a));
                if let Err(e) = r {
                    tracing::warn!(error = %e, "a model answer was refused");
                }
            }
        });
        let runner = CallRunner::spawn(backend, cfg, sink)?;
        *self.runner.lock().unwrap_or_else(|e| e.into_inner()) = Some(runner);
        let mut core = self.lock();
        self.dispatch_model_calls(&mut core);
        Ok(())
    }

    /// What the model-call runner did (`None` without one).
    pub fn runner_stats(&self) -> Option<crate::reasoner::runner::RunnerStats> {
        self.runner
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .as_ref()
            .map(CallRunner::stats)
    }

    /// What the core queued, to publish now. The inputs behind it are fsynced to the
    /// journal first (write-ahead: nothing goes out that a restart would not redo).
    pub fn take_outbox(&self) -> Vec<Output> {
        let mut core = self.lock();
        if core.outbox.is_empty() {
            return Vec::new();
        }
        self.sync_logs(&mut core);
        core.outbox.drain(..).collect()
    }

    /// Syncs the journal and flushes the recording now (the shell does it every second, so
    /// a crash loses at most a second of inputs that led to no action).
    pub fn sync(&self) {
        let mut core = self.lock();
        self.sync_logs(&mut core);
    }

    /// Drops what the core queued (a restart's catch-up: it went out before the crash).
    pub fn discard_outbox(&self) -> usize {
        let mut core = self.lock();
        let n = core.outbox.len();
        core.outbox.clear();
        n
    }

    fn sync_logs(&self, core: &mut Core) {
        if let Some(j) = &mut core.log.journal
            && let Err(e) = j.sync()
        {
            self.log_errors.fetch_add(1, Ordering::Relaxed);
            log_error("journal sync", e);
        }
        if let Some(rec) = &mut core.log.recording
            && let Err(e) = rec.flush()
        {
            self.log_errors.fetch_add(1, Ordering::Relaxed);
            log_error("recording flush", e);
        }
    }

    /// Syncs the journal and finishes the recording (a clean stop). Returns the recording's
    /// path.
    pub fn close_logs(&self) -> Option<std::path::PathBuf> {
        let mut core = self.lock();
        self.sync_logs(&mut core);
        let rec = core.log.recording.take()?;
        match rec.finish() {
            Ok(p) => Some(p),
            Err(e) => {
                log_error("recording finish", e);
                None
            }
        }
    }

    /// From now on, inputs are journaled here (after a restart's catch-up).
    pub fn attach_journal(&self, journal: Option<Journal>) {
        self.lock().log.journal = journal;
    }

    /// Journal and recording writes that failed.
    pub fn log_errors(&self) -> u64 {
        self.log_errors.load(Ordering::Relaxed)
    }

    /// Inputs the core took longer than [`SLOW_INPUT`] on.
    pub fn slow_inputs(&self) -> u64 {
        self.slow_inputs.load(Ordering::Relaxed)
    }

    /// Inputs in the journal (0 without one).
    pub fn journal_records(&self) -> u64 {
        self.lock().log.journal.as_ref().map_or(0, |j| j.records())
    }

    /// Whether the MQTT shell is connected to the broker (set by the shell).
    pub fn broker_connected(&self) -> bool {
        self.broker_connected.load(Ordering::Relaxed)
    }

    pub fn set_broker_connected(&self, up: bool) {
        self.broker_connected.store(up, Ordering::Relaxed);
    }

    /// The revision counter; it changes after every [`MissionService::update`].
    pub fn subscribe(&self) -> watch::Receiver<u64> {
        self.revision.subscribe()
    }

    pub fn revision(&self) -> u64 {
        *self.revision.borrow()
    }
}
