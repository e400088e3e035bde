//! Hybrid retrieval of guidance entries (the paper's RAG step, Sec. 3): BM25 and dense
//! MiniLM embeddings, each ranking the entries that serve the stage and match the tag
//! prefixes, fused by reciprocal rank fusion (Cormack, Clarke & Büttcher, SIGIR 2009):
//! `score = Σ 1 / (rrf_k + rank)`. Without the model files it ranks by BM25 alone and warns.

pub mod bm25;
pub mod embed;

use std::ffi::OsString;
use std::path::PathBuf;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::error::KbError;
use crate::guidance::GuidanceEntry;
use crate::kb::KnowledgeBase;
use crate::stage::Stage;
use bm25::Bm25Index;
use embed::{Embedder, cosine};

/// Environment variable naming the models root (`<root>/minilm`), read by the binaries.
pub const MODELS_ENV: &str = "CAIRN_MODELS";
/// Environment variable naming the ONNX Runtime shared library, read by the binaries.
pub const ORT_DYLIB_ENV: &str = "ORT_DYLIB_PATH";

/// Retriever settings (TOML section `[retriever]` of whoever embeds it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RetrieverConfig {
    /// Use dense embeddings when the model loads (false: BM25 only, no warning).
    pub dense: bool,
    /// Folder with `model.onnx` and `tokenizer.json`. The binaries default it to
    /// `$CAIRN_MODELS/minilm` ([`RetrieverConfig::with_paths_from`]).
    pub model_dir: Option<PathBuf>,
    /// ONNX Runtime shared library. The binaries default it to `$ORT_DYLIB_PATH`.
    pub ort_dylib_path: Option<PathBuf>,
    /// ONNX Runtime intra-op threads, >= 1.
    pub threads: usize,
    /// Longest input in tokens (the model was trained on 256), 8..=512.
    pub max_tokens: usize,
    /// RRF constant, > 0 (60 in the RRF paper).
    pub rrf_k: f64,
    /// BM25 term-frequency saturation, >= 0.
    pub bm25_k1: f64,
    /// BM25 length normalisation, in [0, 1].
    pub bm25_b: f64,
    /// How many of each ranker's top entries enter the fusion, >= 1.
    pub candidates: usize,
}

impl Default for RetrieverConfig {
    fn default() -> Self {
        RetrieverConfig {
            dense: true,
            model_dir: None,
            ort_dylib_path: None,
            threads: 1,
            max_tokens: 256,
            rrf_k: 60.0,
            bm25_k1: 1.2,
            bm25_b: 0.75,
            candidates: 20,
        }
    }
}

impl RetrieverConfig {
    /// BM25 only.
    pub fn bm25_only() -> Self {
        RetrieverConfig {
            dense: false,
            ..Self::default()
        }
    }

    /// Checks every field's range; the error names the field.
    pub fn validate(&self) -> Result<(), KbError> {
        let bad = |field: &str, msg: String| {
            KbError::invalid("retriever config", "retriever", field, msg)
        };
        if self.threads == 0 {
            return Err(bad("threads", "must be >= 1".into()));
        }
        if !(8..=512).contains(&self.max_tokens) {
            return Err(bad(
                "max_tokens",
                format!("{} is outside 8..=512", self.max_tokens),
            ));
        }
        if !(self.rrf_k > 0.0 && self.rrf_k.is_finite()) {
            return Err(bad("rrf_k", format!("{} must be > 0", self.rrf_k)));
        }
        if !(self.bm25_k1 >= 0.0 && self.bm25_k1.is_finite()) {
            return Err(bad("bm25_k1", format!("{} must be >= 0", self.bm25_k1)));
        }
        if !(0.0..=1.0).contains(&self.bm25_b) {
            return Err(bad("bm25_b", format!("{} is outside [0, 1]", self.bm25_b)));
        }
        if self.candidates == 0 {
            return Err(bad("candidates", "must be >= 1".into()));
        }
        Ok(())
    }

    /// Fills the paths left unset from variables looked up with `var`: `model_dir` from
    /// [`MODELS_ENV`] (`<root>/minilm`), `ort_dylib_path` from [`ORT_DYLIB_ENV`]. The library
    /// reads no environment itself; a binary passes `|k| std::env::var_os(k)`.
    pub fn with_paths_from(mut self, var: impl Fn(&str) -> Option<OsString>) -> Self {
        if self.model_dir.is_none() {
            self.model_dir = var(MODELS_ENV).map(|m| PathBuf::from(m).join("minilm"));
        }
        if self.ort_dylib_path.is_none() {
            self.ort_dylib_path = var(ORT_DYLIB_ENV).map(PathBuf::from);
        }
        self
    }
}

