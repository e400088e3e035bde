//! The YOLO detector on ONNX Runtime (`ort`, loaded at run time: the PyPI `onnxruntime`
//! wheel's library on developer machines and CI, JetPack's GPU build on the Jetson).
//!
//! Loading checks the model against the class map (input `[1, 3, S, S]` float, output
//! `[1, 4 + classes, anchors]`, class names from the export's metadata) so a wrong model fails
//! at start with a clear error, not mid-flight. Execution providers are tried in the
//! configured order (TensorRT → CUDA → CPU by default); the first whose session builds runs
//! and a log line names it.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use ort::session::Session;
use ort::session::builder::GraphOptimizationLevel;
use ort::value::TensorRef;

use super::PerceptionError;
use super::classmap::ClassMap;
use super::config::Provider;
use super::decode::{self, DecodeParams, RawDetection};
use super::image::Image;
use super::letterbox::{self, Letterbox};

fn rt(e: impl std::fmt::Display) -> PerceptionError {
    PerceptionError::Runtime(e.to_string())
}

/// The process-wide ONNX Runtime environment (the library can be loaded once per process).
static ENVIRONMENT: OnceLock<Result<(PathBuf, ort::environment::Environment), String>> =
    OnceLock::new();

fn environment(dylib: &Path) -> Result<&'static ort::environment::Environment, PerceptionError> {
    let (loaded, env) = ENVIRONMENT
        .get_or_init(|| {
            let builder = ort::init_from(dylib).map_err(|e| format!("{}: {e}", dylib.display()))?;
            let env = builder
                .with_name("cairn-perception")
                .build()
                .map_err(|e| e.to_string())?;
            Ok((dylib.to_path_buf(), env))
        })
        .as_ref()
        .map_err(|e| PerceptionError::Runtime(e.clone()))?;
    if loaded != dylib {
        tracing::warn!(
            loaded = %loaded.display(),
            requested = %dylib.display(),
            "ONNX Runtime already loaded from another library; using it"
        );
    }
    Ok(env)
}

/// The ONNX Runtime library to load: the configured path (which the binary fills from
/// `ORT_DYLIB_PATH`, [`super::PerceptionConfig::with_paths_from`]); none is an error.
pub fn resolve_dylib(configured: Option<&Path>) -> Result<PathBuf, PerceptionError> {
    let p = configured.ok_or(PerceptionError::NoRuntime)?.to_path_buf();
    if !p.is_file() {
        return Err(PerceptionError::Io {
            path: p,
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "ONNX Runtime library"),
        });
    }
    Ok(p)
}

/// What to load.
#[derive(Debug, Clone)]
pub struct DetectorOptions {
    pub model: PathBuf,
    /// ONNX Runtime library; `None` is refused ([`PerceptionError::NoRuntime`]). The library
    /// reads no environment: a caller that honours `ORT_DYLIB_PATH` looks it up itself.
    pub dylib: Option<PathBuf>,
    /// Tried in order.
    pub providers: Vec<Provider>,
    /// Intra-op threads, 0 for ONNX Runtime's default.
    pub threads: usize,
}

/// A loaded detector.
pub struct Detector {
    session: Session,
    input_name: String,
    input_size: u32,
    classes: usize,
    anchors: usize,
    provider: Provider,
    params: DecodeParams,
    tensor: Vec<f32>,
}

impl std::fmt::Debug for Detector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Detector")
            .field("input", &self.input_size)
            .field("classes", &self.classes)
            .field("anchors", &self.anchors)
            .field("provider", &self.provider)
            .finish_non_exhaustive()
    }
}

/// Raw model output of one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelOutput {
    pub shape: Vec<i64>,
    pub data: Vec<f32>,
}

fn provider_available(p: Provider) -> bool {
    use ort::ep::ExecutionProvider;
    match p {
        Provider::Tensorrt => ort::ep::TensorRT::is_available().unwrap_or(false),
        Provider::Cuda => ort::ep::CUDA::is_available().unwrap_or(false),
        Provider::Cpu => true,
    }
}

fn dispatch(p: Provider) -> ort::ep::ExecutionProviderDispatch {
    match p {
        Provider::Tensorrt => ort::ep::TensorRT::default()
            .with_engine_cache(true)
            .with_fp16(true)
            .build()
            .error_on_failure(),
        Provider::Cuda => ort::ep::CUDA::default().build().error_on_failure(),
        Provider::Cpu => ort::ep::CPU::default().build().error_on_failure(),
    }
}

