//! The shell that runs a live mission's model calls: off the mission core's lock, a bounded
//! number at a time, each under a deadline. A call that is not answered in time is answered
//! with [`ReasonerError::Timeout`] (the stage falls back to the deterministic reasoner) and
//! whatever the backend says later is dropped, so a stalled backend never stalls a clue for
//! longer than the deadline and never stalls the mission at all.

use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use super::{ConfigError, Reasoner, ReasonerError};
use crate::pipeline::job::{ModelAnswer, ModelCall};

/// How a live mission calls its model (TOML section `[reasoning]` of `gcs.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReasoningConfig {
    /// Seconds a model may take on one call (one stage's attempt) before the stage falls
    /// back to the deterministic reasoner, wall time, in [0.01, 3600].
    pub stage_deadline_s: f64,
    /// Calls run at once (the advocates' three personas ask together), in [1, 64] (one
    /// thread each).
    pub max_concurrent_calls: usize,
}

impl Default for ReasoningConfig {
    fn default() -> Self {
        ReasoningConfig {
            stage_deadline_s: 30.0,
            max_concurrent_calls: 3,
        }
    }
}

impl ReasoningConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        // Issue 18: any finite positive value passed, and `deadline()` panicked on 1e300.
        cairn_proto::time::check_range(self.stage_deadline_s, 0.01, 3600.0, "s").map_err(|r| {
            ConfigError::new("reasoning", "reasoning.stage_deadline_s", r.to_string())
        })?;
        if !(1..=64).contains(&self.max_concurrent_calls) {
            return Err(ConfigError::new(
                "reasoning",
                "reasoning.max_concurrent_calls",
                format!("{} is outside [1, 64]", self.max_concurrent_calls),
            ));
        }
        Ok(())
    }

    /// [`Self::stage_deadline_s`] as a `Duration`; never panics, validated or not (an
    /// out-of-range value saturates).
    pub fn deadline(&self) -> Duration {
        cairn_proto::time::secs(self.stage_deadline_s)
    }
}

/// Where answers go (the mission service's input).
pub type AnswerSink = Arc<dyn Fn(ModelAnswer) + Send + Sync>;

struct Work {
    call: ModelCall,
    asked: Instant,
    reply: Sender<ModelAnswer>,
}

/// Counts of what the runner did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RunnerStats {
    pub calls: u64,
    pub answered: u64,
    pub timed_out: u64,
    /// Answers that came after their deadline (dropped).
    pub late: u64,
}

/// Runs model calls: see the module docs.
pub struct CallRunner {
    queue: Sender<Work>,
    deadline: Duration,
    sink: AnswerSink,
    stats: Arc<Mutex<RunnerStats>>,
}

impl std::fmt::Debug for CallRunner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CallRunner")
            .field("deadline", &self.deadline)
            .field("stats", &self.stats())
            .finish_non_exhaustive()
    }
}

impl CallRunner {
    /// Starts `cfg.max_concurrent_calls` worker threads for `backend`; answers go to `sink`.
    pub fn spawn(
        backend: Arc<dyn Reasoner>,
        cfg: &ReasoningConfig,
        sink: AnswerSink,
    ) -> std::io::Result<CallRunner> {
        let (queue, work) = mpsc::channel::<Work>();
        let work = Arc::new(Mutex::new(work));
        let deadline = cfg.deadline();
        let stats = Arc::new(Mutex::new(RunnerStats::default()));
        let workers = cfg
            .max_concurrent_calls
            .min(backend.concurrency().unwrap_or(usize::MAX))
            .max(1);
        for n in 0..workers {
            let (backend, work, stats) = (backend.clone(), work.clone(), stats.clone());
            std::thread::Builder::new()
                .name(format!("model-call-{n}"))
                .spawn(move || worker(&*backend, &work, deadline, &stats))?;
        }
        Ok(CallRunner {
            queue,
            deadline,
            sink,
            stats,
        })
    }

    /// Queues a call; its answer (or its timeout) goes to the sink from another thread.
    pub fn dispatch(&self, call: ModelCall) {
        let (reply, answer) = mpsc::channel();
        let asked = Instant::now();
        let (clue, seq, stage) = (call.clue.clone(), call.seq, call.stage);
        bump(&self.stats, |s| s.calls += 1);
        if self.queue.send(Work { call, asked, reply }).is_err() {
            // Every worker is gone: the call cannot be made.
            (self.sink)(ModelAnswer {
                clue,
                seq,
                result: Err(ReasonerError::Transport(
                    "no model worker is running".into(),
                )),
                elapsed_ms: 0,
            });
            return;
        }
        let (deadline, sink, stats) = (self.deadline, self.sink.clone(), self.stats.clone());
        let watcher = move || {
            let a = match answer.recv_timeout(deadline) {
                Ok(a) => {
                    bump(&stats, |s| s.answered += 1);
                    a
                }
                Err(RecvTimeoutError::Timeout) | Err(RecvTimeoutError::Disconnected) => {
                    bump(&stats, |s| s.timed_out += 1);
                    let ms = deadline.as_millis() as u64;
                    tracing::warn!(%clue, seq, %stage, deadline_ms = ms, "the model did not answer in time: the stage falls back to the deterministic reasoner");
                    ModelAnswer {
                        clue,
                        seq,
                        result: Err(ReasonerError::Timeout(ms)),
                        elapsed_ms: ms,
                    }
                }
            };
            sink(a);
        };
        if let Err(e) = std::thread::Builder::new()
            .name("model-deadline".into())
            .spawn(watcher)
        {
            tracing::error!(error = %e, "could not start a deadline thread; the call's answer will be lost");
        }
    }

    pub fn stats(&self) -> RunnerStats {
        *self.stats.lock().unwrap_or_else(|e| e.into_inner())
    }
}