/// How the retriever ranks.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RetrievalMode {
    /// BM25 and dense embeddings, fused.
    Hybrid,
    /// BM25 alone, and why.
    Bm25Only { reason: String },
}

/// One retrieved entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Hit {
    /// Id of the [`GuidanceEntry`] (look it up with [`KnowledgeBase::entry`]).
    pub entry_id: String,
    /// Fused score (RRF; in BM25-only mode the RRF of the BM25 rank alone). Higher is better.
    pub score: f64,
    /// 1-based rank among the eligible entries by BM25; `None` if it shares no query term.
    pub bm25_rank: Option<usize>,
    /// 1-based rank by cosine similarity; `None` in BM25-only mode or beyond `candidates`.
    pub dense_rank: Option<usize>,
}

/// The embedding model and one vector per entry (in entry order).
type DenseIndex = (Arc<Embedder>, Vec<Arc<Vec<f32>>>);

/// A query scored against every entry, reusable across stages and tag filters.
#[derive(Debug, Clone, PartialEq)]
pub struct Query {
    /// BM25 score per entry.
    bm25: Vec<f64>,
    /// Cosine similarity per entry, in hybrid mode.
    dense: Option<Vec<f64>>,
}

/// Hybrid retriever over a knowledge base's guidance entries. Owns copies of what it needs,
/// so it outlives the [`KnowledgeBase`] borrow.
pub struct Retriever {
    config: RetrieverConfig,
    entries: Vec<GuidanceEntry>,
    bm25: Bm25Index,
    dense: Option<DenseIndex>,
    mode: RetrievalMode,
}

impl std::fmt::Debug for Retriever {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Retriever")
            .field("entries", &self.entries.len())
            .field("mode", &self.mode)
            .finish_non_exhaustive()
    }
}

impl Retriever {
    /// Indexes every guidance entry. Loads the embedding model if `config.dense` and the files
    /// are there; otherwise (or if it fails) warns and falls back to BM25 alone. An invalid
    /// `config` also falls back to the defaults with a warning; call
    /// [`RetrieverConfig::validate`] first to fail instead.
    pub fn new(kb: &KnowledgeBase, config: RetrieverConfig) -> Retriever {
        let config = match config.validate() {
            Ok(()) => config,
            Err(e) => {
                tracing::warn!(error = %e, "invalid retriever config; using defaults");
                RetrieverConfig {
                    dense: config.dense,
                    ..RetrieverConfig::default()
                }
            }
        };
        let entries: Vec<GuidanceEntry> = kb.guidance().to_vec();
        let docs: Vec<String> = entries.iter().map(GuidanceEntry::index_text).collect();
        let bm25 = Bm25Index::new(&docs, config.bm25_k1, config.bm25_b);
        let (dense, mode) = if config.dense {
            match Self::load_dense(&config, &docs) {
                Ok(d) => (Some(d), RetrievalMode::Hybrid),
                Err(reason) => {
                    tracing::warn!(%reason, "dense retrieval unavailable; falling back to BM25 alone");
                    (None, RetrievalMode::Bm25Only { reason })
                }
            }
        } else {
            (
                None,
                RetrievalMode::Bm25Only {
                    reason: "dense retrieval disabled in config".into(),
                },
            )
        };
        Retriever {
            config,
            entries,
            bm25,
            dense,
            mode,
        }
    }

