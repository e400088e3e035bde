//! The Bayesian network's node definitions and CPTs (paper Sec. 2.1, Fig. 4), loaded from
//! `knowledge_base/network/*.toml` and validated: every parent exists, the graph is acyclic,
//! every parent combination has exactly one CPT row, and every row is a probability
//! distribution (sums to 1 within [`ROW_SUM_TOLERANCE`]). Errors name the file, the node and
//! the row.
//!
//! This module only holds the data; exact inference over it lives in `cairn-gcs`
//! (`gcs::belief`).
//!
//! File format (TOML), one or more nodes per file:
//!
//! ```toml
//! [[node]]
//! name = "shelter_seeking"
//! description = "Latent: whether the subject is seeking shelter."
//! states = ["low", "high"]
//! parents = ["exposure", "daylight"]
//! source = "Paper Sec. 2.2; judgement."
//!
//! [[node.cpt]]
//! given = ["low", "day"]   # one state per parent, in `parents` order
//! p = [0.92, 0.08]         # P(node = state | given), in `states` order
//! ```

use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// Largest accepted |Σ row − 1|.
pub const ROW_SUM_TOLERANCE: f64 = 1e-9;

/// The network files compiled into the crate, so binaries work from any directory.
pub const EMBEDDED_FILES: [(&str, &str); 4] = [
    (
        "network/profile.toml",
        include_str!("../network/profile.toml"),
    ),
    (
        "network/environment.toml",
        include_str!("../network/environment.toml"),
    ),
    (
        "network/behaviour.toml",
        include_str!("../network/behaviour.toml"),
    ),
    (
        "network/strategy.toml",
        include_str!("../network/strategy.toml"),
    ),
];

/// Why the network could not be loaded. Each variant names the file and, where it applies,
/// the node and the CPT row (0-based, in file order).
#[derive(Debug, thiserror::Error)]
pub enum NetworkError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{file}: {message}")]
    Syntax { file: String, message: String },
    #[error("{file}: node `{node}`: {message}")]
    Node {
        file: String,
        node: String,
        message: String,
    },
    #[error("{file}: node `{node}`: cpt row {row}: {message}")]
    Row {
        file: String,
        node: String,
        row: usize,
        message: String,
    },
    #[error("network: {message}")]
    Graph { message: String },
}

/// One CPT row as written in the file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CptRow {
    /// One state name per parent, in the node's `parents` order (empty for a root).
    pub given: Vec<String>,
    /// P(node = state | given), in the node's `states` order.
    pub p: Vec<f64>,
}

/// A node as written in the file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NodeDef {
    pub name: String,
    pub description: String,
    pub states: Vec<String>,
    #[serde(default)]
    pub parents: Vec<String>,
    /// Where the numbers come from.
    pub source: String,
    pub cpt: Vec<CptRow>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct NetworkFile {
    node: Vec<NodeDef>,
}

/// A validated node: parents resolved to indices, CPT as a dense table.
#[derive(Debug, Clone, PartialEq)]
pub struct Node {
    pub name: String,
    pub description: String,
    pub states: Vec<String>,
    /// Indices into [`Network::nodes`].
    pub parents: Vec<usize>,
    pub source: String,
    /// The file the node was read from.
    pub file: String,
    /// Row-major: parent configurations (first parent slowest, last fastest) × own states.
    table: Vec<f64>,
}

impl Node {
    pub fn state_index(&self, state: &str) -> Option<usize> {
        self.states.iter().position(|s| s == state)
    }

    pub fn cardinality(&self) -> usize {
        self.states.len()
    }

    /// The whole CPT, row-major (see the field doc).
    pub fn table(&self) -> &[f64] {
        &self.table
    }

    /// P(node | parents) for one parent configuration given as a flat row index.
    pub fn row(&self, row: usize) -> &[f64] {
        let k = self.states.len();
        &self.table[row * k..(row + 1) * k]
    }
}

/// The validated network, nodes in topological order (parents before children).
#[derive(Debug, Clone, PartialEq)]
pub struct Network {
    nodes: Vec<Node>,
    defs: Vec<NodeDef>,
}

impl Network {
    /// The network shipped in `knowledge_base/network/`.
    pub fn embedded() -> Result<Network, NetworkError> {
        Self::from_sources(
            EMBEDDED_FILES
                .iter()
                .map(|(p, t)| ((*p).to_owned(), (*t).to_owned())),
        )
    }

