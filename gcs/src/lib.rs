//! `cairn-gcs`: the ground control station's reasoning (paper Sec. 2-4).
//!
//! | module | paper | holds |
//! |---|---|---|
//! | [`context`] | Sec. 2.1 | the mission as the GCS knows it: briefing, map facts, zones, waivers |
//! | [`belief`] | Sec. 2, Eq. 1-3 | the Bayesian strategy model and the runtime [`belief::Belief`] |
//! | [`pipeline`] | Sec. 3, stages 2-7 | the typed clue pipeline: retrieval, prompts, repair, regeneration, fallback |
//! | [`reasoner`] | Sec. 3 | backends behind one trait: deterministic, OpenAI-compatible HTTP |
//! | [`advocates`] | Sec. 4.1.3, stage 6 | safety (MIL-STD-882E), ethics, regulatory (Part 107) |
//! | [`guardrails`] | Sec. 4.1, stage 7 | belief entropy (Table 2), cost-benefit, the [`guardrails::Decision`] |
//! | [`eval`] | Sec. 3-4 | `cairn-gcs eval`: a reasoner scored on `knowledge_base/eval/` |
//! | [`scenario`] | Sec. 4.1 | clue reports for the knowledge base's scenarios (tests, examples, replays) |
//! | [`service`] | — | the running mission shared by the MQTT shell and the oversight HTTP API |
//! | [`serve`] | — | `cairn-gcs serve`: a live mission against a real broker, resumable |
//! | [`journal`] | — | the write-ahead log of every input to the mission core (restart) |
//! | [`recording`] | — | the MCAP recording of inputs, messages, decisions and beliefs |
//! | [`replay`] | — | `cairn-gcs replay`: a recording's inputs into a fresh core, compared |
//! | [`oversight`] | Sec. 4.1 (human on the loop) | the HTTP API, sign-in, audit log and operator console |
//! | [`setup`] | Sec. 2.1 | a mission from a scenario file's briefing and map |
//! | [`shell`] | — | the MQTT shell (rumqttc) around the service |
//! | [`broker`] | — | the embedded MQTT broker (rumqttd) |
//! | [`config`] | — | the `cairn-gcs --config` file, one section per part |
//! | [`provision`] | — | `cairn-gcs provision`: mission CA, per-node certificates, broker ACL |
//!
//! Every core here is a value without IO: the belief takes updates with their time, the
//! pipeline takes a mission, a clue and a belief and returns an assessment. Only model
//! backends do IO. Later issues add the Global Planner and the server shell beside these.

pub mod advocates;
pub mod belief;
pub mod broker;
pub mod config;
pub mod context;
pub mod eval;
pub mod guardrails;
pub mod journal;
pub mod mission;
pub mod oversight;
pub mod pipeline;
pub mod planner;
pub mod provision;
pub mod reasoner;
pub mod recording;
pub mod replay;
pub mod scenario;
pub mod serve;
pub mod service;
pub mod setup;
pub mod shell;
