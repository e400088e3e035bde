//! Exact inference by variable elimination over the knowledge base's discrete Bayesian
//! network (Koller & Friedman, *Probabilistic Graphical Models*, 2009, ch. 9).

use cairn_kb::network::Network;

/// Observed states: `(node index, state index)`.
pub type Observations = [(usize, usize)];

/// A factor over discrete variables, values row-major with the last variable fastest.
#[derive(Debug, Clone)]
struct Factor {
    vars: Vec<usize>,
    card: Vec<usize>,
    values: Vec<f64>,
}

impl Factor {
    fn strides(&self) -> Vec<usize> {
        let mut s = vec![1; self.vars.len()];
        for i in (0..self.vars.len().saturating_sub(1)).rev() {
            s[i] = s[i + 1] * self.card[i + 1];
        }
        s
    }

    fn stride_of(&self, var: usize, strides: &[usize]) -> usize {
        self.vars
            .iter()
            .position(|&v| v == var)
            .map_or(0, |i| strides[i])
    }

    /// Pointwise product over the union of the variables.
    fn product(&self, other: &Factor) -> Factor {
        let mut vars = self.vars.clone();
        let mut card = self.card.clone();
        for (v, c) in other.vars.iter().zip(&other.card) {
            if !vars.contains(v) {
                vars.push(*v);
                card.push(*c);
            }
        }
        let size: usize = card.iter().product();
        let (sa, sb) = (self.strides(), other.strides());
        let step_a: Vec<usize> = vars.iter().map(|&v| self.stride_of(v, &sa)).collect();
        let step_b: Vec<usize> = vars.iter().map(|&v| other.stride_of(v, &sb)).collect();
        let mut values = Vec::with_capacity(size);
        let mut idx = vec![0usize; vars.len()];
        let (mut ia, mut ib) = (0usize, 0usize);
        for _ in 0..size {
            values.push(self.values[ia] * other.values[ib]);
            // Odometer increment, last variable fastest.
            for d in (0..vars.len()).rev() {
                idx[d] += 1;
                ia += step_a[d];
                ib += step_b[d];
                if idx[d] < card[d] {
                    break;
                }
                ia -= step_a[d] * card[d];
                ib -= step_b[d] * card[d];
                idx[d] = 0;
            }
        }
        Factor { vars, card, values }
    }

    /// Sums `var` out.
    fn marginalize(&self, var: usize) -> Factor {
        let Some(pos) = self.vars.iter().position(|&v| v == var) else {
            return self.clone();
        };
        let strides = self.strides();
        let k = self.card[pos];
        let inner = strides[pos];
        let outer = self.values.len() / (k * inner);
        let mut values = vec![0.0; outer * inner];
        for o in 0..outer {
            for s in 0..k {
                let base = (o * k + s) * inner;
                for i in 0..inner {
                    values[o * inner + i] += self.values[base + i];
                }
            }
        }
        let mut vars = self.vars.clone();
        let mut card = self.card.clone();
        vars.remove(pos);
        card.remove(pos);
        Factor { vars, card, values }
    }

    /// Fixes `var` to `state` and drops it.
    fn reduce(&self, var: usize, state: usize) -> Factor {
        let Some(pos) = self.vars.iter().position(|&v| v == var) else {
            return self.clone();
        };
        let strides = self.strides();
        let k = self.card[pos];
        let inner = strides[pos];
        let outer = self.values.len() / (k * inner);
        let mut values = Vec::with_capacity(outer * inner);
        for o in 0..outer {
            let base = (o * k + state) * inner;
            values.extend_from_slice(&self.values[base..base + inner]);
        }
        let mut vars = self.vars.clone();
        let mut card = self.card.clone();
        vars.remove(pos);
        card.remove(pos);
        Factor { vars, card, values }
    }
}

/// Why a query has no answer.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InferenceError {
    #[error("the evidence has probability zero under the network")]
    ImpossibleEvidence,
    #[error("node index {0} or its state is out of range")]
    BadIndex(usize),
}