    /// Loads every `*.toml` in `dir` (sorted by name).
    pub fn load_dir(dir: impl AsRef<Path>) -> Result<Network, NetworkError> {
        let dir = dir.as_ref();
        let io = |path: &Path, source| NetworkError::Io {
            path: path.display().to_string(),
            source,
        };
        let mut names = Vec::new();
        for e in std::fs::read_dir(dir).map_err(|e| io(dir, e))? {
            let e = e.map_err(|e| io(dir, e))?;
            let name = e.file_name().to_string_lossy().into_owned();
            if name.ends_with(".toml") {
                names.push(name);
            }
        }
        names.sort();
        let mut files = Vec::new();
        for name in names {
            let p = dir.join(&name);
            let text = std::fs::read_to_string(&p).map_err(|e| io(&p, e))?;
            files.push((format!("network/{name}"), text));
        }
        Self::from_sources(files)
    }

    /// Parses and validates `(file name, TOML text)` pairs.
    pub fn from_sources(
        files: impl IntoIterator<Item = (String, String)>,
    ) -> Result<Network, NetworkError> {
        let mut defs: Vec<(String, NodeDef)> = Vec::new();
        for (file, text) in files {
            let parsed: NetworkFile = toml::from_str(&text).map_err(|e| NetworkError::Syntax {
                file: file.clone(),
                message: e.to_string(),
            })?;
            defs.extend(parsed.node.into_iter().map(|n| (file.clone(), n)));
        }
        Self::from_defs(defs)
    }

    fn from_defs(defs: Vec<(String, NodeDef)>) -> Result<Network, NetworkError> {
        if defs.is_empty() {
            return Err(NetworkError::Graph {
                message: "no nodes".into(),
            });
        }
        let mut by_name: HashMap<&str, usize> = HashMap::new();
        for (i, (file, d)) in defs.iter().enumerate() {
            let node_err = |message: String| NetworkError::Node {
                file: file.clone(),
                node: d.name.clone(),
                message,
            };
            if d.name.is_empty() {
                return Err(node_err("empty name".into()));
            }
            if let Some(first) = by_name.insert(d.name.as_str(), i) {
                return Err(node_err(format!(
                    "duplicate node name (first defined in {})",
                    defs[first].0
                )));
            }
            if d.states.len() < 2 {
                return Err(node_err(format!(
                    "needs at least 2 states, has {}",
                    d.states.len()
                )));
            }
            let mut seen = std::collections::HashSet::new();
            for s in &d.states {
                if s.is_empty() || !seen.insert(s.as_str()) {
                    return Err(node_err(format!("state `{s}` is empty or listed twice")));
                }
            }
        }
        // Resolve parents.
        let mut parents: Vec<Vec<usize>> = Vec::with_capacity(defs.len());
        for (file, d) in &defs {
            let mut ps = Vec::new();
            for p in &d.parents {
                let node_err = |message: String| NetworkError::Node {
                    file: file.clone(),
                    node: d.name.clone(),
                    message,
                };
                let &pi = by_name
                    .get(p.as_str())
                    .ok_or_else(|| node_err(format!("unknown parent `{p}`")))?;
                if p == &d.name {
                    return Err(node_err("is its own parent".into()));
                }
                if ps.contains(&pi) {
                    return Err(node_err(format!("parent `{p}` listed twice")));
                }
                ps.push(pi);
            }
            parents.push(ps);
        }
        // Topological order (Kahn), ties in file order so the result is deterministic.
        let n = defs.len();
        let mut indeg: Vec<usize> = parents.iter().map(Vec::len).collect();
        let mut order = Vec::with_capacity(n);
        let mut done = vec![false; n];
        while order.len() < n {
            let Some(next) = (0..n).find(|&i| !done[i] && indeg[i] == 0) else {
                let cyc: Vec<&str> = (0..n)
                    .filter(|&i| !done[i])
                    .map(|i| defs[i].1.name.as_str())
                    .collect();
                return Err(NetworkError::Graph {
                    message: format!("cycle among nodes {}", cyc.join(", ")),
                });
            };
            done[next] = true;
            order.push(next);
            for (c, ps) in parents.iter().enumerate() {
                if ps.contains(&next) {
                    indeg[c] -= 1;
                }
            }
        }
        let mut new_index = vec![0; n];
        for (pos, &old) in order.iter().enumerate() {
            new_index[old] = pos;
        }
        let mut nodes = Vec::with_capacity(n);
        let mut sorted_defs = Vec::with_capacity(n);
        for &old in &order {
            let (file, d) = &defs[old];
            let parent_defs: Vec<&NodeDef> = parents[old].iter().map(|&p| &defs[p].1).collect();
            let table = build_table(file, d, &parent_defs)?;
            nodes.push(Node {
                name: d.name.clone(),
                description: d.description.clone(),
                states: d.states.clone(),
                parents: parents[old].iter().map(|&p| new_index[p]).collect(),
                source: d.source.clone(),
                file: file.clone(),
                table,
            });
            sorted_defs.push(d.clone());
        }
        Ok(Network {
            nodes,
            defs: sorted_defs,
        })
    }

