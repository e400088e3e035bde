//! JSON-schema-constrained decoding for the local model.
//!
//! A stage's output schema (the `schemars` schema of its typed output, see
//! [`crate::pipeline::types`]) is compiled into a [`Grammar`]: a tree of [`Shape`]s that
//! accepts compact JSON only (no whitespace, no escapes), every property present in a fixed
//! order, enums as exact strings, free text bounded in length, numbers bounded in range and
//! arrays bounded in length. A [`Matcher`] walks that grammar byte by byte; [`Vocab::mask`]
//! tells which tokens keep the answer inside it. Decoding under the mask can only produce a
//! prefix of an accepted document, and stops as soon as the document is complete, so the
//! answer always parses. The answer still goes through the pipeline's validation: a mask
//! cannot express everything (a task circle inside the mission polygon, for one).
//!
//! [`Refine`] narrows the schema with what the stage knows: `cited` may name only the
//! guidance entries retrieved for it, `feature` only the map's features, task centres lie
//! in the mission area's bounding box, and the numeric ranges come from the validation in
//! [`crate::pipeline::types`].

use serde_json::Value;

/// Index of a shape in its [`Grammar`].
pub type ShapeId = u16;

/// Most fraction digits a number may have (1e-6 degrees is about 0.1 m).
const MAX_FRAC_DIGITS: u8 = 6;
/// Most choices an enum string may have (they are tracked in a 64-bit set).
const MAX_CHOICES: usize = 64;

/// One node of the grammar.
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    /// `{"k0":v0,"k1":v1,...}`, every property in this order.
    Object {
        props: Vec<(String, ShapeId)>,
    },
    /// A string of printable ASCII without `"` or `\`; when `choices` is not empty, exactly
    /// one of them.
    Str {
        min_chars: u16,
        max_chars: u16,
        choices: Vec<String>,
    },
    /// A number in `min..=max`; an integer when `integer`.
    Num {
        min: f64,
        max: f64,
        integer: bool,
    },
    Array {
        item: ShapeId,
        min_items: u8,
        max_items: u8,
    },
    /// `null` or the inner shape.
    Nullable(ShapeId),
    Null,
}

/// Why a schema could not be compiled.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GrammarError {
    #[error("schema at `{path}`: {msg}")]
    Unsupported { path: String, msg: String },
}

/// Stage knowledge that narrows the schema (see the module doc).
#[derive(Debug, Clone)]
pub struct Refine {
    /// Longest free-text string, characters.
    pub max_text_chars: u16,
    /// Most items of an array of strings (`matches`, `concerns`, ...).
    pub max_list_items: u8,
    /// Ids allowed in `cited` (none: `cited` is the empty array).
    pub cited: Vec<String>,
    /// Map feature names allowed in `feature` (none: `feature` is null).
    pub features: Vec<String>,
    /// Bounding box of the mission area, `(min_lat, min_lon, max_lat, max_lon)`.
    pub bbox: Option<(f64, f64, f64, f64)>,
    /// Drones in the mission (a plan has at most [`Refine::plan_tasks`] tasks of at most
    /// [`Refine::drones_per_task`] drones each).
    pub max_drones: u8,
    /// Most tasks in a plan.
    pub max_tasks: u8,
}

impl Refine {
    /// Most tasks a plan may hold: `max_tasks`, and no more than the mission has drones
    /// (every task takes one at least; 1 drone and 2 tasks gave plans validation refuses,
    /// found by the `grammar` fuzz target).
    pub fn plan_tasks(&self) -> u8 {
        self.max_tasks.min(self.max_drones).max(1)
    }

    /// Most drones one task may take: the mission's drones shared among the most tasks.
    pub fn drones_per_task(&self) -> u8 {
        (self.max_drones.max(1) / self.plan_tasks()).max(1)
    }
}

impl Default for Refine {
    fn default() -> Self {
        Refine {
            max_text_chars: 160,
            max_list_items: 2,
            cited: Vec::new(),
            features: Vec::new(),
            bbox: None,
            max_drones: 8,
            max_tasks: 2,
        }
    }
}

/// A compiled schema.
#[derive(Debug, Clone)]
pub struct Grammar {
    shapes: Vec<Shape>,
    /// Per object shape: the texts around its values (`{"k0":`, `,"k1":`, ..., `}`).
    obj_lits: Vec<Vec<u16>>,
    lits: Vec<Vec<u8>>,
    root: ShapeId,
}

const LIT_OPEN_ARRAY: u16 = 0;
const LIT_NULL: u16 = 1;

impl Grammar {
    /// Compiles a `schemars` JSON schema (draft 2020-12 with `$defs`), narrowed by `refine`.
    pub fn from_schema(schema: &Value, refine: &Refine) -> Result<Grammar, GrammarError> {
        let mut g = Grammar {
            shapes: Vec::new(),
            obj_lits: Vec::new(),
            lits: vec![b"[".to_vec(), b"null".to_vec()],
            root: 0,
        };
        let defs = schema.get("$defs").or_else(|| schema.get("definitions"));
        g.root = g.compile(schema, defs, refine, "", "$", 0)?;
        Ok(g)
    }

    pub fn shape(&self, id: ShapeId) -> &Shape {
        &self.shapes[id as usize]
    }