/// P(query | observations) by variable elimination. Barren nodes (unobserved, with no
/// observed or queried descendant) are pruned first; the elimination order is greedy
/// min-weight.
pub fn posterior(
    net: &Network,
    query: usize,
    obs: &Observations,
) -> Result<Vec<f64>, InferenceError> {
    let nodes = net.nodes();
    let n = nodes.len();
    if query >= n {
        return Err(InferenceError::BadIndex(query));
    }
    let mut observed: Vec<Option<usize>> = vec![None; n];
    for &(v, s) in obs {
        if v >= n || s >= nodes[v].cardinality() {
            return Err(InferenceError::BadIndex(v));
        }
        observed[v] = Some(s);
    }
    // Relevant nodes: the query, the observed ones, and their ancestors.
    let mut relevant = vec![false; n];
    let mut stack: Vec<usize> = std::iter::once(query)
        .chain(obs.iter().map(|o| o.0))
        .collect();
    while let Some(v) = stack.pop() {
        if !relevant[v] {
            relevant[v] = true;
            stack.extend(nodes[v].parents.iter().copied());
        }
    }
    // Factors: each relevant CPT, reduced by the evidence.
    let mut factors: Vec<Factor> = Vec::new();
    for (i, node) in nodes.iter().enumerate() {
        if !relevant[i] {
            continue;
        }
        let mut vars = node.parents.clone();
        vars.push(i);
        let card = vars.iter().map(|&v| nodes[v].cardinality()).collect();
        let mut f = Factor {
            vars,
            card,
            values: node.table().to_vec(),
        };
        for (v, s) in f
            .vars
            .clone()
            .into_iter()
            .filter_map(|v| observed[v].map(|s| (v, s)))
        {
            f = f.reduce(v, s);
        }
        factors.push(f);
    }
    // Eliminate hidden variables, cheapest first.
    let mut hidden: Vec<usize> = (0..n)
        .filter(|&v| relevant[v] && v != query && observed[v].is_none())
        .collect();
    while !hidden.is_empty() {
        let (pick, _) = hidden
            .iter()
            .enumerate()
            .map(|(hi, &v)| {
                let mut scope: Vec<(usize, usize)> = Vec::new();
                for f in factors.iter().filter(|f| f.vars.contains(&v)) {
                    for (&u, &c) in f.vars.iter().zip(&f.card) {
                        if !scope.iter().any(|s| s.0 == u) {
                            scope.push((u, c));
                        }
                    }
                }
                (hi, scope.iter().map(|s| s.1).product::<usize>())
            })
            .min_by_key(|&(_, w)| w)
            .unwrap_or((0, 0));
        let v = hidden.swap_remove(pick);
        let (with, without): (Vec<Factor>, Vec<Factor>) =
            factors.into_iter().partition(|f| f.vars.contains(&v));
        factors = without;
        if let Some(first) = with.first() {
            let prod = with[1..]
                .iter()
                .fold(first.clone(), |acc, f| acc.product(f));
            factors.push(prod.marginalize(v));
        }
    }
    let k = nodes[query].cardinality();
    let mut result = vec![1.0; k];
    let mut scalar = 1.0;
    for f in &factors {
        match f.vars.as_slice() {
            [] => scalar *= f.values[0],
            [v] if *v == query => {
                for (r, x) in result.iter_mut().zip(&f.values) {
                    *r *= x;
                }
            }
            _ => {
                // Cannot happen after eliminating all but the query; fold it in exactly anyway.
                let mut g = f.clone();
                for u in f.vars.clone().into_iter().filter(|&u| u != query) {
                    g = g.marginalize(u);
                }
                for (r, x) in result.iter_mut().zip(&g.values) {
                    *r *= x;
                }
            }
        }
    }
    if let Some(s) = observed[query] {
        result = (0..k).map(|i| if i == s { 1.0 } else { 0.0 }).collect();
        return Ok(result);
    }
    let z: f64 = result.iter().sum::<f64>() * scalar;
    if !(z.is_finite() && z > 0.0) {
        return Err(InferenceError::ImpossibleEvidence);
    }
    let norm: f64 = result.iter().sum();
    Ok(result.into_iter().map(|x| x / norm).collect())
}

/// P(query | observations) by brute-force enumeration of the joint (for tests only: it is
/// exponential in the number of nodes).
#[cfg(test)]
pub fn posterior_by_enumeration(net: &Network, query: usize, obs: &Observations) -> Vec<f64> {
    let nodes = net.nodes();
    let n = nodes.len();
    let mut assignment = vec![0usize; n];
    let mut result = vec![0.0; nodes[query].cardinality()];
    fn rec(
        net: &Network,
        i: usize,
        a: &mut Vec<usize>,
        p: f64,
        q: usize,
        obs: &Observations,
        out: &mut [f64],
    ) {
        let nodes = net.nodes();
        if i == nodes.len() {
            out[a[q]] += p;
            return;
        }
        let node = &nodes[i];
        let row = node
            .parents
            .iter()
            .fold(0, |acc, &pa| acc * nodes[pa].cardinality() + a[pa]);
        let probs = node.row(row);
        let fixed = obs.iter().find(|o| o.0 == i).map(|o| o.1);
        for (s, &ps) in probs.iter().enumerate() {
            if fixed.is_some_and(|f| f != s) {
                continue;
            }
            a[i] = s;
            rec(net, i + 1, a, p * ps, q, obs, out);
        }
    }
    rec(net, 0, &mut assignment, 1.0, query, obs, &mut result);
    let z: f64 = result.iter().sum();
    result.into_iter().map(|x| x / z).collect()
}
