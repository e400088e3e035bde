//! `cairn-kb`: CAIRN's domain knowledge as data (DESIGN.md principle 5), with its typed
//! loader, validator and retriever.
//!
//! The data lives in files under `knowledge_base/`:
//!
//! | folder | contents | type |
//! |---|---|---|
//! | `profiles/*.toml` | lost-person profiles, ISRID rings and find locations | [`Profile`] |
//! | `guidance/*.toml` | SAR guidance entries with tag paths, stages and citations | [`GuidanceEntry`] |
//! | `clues/*.toml` | the clue library | [`ClueTemplate`] |
//! | `scenarios/*.toml` | the paper's scenarios and their clue sets | [`Scenario`] |
//! | `scenarios/maps/*.geojson` | search maps (the one map reader, [`map`]) | [`MapData`] |
//! | `scenarios/missions/*.toml` | mission files and scenarios with hidden truth (the one reader, [`scenario_file`]) | [`MissionFile`], [`ScenarioFile`] |
//! | `prompts/<stage>.txt` | prompt templates per pipeline stage | [`Prompts`] |
//! | `taxonomy/*.toml` | item categories, colour families, location words | [`Taxonomy`] |
//! | `network/` | the Bayesian network (owned by [`network`]) | |
//!
//! Every load error names the file, the entry and the field ([`KbError`]).
//!
//! # Retrieval
//!
//! [`Retriever`] ranks guidance entries by BM25 and by cosine similarity of all-MiniLM-L6-v2
//! sentence vectors (int8 ONNX, run by ONNX Runtime through `ort`), fused by reciprocal rank
//! fusion, among the entries that serve the stage and match the tag prefixes. The model folder
//! is `$CAIRN_MODELS/minilm` and the runtime `$ORT_DYLIB_PATH` (both set by
//! `.ci/setup.d/kb.sh`), which the binaries read and pass in
//! ([`RetrieverConfig::with_paths_from`]; the library reads no environment); without them it
//! warns and ranks by BM25 alone ([`RetrievalMode`]).
//! [`Retriever::prepare`] embeds a query once for several stages.
//!
//! # Prompts
//!
//! `prompts/<stage>.txt` per [`Stage`] plus `prompts/repair.txt`; placeholders are
//! `{{name}}` (list them with [`Template::placeholders`]). Stage prompts use
//! `mission_context`, `profile`, `subject_description`, `clue_label`, `clue_location`,
//! `clue_position`, `clue_description`, `clue_attributes`, `c_cv`, `belief`, `relevance`,
//! `relevance_rationale`, `tactics`, `plan`, `advocates`, `cost_benefit`, `guidance` and
//! `output_schema`; `repair` uses `validation_error`, `previous_answer`, `output_schema`.
//! Pass text from the world (clue descriptions, sign text, model answers) with
//! [`PromptVars::untrusted`] so it is quoted as data.
//!
//! # API used by the GCS (kept stable)
//!
//! ```no_run
//! use cairn_kb::{KnowledgeBase, PromptVars, Retriever, RetrieverConfig, Stage};
//! # fn main() -> Result<(), cairn_kb::KbError> {
//! let kb = KnowledgeBase::embedded()?;              // or KnowledgeBase::load("knowledge_base")?
//! let girl = kb.profile("child_4_6").expect("profile");
//! let config = RetrieverConfig::default().with_paths_from(|k| std::env::var_os(k));
//! let retriever = Retriever::new(&kb, config); // without the model: BM25 only, warns
//! for hit in retriever.search("red hat floating in the lake", Stage::Tactics, &["tactics/water"], 5) {
//!     let entry = kb.entry(&hit.entry_id).expect("hit names an entry");
//!     println!("{} ({:.3}): {} [{}]", entry.id, hit.score, entry.text, entry.source);
//! }
//! let prompt = kb.prompts().render(
//!     Stage::Relevance,
//!     &PromptVars::new().trusted("profile", &girl.name).untrusted("clue_description", "a red hat"),
//! );
//! # Ok(()) }
//! ```

pub mod clue;
mod data_dirs;
mod embedded;
pub mod error;
pub mod guidance;
pub mod kb;
pub mod map;
pub mod network;
pub mod osm;
pub mod profile;
pub mod prompts;
pub mod retrieval;
pub mod scenario_file;
mod source;
pub mod stage;
pub mod taxonomy;

pub use clue::{
    ClueKind, ClueTemplate, Colour, Condition, ExpectedAction, LocationType, Material, Scenario,
    ScenarioClue, Size,
};
pub use error::KbError;
pub use guidance::GuidanceEntry;
pub use kb::KnowledgeBase;
pub use map::{Cover, ElevationGrid, MapData, MapError, MapFeature, StructureCategory};
pub use profile::{
    AgeClass, Attraction, CitedFact, DistanceRing, EcoRegion, ElevationTendency, Experience,
    FindFeature, FindLocations, FindShare, MentalState, Mobility, Profile, Terrain,
};
pub use prompts::{PromptVars, Prompts, Template};
pub use retrieval::embed::{EmbedError, Embedder};
pub use retrieval::{
    Hit, MODELS_ENV, ORT_DYLIB_ENV, Query, RetrievalMode, Retriever, RetrieverConfig,
};
pub use scenario_file::{
    BriefingSpec, ClueTruth, GroundTruth, MissionFile, ScenarioError, ScenarioFile, TrajectoryPoint,
};
pub use stage::Stage;
pub use taxonomy::{EvidenceKind, ItemCategory, SemanticMatch, Taxonomy};