impl Detector {
    /// Loads the model and checks it against `classes`.
    pub fn load(opts: &DetectorOptions, classes: &ClassMap) -> Result<Detector, PerceptionError> {
        if !opts.model.is_file() {
            return Err(PerceptionError::Io {
                path: opts.model.clone(),
                source: std::io::Error::new(std::io::ErrorKind::NotFound, "model file"),
            });
        }
        let dylib = resolve_dylib(opts.dylib.as_deref())?;
        let env = environment(&dylib)?;
        let mut last_err = None;
        let mut chosen = None;
        for &p in &opts.providers {
            if !provider_available(p) {
                tracing::info!(
                    provider = p.name(),
                    "execution provider not in this ONNX Runtime build; trying the next"
                );
                continue;
            }
            let built = Session::builder(env)
                .map_err(rt)?
                .with_optimization_level(GraphOptimizationLevel::Level3)
                .map_err(rt)?
                .with_intra_threads(opts.threads)
                .map_err(rt)?
                .with_execution_providers([dispatch(p)])
                .map_err(rt)
                .and_then(|mut b| b.commit_from_file(&opts.model).map_err(rt));
            match built {
                Ok(s) => {
                    chosen = Some((p, s));
                    break;
                }
                Err(e) => {
                    tracing::warn!(provider = p.name(), error = %e, "execution provider failed; trying the next");
                    last_err = Some(e);
                }
            }
        }
        let Some((provider, session)) = chosen else {
            return Err(last_err.unwrap_or_else(|| {
                PerceptionError::Runtime(format!(
                    "none of the execution providers {:?} is available",
                    opts.providers
                ))
            }));
        };
        let (input_name, input_size, cls, anchors) = Self::check_io(&session, classes)?;
        tracing::info!(
            provider = provider.name(),
            model = %opts.model.display(),
            input = input_size,
            classes = cls,
            anchors,
            "detector loaded; running on {}",
            provider.name()
        );
        Ok(Detector {
            session,
            input_name,
            input_size,
            classes: cls,
            anchors,
            provider,
            params: classes.decode_params(),
            tensor: Vec::new(),
        })
    }

    fn check_io(
        session: &Session,
        classes: &ClassMap,
    ) -> Result<(String, u32, usize, usize), PerceptionError> {
        let (inputs, outputs) = (session.inputs(), session.outputs());
        if inputs.len() != 1 || outputs.is_empty() {
            return Err(PerceptionError::Model(format!(
                "expected one image input and a detection output, found {} inputs and {} outputs",
                inputs.len(),
                outputs.len()
            )));
        }
        let input = &inputs[0];
        let in_shape: Vec<i64> = input
            .dtype()
            .tensor_shape()
            .map(|s| s.iter().copied().collect())
            .unwrap_or_default();
        let in_ty = input.dtype().tensor_type();
        let size = match in_shape.as_slice() {
            [1, 3, h, w] if h == w && *h >= 32 => *h as u32,
            _ => {
                return Err(PerceptionError::Model(format!(
                    "input `{}` has shape {in_shape:?}; a fixed square [1, 3, S, S] is needed",
                    input.name()
                )));
            }
        };
        if in_ty != Some(ort::value::TensorElementType::Float32) {
            return Err(PerceptionError::Model(format!(
                "input `{}` is {in_ty:?}; float32 is needed (export without half=True)",
                input.name()
            )));
        }
        let out_shape: Vec<i64> = outputs[0]
            .dtype()
            .tensor_shape()
            .map(|s| s.iter().copied().collect())
            .unwrap_or_default();
        let (cls, anchors) = decode::check_output_shape(&out_shape)?;
        let names = session.metadata().ok().and_then(|m| m.custom("names"));
        classes.check_model(cls, names.as_deref())?;
        Ok((input.name().to_owned(), size, cls, anchors))
    }

    /// The execution provider that runs.
    pub fn provider(&self) -> Provider {
        self.provider
    }

    /// Model input side, pixels.
    pub fn input_size(&self) -> u32 {
        self.input_size
    }

    /// Letterboxes `img` into the input tensor.
    pub fn preprocess(&mut self, img: &Image) -> Result<Letterbox, PerceptionError> {
        letterbox::preprocess(img, self.input_size, &mut self.tensor)
    }

    /// Runs the model on the last preprocessed frame.
    pub fn infer(&mut self) -> Result<ModelOutput, PerceptionError> {
        let s = self.input_size as usize;
        if self.tensor.len() != 3 * s * s {
            return Err(PerceptionError::Runtime(
                "infer called before preprocess".into(),
            ));
        }
        let input =
            TensorRef::from_array_view(([1_usize, 3, s, s], self.tensor.as_slice())).map_err(rt)?;
        let outputs = self
            .session
            .run(ort::inputs![self.input_name.as_str() => input])
            .map_err(rt)?;
        let (shape, data) = outputs[0].try_extract_tensor::<f32>().map_err(rt)?;
        let shape: Vec<i64> = shape.iter().copied().collect();
        if shape != [1, 4 + self.classes as i64, self.anchors as i64] {
            return Err(PerceptionError::Model(format!(
                "output shape {shape:?} differs from the declared [1, {}, {}]",
                4 + self.classes,
                self.anchors
            )));
        }
        Ok(ModelOutput {
            shape,
            data: data.to_vec(),
        })
    }

    /// Decode + NMS + back to source pixels.
    pub fn postprocess(
        &self,
        out: &ModelOutput,
        lb: &Letterbox,
    ) -> Result<Vec<RawDetection>, PerceptionError> {
        decode::postprocess(&out.data, &out.shape, &self.params, lb)
    }

    /// The whole detector on one image.
    pub fn detect(&mut self, img: &Image) -> Result<Vec<RawDetection>, PerceptionError> {
        let lb = self.preprocess(img)?;
        let out = self.infer()?;
        self.postprocess(&out, &lb)
    }

    /// The highest class score of any anchor in `out` (for "nothing above threshold" checks).
    pub fn max_score(&self, out: &ModelOutput) -> f32 {
        out.data[4 * self.anchors..]
            .iter()
            .copied()
            .fold(f32::NEG_INFINITY, f32::max)
    }
}