    pub fn root(&self) -> ShapeId {
        self.root
    }

    fn push(&mut self, s: Shape) -> Result<ShapeId, GrammarError> {
        let id = ShapeId::try_from(self.shapes.len()).map_err(|_| GrammarError::Unsupported {
            path: "$".into(),
            msg: "too many shapes".into(),
        })?;
        self.shapes.push(s);
        self.obj_lits.push(Vec::new());
        Ok(id)
    }

    fn lit(&mut self, text: String) -> u16 {
        let id = self.lits.len() as u16;
        self.lits.push(text.into_bytes());
        id
    }

    fn compile(
        &mut self,
        s: &Value,
        defs: Option<&Value>,
        r: &Refine,
        name: &str,
        path: &str,
        depth: u32,
    ) -> Result<ShapeId, GrammarError> {
        let err = |msg: &str| GrammarError::Unsupported {
            path: path.to_owned(),
            msg: msg.to_owned(),
        };
        if depth > 16 {
            return Err(err("nested too deeply"));
        }
        if let Some(reference) = s.get("$ref").and_then(Value::as_str) {
            let key = reference
                .strip_prefix("#/$defs/")
                .or_else(|| reference.strip_prefix("#/definitions/"))
                .ok_or_else(|| err("only local `$defs` references are supported"))?;
            let target = defs
                .and_then(|d| d.get(key))
                .ok_or_else(|| err("unresolved `$ref`"))?;
            return self.compile(target, defs, r, name, path, depth + 1);
        }
        // `Option<T>`: `anyOf`/`oneOf` of T and null, or `type: [T, "null"]`.
        for key in ["anyOf", "oneOf"] {
            if let Some(alts) = s.get(key).and_then(Value::as_array) {
                let non_null: Vec<&Value> = alts
                    .iter()
                    .filter(|a| a.get("type").and_then(Value::as_str) != Some("null"))
                    .collect();
                let nullable = non_null.len() < alts.len();
                // A documented enum: one `const` (or `enum`) string per variant.
                let consts: Option<Vec<String>> = non_null
                    .iter()
                    .map(|a| match (a.get("const"), a.get("enum")) {
                        (Some(Value::String(c)), _) => Some(vec![c.clone()]),
                        (_, Some(Value::Array(e))) => {
                            e.iter().map(|v| v.as_str().map(str::to_owned)).collect()
                        }
                        _ => None,
                    })
                    .collect::<Option<Vec<Vec<String>>>>()
                    .map(|v| v.concat());
                if let Some(choices) = consts.filter(|c| !c.is_empty() && !nullable) {
                    return self.string_choices(choices, path);
                }
                return match (non_null.as_slice(), nullable) {
                    ([one], true) => self.nullable(one, defs, r, name, path, depth),
                    ([one], false) => self.compile(one, defs, r, name, path, depth + 1),
                    _ => Err(err("unions other than `T | null` are not supported")),
                };
            }
        }
        if let Some(choices) = s.get("enum").and_then(Value::as_array) {
            let choices: Vec<String> = choices
                .iter()
                .map(|c| c.as_str().map(str::to_owned))
                .collect::<Option<_>>()
                .ok_or_else(|| err("only string enums are supported"))?;
            return self.string_choices(choices, path);
        }
        if let Some(c) = s.get("const").and_then(Value::as_str) {
            return self.string_choices(vec![c.to_owned()], path);
        }
        let ty = match s.get("type") {
            Some(Value::String(t)) => t.as_str(),
            Some(Value::Array(ts)) => {
                let non_null: Vec<&str> = ts
                    .iter()
                    .filter_map(Value::as_str)
                    .filter(|t| *t != "null")
                    .collect();
                if non_null.len() == 1 && ts.len() == 2 {
                    let mut inner = s.clone();
                    if let Some(o) = inner.as_object_mut() {
                        o.insert("type".into(), Value::String(non_null[0].to_owned()));
                    }
                    return self.nullable(&inner, defs, r, name, path, depth);
                }
                return Err(err("only `[T, \"null\"]` type lists are supported"));
            }
            _ => return Err(err("no `type`")),
        };
        match ty {
            "object" => {
                let props = s
                    .get("properties")
                    .and_then(Value::as_object)
                    .cloned()
                    .unwrap_or_default();
                // Free text first (the reasoning), then the decisions it leads to.
                let mut keys: Vec<(&String, &Value)> = props.iter().collect();
                keys.sort_by_key(|(k, v)| (rank(k, v, defs), (*k).clone()));
                let mut compiled = Vec::new();
                for (k, v) in keys {
                    let id = self.compile(v, defs, r, k, &format!("{path}.{k}"), depth + 1)?;
                    compiled.push((k.clone(), id));
                }
                let mut lits = Vec::new();
                if compiled.is_empty() {
                    lits.push(self.lit("{}".into()));
                } else {
                    for (i, (k, _)) in compiled.iter().enumerate() {
                        let sep = if i == 0 { "{" } else { "," };
                        lits.push(self.lit(format!("{sep}\"{k}\":")));
                    }
                    lits.push(self.lit("}".into()));
                }
                let id = self.push(Shape::Object { props: compiled })?;
                self.obj_lits[id as usize] = lits;
                Ok(id)
            }
            "array" => {
                let items = s.get("items").ok_or_else(|| err("array without `items`"))?;
                // No id may be cited: `cited` stays `[]` and its item is never reached (its
                // enum of no ids did not compile; fuzz target `grammar`).
                let item = if name == "cited" && r.cited.is_empty() {
                    self.push(Shape::Null)?
                } else {
                    self.compile(items, defs, r, name, &format!("{path}[]"), depth + 1)?
                };
                let (mut min_items, mut max_items) = (
                    get_u8(s, "minItems").unwrap_or(0),
                    get_u8(s, "maxItems").unwrap_or(u8::MAX),
                );
                match name {
                    "cited" => max_items = max_items.min(2),
                    "tasks" => {
                        min_items = min_items.max(1);
                        max_items = max_items.min(r.plan_tasks());
                    }
                    _ => max_items = max_items.min(r.max_list_items),
                }
                if name == "cited" && r.cited.is_empty() {
                    max_items = 0;
                }
                if min_items > max_items {
                    return Err(err("minItems > maxItems"));
                }
                self.push(Shape::Array {
                    item,
                    min_items,
                    max_items,
                })
            }
            "string" => match name {
                "cited" => self.string_choices(r.cited.clone(), path),
                "feature" => self.string_choices(r.features.clone(), path),
                _ => {
                    let max = get_u16(s, "maxLength").unwrap_or(u16::MAX);
                    let max = match name {
                        "label" => max.min(32),
                        _ => max.min(r.max_text_chars),
                    };
                    let min = get_u16(s, "minLength").unwrap_or(0).max(1);
                    if min > max {
                        return Err(err("minLength > maxLength"));
                    }
                    self.push(Shape::Str {
                        min_chars: min,
                        max_chars: max,
                        choices: Vec::new(),
                    })
                }
            },
            "number" | "integer" => {
                let integer = ty == "integer";
                let num = |k: &str| s.get(k).and_then(Value::as_f64);
                let (mut min, mut max) = (
                    num("minimum").unwrap_or(-1e6),
                    num("maximum").unwrap_or(1e6),
                );
                // Ranges the pipeline validates (PlannedTask, PlanOutput::validate).
                let (lo, hi) = match (name, r.bbox) {
                    ("lat", Some((a, _, b, _))) => (a, b),
                    ("lon", Some((_, a, _, b))) => (a, b),
                    ("lat", None) => (-90.0, 90.0),
                    ("lon", None) => (-180.0, 180.0),
                    ("radius_m", _) => (10.0, 2000.0),
                    ("altitude_m", _) => (10.0, 120.0),
                    // Per task, so that the plan's tasks never use more than the mission has.
                    ("drones", _) => (1.0, f64::from(r.drones_per_task())),
                    _ => (min, max),
                };
                min = min.max(lo);
                max = max.min(hi);
                // Onto the grid a number can reach, inward.
                let q = if integer {
                    1.0
                } else {
                    10f64.powi(i32::from(MAX_FRAC_DIGITS))
                };
                min = (min * q).ceil() / q;
                max = (max * q).floor() / q;
                if !(min.is_finite() && max.is_finite() && min <= max) {
                    return Err(err("empty numeric range"));
                }
                self.push(Shape::Num { min, max, integer })
            }
            "null" => self.push(Shape::Null),
            other => Err(err(&format!("type `{other}` is not supported"))),
        }
    }