fn bump(stats: &Mutex<RunnerStats>, f: impl FnOnce(&mut RunnerStats)) {
    f(&mut stats.lock().unwrap_or_else(|e| e.into_inner()));
}

fn worker(
    backend: &dyn Reasoner,
    work: &Mutex<Receiver<Work>>,
    deadline: Duration,
    stats: &Mutex<RunnerStats>,
) {
    loop {
        let next = work.lock().unwrap_or_else(|e| e.into_inner()).recv();
        let Ok(w) = next else {
            return; // the runner was dropped
        };
        if w.asked.elapsed() >= deadline {
            continue; // already answered by its deadline while it queued
        }
        let result = backend.complete(&w.call.request());
        let elapsed = w.asked.elapsed();
        let answer = ModelAnswer {
            clue: w.call.clue.clone(),
            seq: w.call.seq,
            result,
            elapsed_ms: elapsed.as_millis() as u64,
        };
        if w.reply.send(answer).is_err() || elapsed > deadline {
            bump(stats, |s| s.late += 1);
            tracing::info!(clue = %w.call.clue, seq = w.call.seq, took_ms = elapsed.as_millis() as u64, "a model answer came after its deadline and was dropped");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reasoner::StageScope;
    use cairn_kb::Stage;
    use cairn_proto::ClueId;

    /// Answers `text` after `delay`.
    struct Slow {
        delay: Duration,
        text: &'static str,
    }

    impl Reasoner for Slow {
        fn name(&self) -> String {
            "slow".into()
        }
        fn complete(
            &self,
            _req: &crate::reasoner::StageRequest<'_>,
        ) -> Result<String, ReasonerError> {
            std::thread::sleep(self.delay);
            Ok(self.text.into())
        }
    }

    fn call(seq: u32) -> ModelCall {
        ModelCall {
            clue: ClueId::new("c-1").unwrap(),
            seq,
            stage: Stage::Relevance,
            prompt: "p".into(),
            schema: serde_json::Value::Null,
            scope: StageScope::default(),
            image_jpeg: None,
        }
    }

    fn runner(delay: Duration, deadline_s: f64) -> (CallRunner, Receiver<ModelAnswer>) {
        let (tx, rx) = mpsc::channel();
        let tx = Mutex::new(tx);
        let sink: AnswerSink = Arc::new(move |a| {
            let _ = tx.lock().unwrap().send(a);
        });
        let cfg = ReasoningConfig {
            stage_deadline_s: deadline_s,
            max_concurrent_calls: 1,
        };
        let r = CallRunner::spawn(Arc::new(Slow { delay, text: "{}" }), &cfg, sink).unwrap();
        (r, rx)
    }

    #[test]
    fn an_answer_in_time_is_passed_on() {
        let (r, rx) = runner(Duration::ZERO, 30.0);
        r.dispatch(call(0));
        let a = rx.recv_timeout(Duration::from_secs(30)).unwrap();
        assert_eq!((a.seq, a.result), (0, Ok("{}".to_owned())));
        assert_eq!(r.stats().answered, 1);
    }

    #[test]
    fn a_stalled_backend_is_answered_by_the_deadline_and_its_late_answer_dropped() {
        // One worker, stalled for 3 s; the deadline is 0.2 s. Both calls get a timeout (the
        // second one while it still queues behind the first) and nothing else.
        let (r, rx) = runner(Duration::from_secs(3), 0.2);
        r.dispatch(call(0));
        r.dispatch(call(1));
        let mut got: Vec<ModelAnswer> = (0..2)
            .map(|_| rx.recv_timeout(Duration::from_secs(30)).unwrap())
            .collect();
        got.sort_by_key(|a| a.seq);
        for (a, seq) in got.iter().zip([0, 1]) {
            assert_eq!(a.seq, seq);
            assert_eq!(a.result, Err(ReasonerError::Timeout(200)));
            assert_eq!(a.elapsed_ms, 200);
        }
        // The stalled answer comes after its deadline and goes nowhere.
        assert!(rx.recv_timeout(Duration::from_secs(5)).is_err());
        assert_eq!(r.stats().timed_out, 2);
        assert_eq!(r.stats().late, 1, "the queued call was never made");
    }

    #[test]
    fn bad_settings_are_named() {
        let bad = ReasoningConfig {
            stage_deadline_s: 0.0,
            ..ReasoningConfig::default()
        };
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("stage_deadline_s")
        );
        let bad = ReasoningConfig {
            max_concurrent_calls: 0,
            ..ReasoningConfig::default()
        };
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("max_concurrent_calls")
        );
    }

    /// Issue 18: `stage_deadline_s = 1e300` passed `validate()` and `deadline()` panicked in
    /// `Duration::from_secs_f64`.
    #[test]
    fn an_out_of_range_deadline_is_refused_and_never_panics() {
        for v in [1e300, 1e-300, 3601.0, f64::NAN, f64::INFINITY, -1.0] {
            let cfg = ReasoningConfig {
                stage_deadline_s: v,
                ..ReasoningConfig::default()
            };
            let e = cfg.validate().unwrap_err().to_string();
            assert!(
                e.contains("`reasoning.stage_deadline_s`") && e.contains("[0.01, 3600] s"),
                "{v}: {e}"
            );
            let _ = cfg.deadline();
        }
        let huge = ReasoningConfig {
            stage_deadline_s: 1e300,
            ..ReasoningConfig::default()
        };
        assert_eq!(huge.deadline(), Duration::MAX);
        let many = ReasoningConfig {
            max_concurrent_calls: 1_000_000,
            ..ReasoningConfig::default()
        };
        assert!(many.validate().unwrap_err().to_string().contains("[1, 64]"));
    }
}
