//! Sentence embeddings with all-MiniLM-L6-v2 (int8 ONNX) through ONNX Runtime (`ort`,
//! loaded at run time from the library the PyPI `onnxruntime` wheel ships), tokenised with
//! the model's own `tokenizer.json`. Sentence vector = mean of the token vectors under the
//! attention mask, L2-normalised — what sentence-transformers does for this model.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, OnceLock};

use ort::session::Session;
use ort::session::builder::GraphOptimizationLevel;
use ort::value::Tensor;
use tokenizers::Tokenizer;

/// The model file name inside the model folder.
pub const MODEL_FILE: &str = "model.onnx";
/// The tokenizer file name inside the model folder.
pub const TOKENIZER_FILE: &str = "tokenizer.json";
/// Embedding width of all-MiniLM-L6-v2.
pub const DIM: usize = 384;

/// Why the embedding model could not be loaded or run.
#[derive(Debug, thiserror::Error)]
pub enum EmbedError {
    #[error("model file {} not found", .0.display())]
    MissingFile(PathBuf),
    #[error(
        "no ONNX Runtime library: set ORT_DYLIB_PATH or `ort_dylib_path` (see .ci/setup.d/kb.sh)"
    )]
    NoRuntime,
    #[error("ONNX Runtime: {0}")]
    Ort(String),
    #[error("tokenizer: {0}")]
    Tokenizer(String),
    #[error("model output: {0}")]
    Output(String),
}

fn ort_err(e: impl std::fmt::Display) -> EmbedError {
    EmbedError::Ort(e.to_string())
}

/// The process-wide ONNX Runtime environment; the shared library can be loaded only once.
static ENVIRONMENT: OnceLock<Result<ort::environment::Environment, String>> = OnceLock::new();

fn environment(dylib: &Path) -> Result<&'static ort::environment::Environment, EmbedError> {
    ENVIRONMENT
        .get_or_init(|| {
            let builder = ort::init_from(dylib).map_err(|e| format!("{}: {e}", dylib.display()))?;
            builder
                .with_name("cairn-kb")
                .build()
                .map_err(|e| e.to_string())
        })
        .as_ref()
        .map_err(|e| EmbedError::Ort(e.clone()))
}

/// Embedders already loaded in this process, by (model folder, max tokens, threads).
type SharedKey = (PathBuf, usize, usize);
static SHARED: OnceLock<Mutex<HashMap<SharedKey, Arc<Embedder>>>> = OnceLock::new();

/// A loaded sentence-embedding model.
pub struct Embedder {
    tokenizer: Tokenizer,
    session: Mutex<Session>,
    max_tokens: usize,
    /// Vectors of texts embedded through [`Embedder::embed_cached`] (knowledge-base entries),
    /// so that every retriever built in a process shares one index computation.
    cache: Mutex<HashMap<String, Arc<Vec<f32>>>>,
}

impl std::fmt::Debug for Embedder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Embedder")
            .field("max_tokens", &self.max_tokens)
            .finish_non_exhaustive()
    }
}

impl Embedder {
    /// Loads `model.onnx` and `tokenizer.json` from `model_dir`, with ONNX Runtime from
    /// `dylib`. `threads` is ONNX Runtime's intra-op thread count (1 keeps latency steady on
    /// a loaded GCS; retrieval queries are a dozen tokens).
    pub fn load(
        model_dir: &Path,
        dylib: &Path,
        max_tokens: usize,
        threads: usize,
    ) -> Result<Embedder, EmbedError> {
        let model = model_dir.join(MODEL_FILE);
        let tok = model_dir.join(TOKENIZER_FILE);
        for p in [&model, &tok] {
            if !p.is_file() {
                return Err(EmbedError::MissingFile(p.clone()));
            }
        }
        if !dylib.is_file() {
            return Err(EmbedError::MissingFile(dylib.to_path_buf()));
        }
        let mut tokenizer =
            Tokenizer::from_file(&tok).map_err(|e| EmbedError::Tokenizer(e.to_string()))?;
        // The file pads every input to 128; padding changes nothing under the mask, so skip it.
        tokenizer.with_padding(None);
        tokenizer
            .with_truncation(Some(tokenizers::TruncationParams {
                max_length: max_tokens,
                ..Default::default()
            }))
            .map_err(|e| EmbedError::Tokenizer(e.to_string()))?;
        let env = environment(dylib)?;
        let session = Session::builder(env)
            .map_err(ort_err)?
            .with_optimization_level(GraphOptimizationLevel::Level3)
            .map_err(ort_err)?
            .with_intra_threads(threads.max(1))
            .map_err(ort_err)?
            .commit_from_file(&model)
            .map_err(ort_err)?;
        Ok(Embedder {
            tokenizer,
            session: Mutex::new(session),
            max_tokens,
            cache: Mutex::new(HashMap::new()),
        })
    }