    fn nullable(
        &mut self,
        inner: &Value,
        defs: Option<&Value>,
        r: &Refine,
        name: &str,
        path: &str,
        depth: u32,
    ) -> Result<ShapeId, GrammarError> {
        // An enum with no allowed value (a map without features): null only.
        if name == "feature" && r.features.is_empty() {
            return self.push(Shape::Null);
        }
        let id = self.compile(inner, defs, r, name, path, depth + 1)?;
        self.push(Shape::Nullable(id))
    }

    fn string_choices(
        &mut self,
        mut choices: Vec<String>,
        path: &str,
    ) -> Result<ShapeId, GrammarError> {
        choices.retain(|c| !c.is_empty() && c.bytes().all(is_text_byte));
        choices.dedup();
        choices.truncate(MAX_CHOICES);
        if choices.is_empty() {
            return Err(GrammarError::Unsupported {
                path: path.to_owned(),
                msg: "no usable enum value".into(),
            });
        }
        let max = choices.iter().map(String::len).max().unwrap_or(1);
        self.push(Shape::Str {
            min_chars: 1,
            max_chars: u16::try_from(max).unwrap_or(u16::MAX),
            choices,
        })
    }
}

/// Order of properties: free text, then enums and numbers, then lists and objects.
fn rank(key: &str, v: &Value, defs: Option<&Value>) -> u8 {
    let v = match v.get("$ref").and_then(Value::as_str) {
        Some(r) => r
            .rsplit('/')
            .next()
            .and_then(|k| defs.and_then(|d| d.get(k)))
            .unwrap_or(v),
        None => v,
    };
    let is_free_text = v.get("type").and_then(Value::as_str) == Some("string")
        && v.get("enum").is_none()
        && key != "feature";
    match (is_free_text, v.get("type").and_then(Value::as_str)) {
        (true, _) => 0,
        (_, Some("array" | "object")) => 2,
        _ => 1,
    }
}