    /// Nodes in topological order.
    pub fn nodes(&self) -> &[Node] {
        &self.nodes
    }

    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.nodes.iter().position(|n| n.name == name)
    }

    pub fn node(&self, name: &str) -> Option<&Node> {
        self.nodes.iter().find(|n| n.name == name)
    }

    /// The node definitions as read (topological order), e.g. for export to other tools.
    pub fn defs(&self) -> &[NodeDef] {
        &self.defs
    }

    /// The definitions as JSON: `{"nodes": [NodeDef, ...]}` (for the pgmpy cross-check).
    pub fn to_json(&self) -> String {
        let mut m = BTreeMap::new();
        m.insert("nodes", &self.defs);
        serde_json::to_string_pretty(&m).unwrap_or_default()
    }
}

fn build_table(file: &str, d: &NodeDef, parents: &[&NodeDef]) -> Result<Vec<f64>, NetworkError> {
    let k = d.states.len();
    let rows: usize = parents.iter().map(|p| p.states.len()).product();
    let mut table = vec![f64::NAN; rows * k];
    let mut filled = vec![false; rows];
    for (r, row) in d.cpt.iter().enumerate() {
        let err = |message: String| NetworkError::Row {
            file: file.to_owned(),
            node: d.name.clone(),
            row: r,
            message,
        };
        if row.given.len() != parents.len() {
            return Err(err(format!(
                "`given` has {} states, node has {} parents",
                row.given.len(),
                parents.len()
            )));
        }
        let mut flat = 0;
        for (g, p) in row.given.iter().zip(parents) {
            let si = p.states.iter().position(|s| s == g).ok_or_else(|| {
                err(format!(
                    "`{g}` is not a state of parent `{}` ({})",
                    p.name,
                    p.states.join(", ")
                ))
            })?;
            flat = flat * p.states.len() + si;
        }
        if filled[flat] {
            return Err(err(format!(
                "parent combination [{}] given twice",
                row.given.join(", ")
            )));
        }
        if row.p.len() != k {
            return Err(err(format!(
                "`p` has {} values, node has {k} states",
                row.p.len()
            )));
        }
        for (s, v) in d.states.iter().zip(&row.p) {
            if !(v.is_finite() && (0.0..=1.0).contains(v)) {
                return Err(err(format!("P({s}) = {v} is not in [0, 1]")));
            }
        }
        let sum: f64 = row.p.iter().sum();
        if (sum - 1.0).abs() > ROW_SUM_TOLERANCE {
            return Err(err(format!("probabilities sum to {sum}, not 1")));
        }
        filled[flat] = true;
        table[flat * k..(flat + 1) * k].copy_from_slice(&row.p);
    }
    if let Some(missing) = filled.iter().position(|f| !f) {
        // Decode the flat index back to state names for the message.
        let mut rem = missing;
        let mut names = vec![""; parents.len()];
        for (i, p) in parents.iter().enumerate().rev() {
            names[i] = p.states[rem % p.states.len()].as_str();
            rem /= p.states.len();
        }
        return Err(NetworkError::Node {
            file: file.to_owned(),
            node: d.name.clone(),
            message: format!(
                "no cpt row for parent combination [{}] ({} of {rows} rows given)",
                names.join(", "),
                d.cpt.len()
            ),
        });
    }
    Ok(table)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_network_loads_and_every_row_sums_to_one() {
        let net = Network::embedded().unwrap();
        assert!(net.nodes().len() >= 18);
        for node in net.nodes() {
            let rows: usize = node
                .parents
                .iter()
                .map(|&p| net.nodes()[p].cardinality())
                .product();
            assert_eq!(
                node.table().len(),
                rows * node.cardinality(),
                "{}",
                node.name
            );
            for r in 0..rows {
                let sum: f64 = node.row(r).iter().sum();
                assert!(
                    (sum - 1.0).abs() <= ROW_SUM_TOLERANCE,
                    "{} row {r} sums to {sum}",
                    node.name
                );
            }
            // Topological order: parents come first.
            let me = net.index_of(&node.name).unwrap();
            assert!(node.parents.iter().all(|&p| p < me), "{}", node.name);
        }
    }

    #[test]
    fn the_issue_s_nodes_are_present() {
        let net = Network::embedded().unwrap();
        for name in [
            "terrain",
            "vegetation",
            "water_nearby",
            "trails",
            "structures",
            "weather",
            "temperature",
            "daylight",
            "category",
            "age",
            "experience",
            "mobility",
            "mental_state",
            "strategy",
        ] {
            assert!(net.node(name).is_some(), "missing node {name}");
        }
        let s = net.node("strategy").unwrap();
        assert_eq!(
            s.states,
            ["trail", "shelter", "waterways", "contour", "region"]
        );
    }

    fn one(text: &str) -> Result<Network, NetworkError> {
        Network::from_sources([("network/t.toml".to_owned(), text.to_owned())])
    }

    const ROOT: &str = "[[node]]\nname = \"a\"\ndescription = \"\"\nstates = [\"x\", \"y\"]\nsource = \"\"\n[[node.cpt]]\ngiven = []\np = [0.25, 0.75]\n";

    #[test]
    fn bad_row_sum_names_file_node_and_row() {
        let text = format!(
            "{ROOT}[[node]]\nname = \"b\"\ndescription = \"\"\nstates = [\"u\", \"v\"]\nparents = [\"a\"]\nsource = \"\"\n\
             [[node.cpt]]\ngiven = [\"x\"]\np = [0.5, 0.5]\n[[node.cpt]]\ngiven = [\"y\"]\np = [0.5, 0.6]\n"
        );
        let msg = one(&text).unwrap_err().to_string();
        assert!(
            msg.contains("network/t.toml")
                && msg.contains("`b`")
                && msg.contains("row 1")
                && msg.contains("sum"),
            "{msg}"
        );
    }

    #[test]
    fn missing_and_duplicate_rows_and_unknown_states_are_refused() {
        let head = format!(
            "{ROOT}[[node]]\nname = \"b\"\ndescription = \"\"\nstates = [\"u\", \"v\"]\nparents = [\"a\"]\nsource = \"\"\n"
        );
        let missing = format!("{head}[[node.cpt]]\ngiven = [\"x\"]\np = [0.5, 0.5]\n");
        assert!(
            one(&missing)
                .unwrap_err()
                .to_string()
                .contains("no cpt row for parent combination [y]")
        );
        let dup = format!("{missing}[[node.cpt]]\ngiven = [\"x\"]\np = [0.5, 0.5]\n");
        assert!(one(&dup).unwrap_err().to_string().contains("given twice"));
        let unknown = format!("{missing}[[node.cpt]]\ngiven = [\"z\"]\np = [0.5, 0.5]\n");
        assert!(
            one(&unknown)
                .unwrap_err()
                .to_string()
                .contains("`z` is not a state of parent `a`")
        );
        let wrong_len = format!("{missing}[[node.cpt]]\ngiven = [\"y\"]\np = [1.0]\n");
        assert!(one(&wrong_len).unwrap_err().to_string().contains("row 1"));
        let negative = format!("{missing}[[node.cpt]]\ngiven = [\"y\"]\np = [1.5, -0.5]\n");
        assert!(
            one(&negative)
                .unwrap_err()
                .to_string()
                .contains("not in [0, 1]")
        );
    }

    #[test]
    fn cycles_and_unknown_parents_are_refused() {
        let cyc = "[[node]]\nname = \"a\"\ndescription = \"\"\nstates = [\"x\", \"y\"]\nparents = [\"b\"]\nsource = \"\"\n\
                   [[node.cpt]]\ngiven = [\"u\"]\np = [0.5, 0.5]\n[[node.cpt]]\ngiven = [\"v\"]\np = [0.5, 0.5]\n\
                   [[node]]\nname = \"b\"\ndescription = \"\"\nstates = [\"u\", \"v\"]\nparents = [\"a\"]\nsource = \"\"\n\
                   [[node.cpt]]\ngiven = [\"x\"]\np = [0.5, 0.5]\n[[node.cpt]]\ngiven = [\"y\"]\np = [0.5, 0.5]\n";
        assert!(one(cyc).unwrap_err().to_string().contains("cycle"));
        let unknown = ROOT.replace("source = \"\"", "parents = [\"ghost\"]\nsource = \"\"");
        assert!(
            one(&unknown)
                .unwrap_err()
                .to_string()
                .contains("unknown parent `ghost`")
        );
    }

    #[test]
    fn load_dir_reads_the_shipped_files() {
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/network");
        let from_disk = Network::load_dir(dir).unwrap();
        let embedded = Network::embedded().unwrap();
        assert_eq!(from_disk.nodes().len(), embedded.nodes().len());
    }
}