    /// [`Embedder::load`], once per process for each model folder and setting; later calls
    /// return the same model (loading it takes a few hundred milliseconds).
    pub fn shared(
        model_dir: &Path,
        dylib: &Path,
        max_tokens: usize,
        threads: usize,
    ) -> Result<Arc<Embedder>, EmbedError> {
        let key = (model_dir.to_path_buf(), max_tokens, threads);
        let map = SHARED.get_or_init(|| Mutex::new(HashMap::new()));
        let mut map = map
            .lock()
            .map_err(|_| EmbedError::Ort("embedder registry lock poisoned".into()))?;
        if let Some(e) = map.get(&key) {
            return Ok(Arc::clone(e));
        }
        let e = Arc::new(Embedder::load(model_dir, dylib, max_tokens, threads)?);
        map.insert(key, Arc::clone(&e));
        Ok(e)
    }

    /// [`Embedder::embed`], remembered for the life of the embedder (for a fixed set of texts
    /// such as knowledge-base entries, not for queries).
    pub fn embed_cached(&self, text: &str) -> Result<Arc<Vec<f32>>, EmbedError> {
        if let Some(v) = self.cache.lock().ok().and_then(|c| c.get(text).cloned()) {
            return Ok(v);
        }
        let v = Arc::new(self.embed(text)?);
        if let Ok(mut c) = self.cache.lock() {
            c.insert(text.to_owned(), Arc::clone(&v));
        }
        Ok(v)
    }

    /// Token ids for `text` (with `[CLS]` and `[SEP]`), as fed to the model.
    pub fn token_ids(&self, text: &str) -> Result<Vec<i64>, EmbedError> {
        let enc = self
            .tokenizer
            .encode(text, true)
            .map_err(|e| EmbedError::Tokenizer(e.to_string()))?;
        Ok(enc.get_ids().iter().map(|&i| i64::from(i)).collect())
    }

    /// The L2-normalised sentence vector of `text` ([`DIM`] values).
    pub fn embed(&self, text: &str) -> Result<Vec<f32>, EmbedError> {
        let ids = self.token_ids(text)?;
        let n = ids.len();
        let mask = vec![1_i64; n];
        let types = vec![0_i64; n];
        let inputs = ort::inputs![
            "input_ids" => Tensor::from_array(([1_usize, n], ids)).map_err(ort_err)?,
            "attention_mask" => Tensor::from_array(([1_usize, n], mask)).map_err(ort_err)?,
            "token_type_ids" => Tensor::from_array(([1_usize, n], types)).map_err(ort_err)?,
        ];
        let mut session = self
            .session
            .lock()
            .map_err(|_| EmbedError::Ort("session lock poisoned".into()))?;
        let outputs = session.run(inputs).map_err(ort_err)?;
        let hidden = outputs
            .get("last_hidden_state")
            .ok_or_else(|| EmbedError::Output("no `last_hidden_state` output".into()))?;
        let (shape, data) = hidden.try_extract_tensor::<f32>().map_err(ort_err)?;
        let dims: Vec<i64> = shape.iter().copied().collect();
        if dims.len() != 3 || dims[0] != 1 || dims[1] as usize != n || dims[2] as usize != DIM {
            return Err(EmbedError::Output(format!(
                "unexpected shape {dims:?}, expected [1, {n}, {DIM}]"
            )));
        }
        Ok(mean_pool_normalise(data, n))
    }
}

/// Mean over the `n` token rows (all unmasked: no padding), then L2 normalisation.
fn mean_pool_normalise(data: &[f32], n: usize) -> Vec<f32> {
    let mut v = vec![0.0_f32; DIM];
    for row in data.chunks_exact(DIM).take(n) {
        for (a, b) in v.iter_mut().zip(row) {
            *a += b;
        }
    }
    let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-12);
    v.iter_mut().for_each(|x| *x /= norm);
    v
}

/// Cosine similarity of two L2-normalised vectors.
pub fn cosine(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pooling_averages_rows_and_normalises() {
        let mut data = vec![0.0_f32; 2 * DIM];
        data[0] = 1.0;
        data[DIM] = 3.0;
        data[DIM + 1] = 4.0;
        let v = mean_pool_normalise(&data, 2);
        // mean = (2, 2, 0, ...) → (1/√2, 1/√2, 0, ...)
        assert!((v[0] - std::f32::consts::FRAC_1_SQRT_2).abs() < 1e-6);
        assert!((v[1] - std::f32::consts::FRAC_1_SQRT_2).abs() < 1e-6);
        assert!((cosine(&v, &v) - 1.0).abs() < 1e-6);
    }
}