fn get_u8(s: &Value, k: &str) -> Option<u8> {
    s.get(k)
        .and_then(Value::as_u64)
        .map(|v| u8::try_from(v).unwrap_or(u8::MAX))
}

fn get_u16(s: &Value, k: &str) -> Option<u16> {
    s.get(k)
        .and_then(Value::as_u64)
        .map(|v| u16::try_from(v).unwrap_or(u16::MAX))
}

/// Bytes allowed inside a string: printable ASCII except `"` and `\`.
fn is_text_byte(b: u8) -> bool {
    (0x20..0x7f).contains(&b) && b != b'"' && b != b'\\'
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct NumState {
    shape: ShapeId,
    neg: bool,
    int_digits: u8,
    leading_zero: bool,
    dot: bool,
    frac_digits: u8,
    /// All digits so far as one integer (the value is `mant / 10^frac_digits`).
    mant: u64,
}

impl NumState {
    fn mag(&self) -> f64 {
        self.mant as f64 / 10f64.powi(i32::from(self.frac_digits))
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Frame {
    /// A value not started yet.
    Value(ShapeId),
    /// Fixed text, `pos` bytes of it consumed.
    Lit {
        lit: u16,
        pos: u16,
    },
    /// An object whose property `next` comes next (`next == n`: the closing brace).
    Obj {
        shape: ShapeId,
        next: u16,
    },
    /// An array after `count` items (and after `[`).
    Arr {
        shape: ShapeId,
        count: u8,
    },
    /// A string: opened or not, `len` characters so far, `cand` the enum choices still
    /// matching.
    Str {
        shape: ShapeId,
        open: bool,
        len: u16,
        cand: u64,
    },
    Num(NumState),
}

/// Where decoding is within a [`Grammar`]. After a rejected [`Matcher::feed`] the state is
/// undefined: test on a clone ([`Matcher::accepts`]).
#[derive(Debug, Clone)]
pub struct Matcher<'g> {
    g: &'g Grammar,
    stack: Vec<Frame>,
}

impl<'g> Matcher<'g> {
    pub fn new(g: &'g Grammar) -> Matcher<'g> {
        Matcher {
            g,
            stack: vec![Frame::Value(g.root)],
        }
    }

    /// Whether the document is complete (nothing more may follow).
    pub fn is_done(&self) -> bool {
        match self.stack.as_slice() {
            [] => true,
            // A number ends at the byte after it, and after a whole document none comes: a
            // complete top-level number that no byte can extend is the end (found by the
            // `grammar` fuzz target: `-0.000000` was a dead end, not a document).
            [Frame::Num(n)] => {
                // Only a digit, `.` or `-` can extend a number (`num_push`).
                self.num_complete(n)
                    && b"0123456789.-"
                        .iter()
                        .all(|&b| self.num_push(n, b).is_none())
            }
            _ => false,
        }
    }

    /// Whether `bytes` may come next.
    pub fn accepts(&self, bytes: &[u8]) -> bool {
        let mut m = self.clone();
        m.feed_all(bytes)
    }

    /// [`Self::accepts`], tried on `probe` (its state is overwritten): a caller testing many
    /// candidates reuses one probe's stack instead of allocating a clone per candidate.
    pub fn accepts_on(&self, bytes: &[u8], probe: &mut Matcher<'g>) -> bool {
        probe.g = self.g;
        probe.stack.clone_from(&self.stack);
        probe.feed_all(bytes)
    }

    /// Consumes `bytes`; false (state undefined) if any is not allowed.
    pub fn feed_all(&mut self, bytes: &[u8]) -> bool {
        bytes.iter().all(|&b| self.feed(b))
    }

    /// Bytes that must come next whatever is chosen (keys, braces, quotes).
    pub fn forced(&self) -> Vec<u8> {
        let mut m = self.clone();
        let mut probe = self.clone();
        let mut out = Vec::new();
        while out.len() < 256 {
            let mut only = None;
            for b in 0u8..=255 {
                if m.accepts_on(&[b], &mut probe) {
                    if only.is_some() {
                        return out;
                    }
                    only = Some(b);
                }
            }
            match only {
                Some(b) => {
                    m.feed(b);
                    out.push(b);
                }
                None => return out,
            }
        }
        out
    }

    /// Consumes one byte.
    pub fn feed(&mut self, b: u8) -> bool {
        loop {
            let Some(&top) = self.stack.last() else {
                return false;
            };
            let g = self.g;
            match top {
                Frame::Value(id) => {
                    self.stack.pop();
                    match g.shape(id) {
                        Shape::Object { .. } => self.stack.push(Frame::Obj { shape: id, next: 0 }),
                        Shape::Array { .. } => {
                            self.stack.push(Frame::Arr {
                                shape: id,
                                count: 0,
                            });
                            self.stack.push(Frame::Lit {
                                lit: LIT_OPEN_ARRAY,
                                pos: 0,
                            });
                        }
                        Shape::Str { choices, .. } => self.stack.push(Frame::Str {
                            shape: id,
                            open: false,
                            len: 0,
                            cand: if choices.len() >= 64 {
                                u64::MAX
                            } else {
                                (1u64 << choices.len()) - 1
                            },
                        }),
                        Shape::Num { .. } => self.stack.push(Frame::Num(NumState {
                            shape: id,
                            neg: false,
                            int_digits: 0,
                            leading_zero: false,
                            dot: false,
                            frac_digits: 0,
                            mant: 0,
                        })),
                        Shape::Nullable(inner) => {
                            if b == b'n' {
                                self.stack.push(Frame::Lit {
                                    lit: LIT_NULL,
                                    pos: 0,
                                });
                            } else {
                                self.stack.push(Frame::Value(*inner));
                            }
                        }
                        Shape::Null => self.stack.push(Frame::Lit {
                            lit: LIT_NULL,
                            pos: 0,
                        }),
                    }
                }
                Frame::Lit { lit, pos } => {
                    let text = &g.lits[lit as usize];
                    if text.get(pos as usize) != Some(&b) {
                        return false;
                    }
                    self.stack.pop();
                    if (pos as usize) + 1 < text.len() {
                        self.stack.push(Frame::Lit { lit, pos: pos + 1 });
                    }
                    return true;
                }
                Frame::Obj { shape, next } => {
                    let Shape::Object { props } = g.shape(shape) else {
                        return false;
                    };
                    let lits = &g.obj_lits[shape as usize];
                    self.stack.pop();
                    let n = next as usize;
                    if n < props.len() {
                        self.stack.push(Frame::Obj {
                            shape,
                            next: next + 1,
                        });
                        self.stack.push(Frame::Value(props[n].1));
                    }
                    self.stack.push(Frame::Lit {
                        lit: lits[n.min(lits.len() - 1)],
                        pos: 0,
                    });
                }
                Frame::Arr { shape, count } => {
                    let Shape::Array {
                        item,
                        min_items,
                        max_items,
                    } = *g.shape(shape)
                    else {
                        return false;
                    };
                    if b == b']' && count >= min_items {
                        self.stack.pop();
                        return true;
                    }
                    if count == 0 {
                        if max_items == 0 {
                            return false;
                        }
                        self.stack.pop();
                        self.stack.push(Frame::Arr { shape, count: 1 });
                        self.stack.push(Frame::Value(item));
                        continue;
                    }
                    if b == b',' && count < max_items {
                        self.stack.pop();
                        self.stack.push(Frame::Arr {
                            shape,
                            count: count + 1,
                        });
                        self.stack.push(Frame::Value(item));
                        return true;
                    }
                    return false;
                }
                Frame::Str {
                    shape,
                    open,
                    len,
                    cand,
                } => {
                    let Shape::Str {
                        min_chars,
                        max_chars,
                        choices,
                    } = g.shape(shape)
                    else {
                        return false;
                    };
                    let top = self.stack.len() - 1;
                    if !open {
                        if b != b'"' {
                            return false;
                        }
                        self.stack[top] = Frame::Str {
                            shape,
                            open: true,
                            len,
                            cand,
                        };
                        return true;
                    }
                    if b == b'"' {
                        let complete = if choices.is_empty() {
                            len >= *min_chars
                        } else {
                            choices
                                .iter()
                                .enumerate()
                                .any(|(i, c)| cand & (1 << i) != 0 && c.len() == len as usize)
                        };
                        if complete {
                            self.stack.pop();
                        }
                        return complete;
                    }
                    if !is_text_byte(b) || len >= *max_chars || (len == 0 && b == b' ') {
                        return false;
                    }
                    let cand = if choices.is_empty() {
                        cand
                    } else {
                        let mut keep = 0u64;
                        for (i, c) in choices.iter().enumerate() {
                            if cand & (1 << i) != 0 && c.as_bytes().get(len as usize) == Some(&b) {
                                keep |= 1 << i;
                            }
                        }
                        if keep == 0 {
                            return false;
                        }
                        keep
                    };
                    self.stack[top] = Frame::Str {
                        shape,
                        open,
                        len: len + 1,
                        cand,
                    };
                    return true;
                }
                Frame::Num(n) => {
                    if let Some(next) = self.num_push(&n, b) {
                        let top = self.stack.len() - 1;
                        self.stack[top] = Frame::Num(next);
                        return true;
                    }
                    if !self.num_complete(&n) {
                        return false;
                    }
                    // The number ended; the byte belongs to what follows it.
                    self.stack.pop();
                }
            }
        }
    }

    fn num_bounds(&self, n: &NumState) -> (f64, f64, bool) {
        match self.g.shape(n.shape) {
            Shape::Num { min, max, integer } => (*min, *max, *integer),
            _ => (0.0, 0.0, true),
        }
    }

    fn num_complete(&self, n: &NumState) -> bool {
        let (min, max, _) = self.num_bounds(n);
        let v = if n.neg { -n.mag() } else { n.mag() };
        n.int_digits > 0 && (!n.dot || n.frac_digits > 0) && v >= min - EPS && v <= max + EPS
    }

    fn num_push(&self, n: &NumState, b: u8) -> Option<NumState> {
        let (min, max, integer) = self.num_bounds(n);
        let mut m = *n;
        match b {
            b'-' if !n.neg && n.int_digits == 0 && min < 0.0 => m.neg = true,
            b'.' if !integer && n.int_digits > 0 && !n.dot => m.dot = true,
            b'0'..=b'9' => {
                let d = u64::from(b - b'0');
                if n.dot {
                    if n.frac_digits >= MAX_FRAC_DIGITS {
                        return None;
                    }
                    m.frac_digits += 1;
                    m.mant = m.mant * 10 + d;
                } else {
                    if n.leading_zero || n.int_digits >= max_int_digits(min, max) {
                        return None;
                    }
                    if n.int_digits == 0 && b == b'0' {
                        m.leading_zero = true;
                    }
                    m.int_digits += 1;
                    m.mant = m.mant * 10 + d;
                }
            }
            _ => return None,
        }
        self.num_viable(&m, min, max, integer).then_some(m)
    }

    /// Whether some completion of the number prefix `n` lies in `min..=max` (the bounds are
    /// on the grid of [`MAX_FRAC_DIGITS`], see [`Grammar::compile`]). Ranges are
    /// `(lo, hi, hi_inclusive)` of reachable magnitudes.
    fn num_viable(&self, n: &NumState, min: f64, max: f64, integer: bool) -> bool {
        let max_int = max_int_digits(min, max);
        let mag = n.mag();
        let mut ranges: Vec<(f64, f64, bool)> = Vec::new();
        if n.int_digits == 0 {
            ranges.push((0.0, 10f64.powi(i32::from(max_int)), false));
        } else if n.dot {
            if n.frac_digits > 0 {
                ranges.push((mag, mag, true));
            }
            if n.frac_digits < MAX_FRAC_DIGITS {
                ranges.push((mag, mag + 10f64.powi(-i32::from(n.frac_digits)), false));
            }
        } else {
            ranges.push((mag, mag, true));
            if !integer {
                ranges.push((mag, mag + 1.0, false));
            }
            if !n.leading_zero {
                for k in 1..=max_int.saturating_sub(n.int_digits) {
                    let p = 10f64.powi(i32::from(k));
                    ranges.push((mag * p, (mag + 1.0) * p, false));
                }
            }
        }
        ranges.iter().any(|&(lo, hi, incl)| {
            let (lo, hi) = if n.neg { (-hi, -lo) } else { (lo, hi) };
            // Negative: the open end is the low one.
            let (lo_ok, hi_ok) = match (n.neg, incl) {
                (_, true) => (lo <= max + EPS, hi >= min - EPS),
                (false, false) => (lo <= max + EPS, hi > min + EPS),
                (true, false) => (lo < max - EPS, hi >= min - EPS),
            };
            lo_ok && hi_ok
        })
    }
}

/// Tolerance of range checks (bounds are on a 1e-6 grid).
const EPS: f64 = 1e-9;

fn max_int_digits(min: f64, max: f64) -> u8 {
    let m = min.abs().max(max.abs()).floor();
    let mut d = 1u8;
    let mut p = 10.0;
    while p <= m && d < 15 {
        d += 1;
        p *= 10.0;
    }
    d
}

/// A model's vocabulary as bytes, for masks.
#[derive(Debug, Clone)]
pub struct Vocab {
    /// Bytes of each token; `None` for special tokens (never allowed inside the answer).
    tokens: Vec<Option<Vec<u8>>>,
    by_first_byte: Vec<Vec<u32>>,
    /// The free-text mask when length does not limit: every token of text bytes only
    /// (`[1]`: inside a string; `[0]`: at its start, where a leading space is refused).
    text_mask: [Vec<bool>; 2],
    /// Longest token of text bytes only.
    longest_text: usize,
    /// Tokens whose text bytes are followed by `"` (they may close a string).
    quote_tokens: Vec<u32>,
}

impl Vocab {
    pub fn new(tokens: Vec<Option<Vec<u8>>>) -> Vocab {
        // Leading bytes of each token that are plain string text ([`is_text_byte`]).
        let text_prefix: Vec<u16> = tokens
            .iter()
            .map(|t| {
                t.as_ref().map_or(0, |b| {
                    u16::try_from(b.iter().take_while(|&&c| is_text_byte(c)).count())
                        .unwrap_or(u16::MAX)
                })
            })
            .collect();
        let mut by_first_byte = vec![Vec::new(); 256];
        for (i, t) in tokens.iter().enumerate() {
            if let Some(&b) = t.as_ref().and_then(|t| t.first()) {
                by_first_byte[b as usize].push(i as u32);
            }
        }
        let is_text = |i: usize, t: &Option<Vec<u8>>| {
            t.as_ref()
                .is_some_and(|t| !t.is_empty() && usize::from(text_prefix[i]) == t.len())
        };
        let text_mask: Vec<bool> = tokens
            .iter()
            .enumerate()
            .map(|(i, t)| is_text(i, t))
            .collect();
        let no_space = tokens
            .iter()
            .zip(&text_mask)
            .map(|(t, &ok)| ok && t.as_ref().is_some_and(|t| t[0] != b' '))
            .collect();
        let longest_text = tokens
            .iter()
            .zip(&text_mask)
            .filter(|(_, ok)| **ok)
            .map(|(t, _)| t.as_ref().map_or(0, Vec::len))
            .max()
            .unwrap_or(0);
        let quote_tokens = tokens
            .iter()
            .enumerate()
            .filter(|(i, t)| {
                t.as_ref()
                    .is_some_and(|t| t.get(usize::from(text_prefix[*i])) == Some(&b'"'))
            })
            .map(|(i, _)| i as u32)
            .collect();
        Vocab {
            tokens,
            by_first_byte,
            text_mask: [no_space, text_mask],
            longest_text,
            quote_tokens,
        }
    }

    pub fn len(&self) -> usize {
        self.tokens.len()
    }

    pub fn is_empty(&self) -> bool {
        self.tokens.is_empty()
    }

    pub fn bytes(&self, token: u32) -> Option<&[u8]> {
        self.tokens.get(token as usize)?.as_deref()
    }

    /// `allowed[t]` = token `t` keeps the answer inside the grammar.
    pub fn mask(&self, m: &Matcher<'_>, allowed: &mut Vec<bool>) {
        allowed.clear();
        allowed.resize(self.tokens.len(), false);
        let mut probe = m.clone();
        // Free text: a token of plain text bytes fits if the length allows; only tokens
        // that close the string need the full walk.
        if let Some(&Frame::Str {
            shape,
            open: true,
            len,
            ..
        }) = m.stack.last()
            && let Shape::Str {
                max_chars, choices, ..
            } = m.g.shape(shape)
            && choices.is_empty()
        {
            let room = usize::from(*max_chars).saturating_sub(usize::from(len));
            let base = &self.text_mask[usize::from(len > 0)];
            if room >= self.longest_text {
                allowed.copy_from_slice(base);
            } else {
                for (i, t) in self.tokens.iter().enumerate() {
                    allowed[i] = base[i] && t.as_ref().is_some_and(|t| t.len() <= room);
                }
            }
            for &i in &self.quote_tokens {
                if let Some(t) = &self.tokens[i as usize] {
                    allowed[i as usize] = m.accepts_on(t, &mut probe);
                }
            }
            return;
        }
        for first in 0u8..=255 {
            if !m.accepts_on(&[first], &mut probe) {
                continue;
            }
            for &i in &self.by_first_byte[first as usize] {
                if let Some(t) = &self.tokens[i as usize] {
                    allowed[i as usize] = m.accepts_on(t, &mut probe);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;
    use crate::pipeline::types::{
        self, PlanOutput, ReclassifyOutput, RelevanceOutput, SafetyOpinion, StageOutput,
        TacticsOutput, ValidationContext,
    };
    use cairn_kb::KnowledgeBase;
    use cairn_proto::{GeoPolygon, LatLon};
    use rand::{Rng, SeedableRng};

    fn refine(kb: &KnowledgeBase) -> Refine {
        Refine {
            cited: kb.guidance().iter().take(3).map(|e| e.id.clone()).collect(),
            features: vec!["Lake".into(), "Ridge Trail".into()],
            bbox: Some((44.10, -71.20, 44.12, -71.18)),
            max_drones: 3,
            ..Refine::default()
        }
    }

    /// Random walks through the grammar: every finished document parses into the stage's
    /// type (serde) and passes the pipeline's validation except for area geometry.
    fn walks<T: StageOutput>(n: usize) {
        let kb = KnowledgeBase::embedded().unwrap();
        let r = refine(&kb);
        let g = Grammar::from_schema(&types::schema_of::<T>(), &r).unwrap();
        let area = GeoPolygon::new(vec![
            LatLon::new(44.0, -71.3),
            LatLon::new(44.0, -71.0),
            LatLon::new(44.3, -71.0),
            LatLon::new(44.3, -71.3),
        ]);
        let vcx = ValidationContext {
            kb: &kb,
            area: Some(&area),
            feature_names: vec!["Lake", "Ridge Trail"],
            max_drones: 3,
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for _ in 0..n {
            let mut m = Matcher::new(&g);
            // One probe for the whole walk: what it held before never leaks into an answer.
            let mut probe = Matcher::new(&g);
            let mut out = Vec::new();
            while !m.is_done() {
                let ok: Vec<u8> = (0u8..=255).filter(|b| m.accepts(&[*b])).collect();
                let on_probe: Vec<u8> = (0u8..=255)
                    .filter(|b| m.accepts_on(&[*b], &mut probe))
                    .collect();
                assert_eq!(ok, on_probe, "after {}", String::from_utf8_lossy(&out));
                assert!(
                    !ok.is_empty(),
                    "dead end after {}",
                    String::from_utf8_lossy(&out)
                );
                // Prefer closing quotes now and then so strings end.
                let b = ok[rng.random_range(0..ok.len())];
                assert!(m.feed(b));
                out.push(b);
                assert!(out.len() < 20_000);
            }
            let text = String::from_utf8(out).unwrap();
            let v: T = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{e}: {text}"));
            v.validate(&vcx)
                .unwrap_or_else(|e| panic!("{}: {e}: {text}", T::STAGE));
        }
    }

    #[test]
    fn random_walks_give_valid_stage_outputs() {
        walks::<ReclassifyOutput>(30);
        walks::<RelevanceOutput>(30);
        walks::<TacticsOutput>(30);
        walks::<PlanOutput>(30);
        walks::<SafetyOpinion>(30);
    }

    #[test]
    fn enums_and_citations_are_exact() {
        let kb = KnowledgeBase::embedded().unwrap();
        let r = refine(&kb);
        let g = Grammar::from_schema(&types::schema_of::<TacticsOutput>(), &r).unwrap();
        let m = Matcher::new(&g);
        let head = b"{\"implication\":\"near the lake\",\"c_interp\":\"";
        assert!(m.accepts(head));
        let mut m2 = m.clone();
        assert!(m2.feed_all(head));
        assert!(m2.accepts(b"high\""));
        assert!(!m2.accepts(b"very_high\""));
        assert!(!m2.accepts(b"hig\""));
        let s = format!(
            "{{\"implication\":\"x\",\"c_interp\":\"low\",\"strategy\":\"waterways\",\"cited\":[\"{}\"]}}",
            r.cited[0]
        );
        assert!(m.accepts(s.as_bytes()));
        assert!(!m.accepts(b"{\"implication\":\"x\",\"c_interp\":\"low\",\"strategy\":\"waterways\",\"cited\":[\"made_up\"]}"));
        // Whitespace, escapes and missing properties are outside the grammar.
        assert!(!m.accepts(b"{ \"implication\""));
        assert!(!m.accepts(b"{\"implication\":\"a\\\"b\""));
        assert!(!m.accepts(b"{\"implication\":\"x\",\"strategy\""));
    }

    #[test]
    fn numbers_stay_in_range() {
        let kb = KnowledgeBase::embedded().unwrap();
        let g = Grammar::from_schema(&types::schema_of::<PlanOutput>(), &refine(&kb)).unwrap();
        let Shape::Object { props } = g.shape(g.root()) else {
            panic!()
        };
        assert_eq!(props[0].0, "rationale");
        let mut m = Matcher::new(&g);
        assert!(m.feed_all(b"{\"rationale\":\"r\",\"strategy\":\"trail\",\"cited\":[],\"tasks\":[{\"action\":\"inspect\",\"altitude_m\":"));
        assert!(m.accepts(b"120,"));
        assert!(m.accepts(b"45.5,"));
        assert!(!m.accepts(b"121"));
        assert!(!m.accepts(b"5,"));
        assert!(!m.accepts(b"-1"));
        assert!(!m.accepts(b"012"));
        assert!(m.feed_all(b"30,\"drones\":"));
        // 3 drones, at most 2 tasks: 1 drone per task.
        assert!(!m.accepts(b"2"));
        assert!(!m.accepts(b"1.5"));
        assert!(m.feed_all(b"1,\"feature\":"));
        assert!(m.accepts(b"null,"));
        assert!(m.accepts(b"\"Lake\","));
        assert!(!m.accepts(b"\"Pond\","));
        assert!(m.feed_all(b"null,\"lat\":"));
        assert!(m.accepts(b"44.11,"));
        assert!(!m.accepts(b"44.2"));
        assert!(m.feed_all(b"44.11,\"lon\":"));
        assert!(m.accepts(b"-71.19,"));
        assert!(!m.accepts(b"71.19"));
    }

    #[test]
    fn forced_bytes_are_the_structure() {
        let kb = KnowledgeBase::embedded().unwrap();
        let g =
            Grammar::from_schema(&types::schema_of::<ReclassifyOutput>(), &refine(&kb)).unwrap();
        let m = Matcher::new(&g);
        assert_eq!(m.forced(), b"{\"description\":\"");
    }

    #[test]
    fn mask_matches_byte_walk() {
        let kb = KnowledgeBase::embedded().unwrap();
        // Long free text (the precomputed mask) and short (the length decides per token).
        for max_text_chars in [160, 9] {
            let r = Refine {
                max_text_chars,
                ..refine(&kb)
            };
            mask_matches_byte_walk_with(&r);
        }
    }

    fn mask_matches_byte_walk_with(r: &Refine) {
        let g = Grammar::from_schema(&types::schema_of::<RelevanceOutput>(), r).unwrap();
        let toks: Vec<Option<Vec<u8>>> = [
            "{\"",
            "rationale",
            "\":\"",
            "The",
            " hat",
            " red",
            "\",\"",
            "\"",
            "high",
            "\"}",
            " ",
            "ab\"",
            "a\"b",
            "\n",
            " hat is red",
        ]
        .iter()
        .map(|s| Some(s.as_bytes().to_vec()))
        .chain([None])
        .collect();
        let vocab = Vocab::new(toks.clone());
        let mut m = Matcher::new(&g);
        let mut allowed = Vec::new();
        for prefix in [
            &b""[..],
            b"{\"rationale\":\"",
            b"The red",
            b"\",\"relevance\":\"",
        ] {
            assert!(m.feed_all(prefix));
            vocab.mask(&m, &mut allowed);
            for (i, t) in toks.iter().enumerate() {
                let expect = t.as_ref().is_some_and(|t| m.accepts(t));
                assert_eq!(allowed[i], expect, "token {i} after {prefix:?}");
            }
        }
    }
}
