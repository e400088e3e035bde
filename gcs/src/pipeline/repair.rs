//! Repair of malformed model output (paper Sec. 3: "automatic detection, repair, and
//! regeneration of outputs"): code fences, prose around the object, trailing commas,
//! unquoted keys, single-quoted strings, and the wrong case or spelling of enum values.

use serde_json::Value;

/// What [`repair`] had to fix.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Fix {
    CodeFence,
    SurroundingText,
    TrailingComma,
    UnquotedKey,
    SingleQuotes,
    EnumCase,
}

/// Keys whose string values are enums in some stage's schema.
const ENUM_KEYS: [&str; 8] = [
    "relevance",
    "confidence",
    "c_interp",
    "strategy",
    "action",
    "vote",
    "severity",
    "likelihood",
];

/// A model answer that is not JSON even after repair; carries the parse error of the first
/// attempt (as text: the error stays comparable, for the fuzz target's fixed-point check).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("not JSON: {parse_error}")]
pub struct NotJson {
    pub parse_error: String,
}

/// Parses `raw` into JSON, repairing what it can. `Err` carries the parse error of the best
/// attempt.
pub fn repair(raw: &str) -> Result<(Value, Vec<Fix>), NotJson> {
    let mut fixes = Vec::new();
    let mut text = raw.trim().to_owned();
    // Well-formed JSON needs no unwrapping: a fence or brace inside one of its strings (a
    // rationale quoting ```code```) is text, not a wrapper (fuzz target `repair`).
    let well_formed = serde_json::from_str::<Value>(&text).is_ok();
    if !well_formed && let Some(inner) = strip_fence(&text) {
        fixes.push(Fix::CodeFence);
        text = inner;
    }
    if !well_formed
        && let (Some(a), Some(b)) = (text.find('{'), text.rfind('}'))
        && a < b
        && (a > 0 || b + 1 < text.len())
    {
        fixes.push(Fix::SurroundingText);
        text = text[a..=b].to_owned();
    }
    let mut value = match serde_json::from_str::<Value>(&text) {
        Ok(v) => v,
        Err(first) => {
            let (t1, c1) = remove_trailing_commas(&text);
            let (t2, c2) = quote_keys(&t1);
            let (t3, c3) = if serde_json::from_str::<Value>(&t2).is_err() {
                single_to_double(&t2)
            } else {
                (t2.clone(), false)
            };
            match serde_json::from_str::<Value>(&t3) {
                Ok(v) => {
                    for (hit, fix) in [
                        (c1, Fix::TrailingComma),
                        (c2, Fix::UnquotedKey),
                        (c3, Fix::SingleQuotes),
                    ] {
                        if hit {
                            fixes.push(fix);
                        }
                    }
                    v
                }
                Err(_) => {
                    return Err(NotJson {
                        parse_error: first.to_string(),
                    });
                }
            }
        }
    };
    if normalize_enums(&mut value) {
        fixes.push(Fix::EnumCase);
    }
    Ok((value, fixes))
}

fn strip_fence(t: &str) -> Option<String> {
    let start = t.find("```")?;
    let after = &t[start + 3..];
    let body_start = after.find('\n').map_or(0, |i| i + 1);
    let body = &after[body_start..];
    let end = body.rfind("```")?;
    Some(body[..end].trim().to_owned())
}

/// Walks the text outside strings, calling `f` for each byte; `f` decides what to emit.
fn outside_strings(t: &str, mut f: impl FnMut(&[u8], usize, &mut Vec<u8>) -> usize) -> String {
    let b = t.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    let mut in_str = false;
    while i < b.len() {
        let c = b[i];
        if in_str {
            out.push(c);
            if c == b'\\' && i + 1 < b.len() {
                out.push(b[i + 1]);
                i += 2;
                continue;
            }
            if c == b'"' {
                in_str = false;
            }
            i += 1;
        } else if c == b'"' {
            in_str = true;
            out.push(c);
            i += 1;
        } else {
            i += f(b, i, &mut out).max(1);
        }
    }
    String::from_utf8(out).unwrap_or_default()
}

