//! Okapi BM25 over guidance entries (Robertson & Zaragoza, "The Probabilistic Relevance
//! Framework: BM25 and Beyond", 2009), with English Snowball stemming.

use std::collections::HashMap;

use rust_stemmers::{Algorithm, Stemmer};

/// Words too common to carry meaning in SAR guidance queries.
const STOPWORDS: &[&str] = &[
    "a", "an", "and", "are", "as", "at", "be", "been", "but", "by", "can", "do", "does", "for",
    "from", "has", "have", "if", "in", "into", "is", "it", "its", "may", "near", "of", "on", "or",
    "so", "such", "than", "that", "the", "their", "them", "then", "there", "these", "they", "this",
    "to", "was", "were", "when", "where", "which", "while", "who", "will", "with", "within",
];

/// Splits text into lowercase stemmed terms, dropping stopwords.
pub(crate) struct Analyzer {
    stemmer: Stemmer,
}

impl Analyzer {
    pub(crate) fn new() -> Self {
        Analyzer {
            stemmer: Stemmer::create(Algorithm::English),
        }
    }

    pub(crate) fn terms(&self, text: &str) -> Vec<String> {
        text.split(|c: char| !c.is_alphanumeric())
            .filter(|w| !w.is_empty())
            .map(str::to_lowercase)
            .filter(|w| !STOPWORDS.contains(&w.as_str()))
            .map(|w| self.stemmer.stem(&w).into_owned())
            .collect()
    }
}

/// An inverted index over documents `0..n`.
pub(crate) struct Bm25Index {
    k1: f64,
    b: f64,
    avg_len: f64,
    doc_len: Vec<f64>,
    /// term → (document, term frequency)
    postings: HashMap<String, Vec<(usize, u32)>>,
    analyzer: Analyzer,
}

impl Bm25Index {
    pub(crate) fn new(docs: &[String], k1: f64, b: f64) -> Self {
        let analyzer = Analyzer::new();
        let mut postings: HashMap<String, Vec<(usize, u32)>> = HashMap::new();
        let mut doc_len = Vec::with_capacity(docs.len());
        for (i, d) in docs.iter().enumerate() {
            let terms = analyzer.terms(d);
            doc_len.push(terms.len() as f64);
            let mut tf: HashMap<String, u32> = HashMap::new();
            for t in terms {
                *tf.entry(t).or_default() += 1;
            }
            for (t, n) in tf {
                postings.entry(t).or_default().push((i, n));
            }
        }
        let avg_len = if doc_len.is_empty() {
            1.0
        } else {
            doc_len.iter().sum::<f64>() / doc_len.len() as f64
        };
        Bm25Index {
            k1,
            b,
            avg_len: avg_len.max(1.0),
            doc_len,
            postings,
            analyzer,
        }
    }

    /// BM25 score of every document; documents sharing no term with the query score 0.
    pub(crate) fn scores(&self, query: &str) -> Vec<f64> {
        let n = self.doc_len.len() as f64;
        let mut scores = vec![0.0; self.doc_len.len()];
        let mut terms = self.analyzer.terms(query);
        terms.sort();
        terms.dedup();
        for t in terms {
            let Some(post) = self.postings.get(&t) else {
                continue;
            };
            let df = post.len() as f64;
            let idf = (1.0 + (n - df + 0.5) / (df + 0.5)).ln();
            for &(doc, tf) in post {
                let tf = f64::from(tf);
                let norm = self.k1 * (1.0 - self.b + self.b * self.doc_len[doc] / self.avg_len);
                scores[doc] += idf * tf * (self.k1 + 1.0) / (tf + norm);
            }
        }
        scores
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stems_and_drops_stopwords() {
        let a = Analyzer::new();
        assert_eq!(
            a.terms("The hats floating in the lakes"),
            vec!["hat", "float", "lake"]
        );
    }

    #[test]
    fn rarer_terms_weigh_more_and_length_normalises() {
        let docs = vec![
            "search the water and the shoreline".to_owned(),
            "search the trail downhill".to_owned(),
            "search search search the region around the point".to_owned(),
        ];
        let idx = Bm25Index::new(&docs, 1.2, 0.75);
        let s = idx.scores("shoreline search");
        assert!(s[0] > s[1] && s[0] > s[2], "{s:?}");
        let s = idx.scores("kayak");
        assert!(s.iter().all(|&x| x == 0.0));
    }
}