    fn load_dense(config: &RetrieverConfig, docs: &[String]) -> Result<DenseIndex, String> {
        let dir = config
            .model_dir
            .clone()
            .ok_or("no model folder: set CAIRN_MODELS or `model_dir` (see .ci/setup.d/kb.sh)")?;
        let dylib = config
            .ort_dylib_path
            .clone()
            .ok_or_else(|| embed::EmbedError::NoRuntime.to_string())?;
        let embedder = Embedder::shared(&dir, &dylib, config.max_tokens, config.threads)
            .map_err(|e| e.to_string())?;
        let vectors = docs
            .iter()
            .map(|d| embedder.embed_cached(d))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| e.to_string())?;
        Ok((embedder, vectors))
    }

    /// Whether dense embeddings are in use.
    pub fn mode(&self) -> &RetrievalMode {
        &self.mode
    }

    /// The embedding model, when loaded.
    pub fn embedder(&self) -> Option<&Embedder> {
        self.dense.as_ref().map(|(e, _)| e.as_ref())
    }

    /// The `k` best entries for `query` among those that serve `stage` and carry a tag under
    /// one of `tag_prefixes` (all tags when empty), best first. Ties break by entry id, so
    /// results are deterministic. To search several stages with one query, [`Retriever::prepare`]
    /// it once and call [`Retriever::search_prepared`]: the query is embedded only once.
    pub fn search(&self, query: &str, stage: Stage, tag_prefixes: &[&str], k: usize) -> Vec<Hit> {
        self.search_prepared(&self.prepare(query), stage, tag_prefixes, k)
    }

    /// Scores `query` against every entry once (BM25 and, in hybrid mode, its embedding).
    pub fn prepare(&self, query: &str) -> Query {
        let bm25 = self.bm25.scores(query);
        let dense = self.dense.as_ref().and_then(|(embedder, vectors)| {
            match embedder.embed(query) {
                Ok(q) => Some(vectors.iter().map(|v| f64::from(cosine(&q, v))).collect()),
                Err(e) => {
                    tracing::warn!(error = %e, "query embedding failed; BM25 alone for this query");
                    None
                }
            }
        });
        Query { bm25, dense }
    }

    /// [`Retriever::search`] for a query scored by [`Retriever::prepare`] of this retriever (a
    /// query prepared by a retriever over other entries finds nothing).
    pub fn search_prepared(
        &self,
        query: &Query,
        stage: Stage,
        tag_prefixes: &[&str],
        k: usize,
    ) -> Vec<Hit> {
        let eligible: Vec<usize> = (0..self.entries.len())
            .filter(|&i| {
                let e = &self.entries[i];
                e.serves(stage)
                    && (tag_prefixes.is_empty() || tag_prefixes.iter().any(|p| e.has_tag_prefix(p)))
            })
            .collect();
        if eligible.is_empty()
            || k == 0
            || query.bm25.len() != self.entries.len()
            || query
                .dense
                .as_ref()
                .is_some_and(|d| d.len() != self.entries.len())
        {
            return Vec::new();
        }
        let bm25_ranking = self.rank(&eligible, |i| query.bm25[i], true);
        let dense_ranking = query
            .dense
            .as_ref()
            .map(|d| self.rank(&eligible, |i| d[i], false));

        let mut hits: Vec<Hit> = eligible
            .iter()
            .filter_map(|&i| {
                let b = bm25_ranking.iter().position(|&j| j == i).map(|p| p + 1);
                let d = dense_ranking
                    .as_ref()
                    .and_then(|r| r.iter().position(|&j| j == i))
                    .map(|p| p + 1);
                let score: f64 = [b, d]
                    .into_iter()
                    .flatten()
                    .map(|r| 1.0 / (self.config.rrf_k + r as f64))
                    .sum();
                (score > 0.0).then(|| Hit {
                    entry_id: self.entries[i].id.clone(),
                    score,
                    bm25_rank: b,
                    dense_rank: d,
                })
            })
            .collect();
        hits.sort_by(|a, b| {
            b.score
                .total_cmp(&a.score)
                .then_with(|| a.entry_id.cmp(&b.entry_id))
        });
        hits.truncate(k);
        hits
    }

    /// The top `candidates` of `eligible` by `score`, best first (ties by id). With
    /// `positive_only`, entries scoring 0 are left out (BM25: no shared term).
    fn rank(
        &self,
        eligible: &[usize],
        score: impl Fn(usize) -> f64,
        positive_only: bool,
    ) -> Vec<usize> {
        let mut scored: Vec<(usize, f64)> = eligible
            .iter()
            .map(|&i| (i, score(i)))
            .filter(|&(_, s)| !positive_only || s > 0.0)
            .collect();
        scored.sort_by(|a, b| {
            b.1.total_cmp(&a.1)
                .then_with(|| self.entries[a.0].id.cmp(&self.entries[b.0].id))
        });
        scored.truncate(self.config.candidates);
        scored.into_iter().map(|(i, _)| i).collect()
    }
}