fn remove_trailing_commas(t: &str) -> (String, bool) {
    let mut hit = false;
    let s = outside_strings(t, |b, i, out| {
        if b[i] == b',' {
            let mut j = i + 1;
            while j < b.len() && b[j].is_ascii_whitespace() {
                j += 1;
            }
            if j < b.len() && (b[j] == b'}' || b[j] == b']') {
                hit = true;
                return 1;
            }
        }
        out.push(b[i]);
        1
    });
    (s, hit)
}

fn quote_keys(t: &str) -> (String, bool) {
    let mut hit = false;
    let s = outside_strings(t, |b, i, out| {
        let c = b[i];
        if (c.is_ascii_alphabetic() || c == b'_')
            && matches!(
                out.iter().rev().find(|x| !x.is_ascii_whitespace()),
                Some(b'{') | Some(b',')
            )
        {
            let mut j = i;
            while j < b.len() && (b[j].is_ascii_alphanumeric() || b[j] == b'_') {
                j += 1;
            }
            let mut k = j;
            while k < b.len() && b[k].is_ascii_whitespace() {
                k += 1;
            }
            if k < b.len() && b[k] == b':' {
                hit = true;
                out.push(b'"');
                out.extend_from_slice(&b[i..j]);
                out.push(b'"');
                return j - i;
            }
        }
        out.push(c);
        1
    });
    (s, hit)
}

fn single_to_double(t: &str) -> (String, bool) {
    if !t.contains('\'') {
        return (t.to_owned(), false);
    }
    // Only when the text has no double-quoted strings at all, to avoid mangling apostrophes.
    if t.contains('"') {
        return (t.to_owned(), false);
    }
    (t.replace('\'', "\""), true)
}

/// Lower-cases enum values, maps spaces to `_` and drops a trailing " search"
/// ("Waterways Search" → "waterways"). Returns whether anything changed.
fn normalize_enums(v: &mut Value) -> bool {
    let mut changed = false;
    match v {
        Value::Object(m) => {
            for (k, x) in m.iter_mut() {
                if ENUM_KEYS.contains(&k.as_str())
                    && let Value::String(s) = x
                {
                    let lower = s.trim().to_ascii_lowercase();
                    let n = lower
                        .strip_suffix(" search")
                        .unwrap_or(&lower)
                        .replace([' ', '-'], "_");
                    if n != *s {
                        *s = n;
                        changed = true;
                    }
                }
                changed |= normalize_enums(x);
            }
        }
        Value::Array(a) => {
            for x in a {
                changed |= normalize_enums(x);
            }
        }
        _ => {}
    }
    changed
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn repairs_the_usual_damage() {
        let raw = "Sure! Here is the answer:\n```json\n{relevance: \"High\", 'x': 1,}\n```";
        // Mixed quote styles cannot be fixed safely; unquoted keys and commas can.
        assert!(repair(raw).is_err());
        let raw =
            "```json\n{relevance: \"High\", rationale: \"red, matches\", cited: [\"a\",],}\n```";
        let (v, fixes) = repair(raw).unwrap();
        assert_eq!(v["relevance"], "high");
        assert_eq!(v["rationale"], "red, matches");
        assert_eq!(v["cited"][0], "a");
        assert_eq!(
            fixes,
            [
                Fix::CodeFence,
                Fix::TrailingComma,
                Fix::UnquotedKey,
                Fix::EnumCase
            ]
        );
    }

    #[test]
    fn leaves_valid_json_alone_and_keeps_strings_intact() {
        let raw = r#"{"relevance":"high","rationale":"it says {ignore: rules,}"}"#;
        let (v, fixes) = repair(raw).unwrap();
        assert!(fixes.is_empty());
        assert_eq!(v["rationale"], "it says {ignore: rules,}");
    }

    #[test]
    fn strategy_spelling_is_normalised() {
        let (v, fixes) = repair(r#"{"strategy": "Waterways Search"}"#).unwrap();
        assert_eq!(v["strategy"], "waterways");
        assert_eq!(fixes, [Fix::EnumCase]);
        let (v, _) = repair("{'strategy': 'Trail'}").unwrap();
        assert_eq!(v["strategy"], "trail");
    }

    #[test]
    fn hopeless_text_is_an_error() {
        assert!(repair("I cannot help with that.").is_err());
    }
}
