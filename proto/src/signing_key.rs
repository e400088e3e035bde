//! The contents of a MAVLink 2 signing key file, parsed in one place for the agent
//! (`cairn_onboard::signing`) and the simulator (`cairn_sim::signing`): exactly 32 bytes, or
//! 64 hex digits. Only the bytes are parsed here; reading the file (and refusing one that
//! others may read) and the MAVLink signing itself stay in those crates.

/// A key file's contents that are neither 32 bytes nor 64 hex digits.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{len} bytes: neither 32 bytes nor 64 hex digits")]
pub struct KeyParseError {
    /// The length of the contents, in bytes.
    pub len: usize,
}

/// A key file's contents: exactly 32 bytes, or 64 hex digits (surrounding whitespace
/// ignored).
pub fn parse_key(bytes: &[u8]) -> Result<[u8; 32], KeyParseError> {
    if let Ok(k) = <[u8; 32]>::try_from(bytes) {
        return Ok(k);
    }
    let bad = KeyParseError { len: bytes.len() };
    let text = std::str::from_utf8(bytes).map_err(|_| bad.clone())?.trim();
    if text.len() != 64 {
        return Err(bad);
    }
    let digit = |b: u8| char::from(b).to_digit(16).ok_or(bad.clone());
    let mut k = [0u8; 32];
    for (b, pair) in k.iter_mut().zip(text.as_bytes().chunks_exact(2)) {
        // Two hex digits: at most 0xff.
        *b = (digit(pair[0])? * 16 + digit(pair[1])?) as u8;
    }
    Ok(k)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn anything_but_32_bytes_or_64_hex_digits_is_refused_with_its_length() {
        // (32 bytes and 64 hex digits are accepted: the agent's and the simulator's tests.)
        assert_eq!(
            parse_key("Ab".repeat(32).as_bytes()),
            Ok([0xab; 32]),
            "upper case too"
        );
        assert_eq!(parse_key(b"short"), Err(KeyParseError { len: 5 }));
        assert_eq!(
            parse_key(b"short").map_err(|e| e.to_string()),
            Err("5 bytes: neither 32 bytes nor 64 hex digits".to_owned())
        );
        // 64 characters, one not a hex digit; 64 bytes that are not UTF-8.
        let mut almost = "ab".repeat(32);
        almost.replace_range(63.., "g");
        assert!(parse_key(almost.as_bytes()).is_err());
        assert!(parse_key(&[0xff; 64]).is_err());
        // A multi-byte character does not slice a digit pair in two.
        assert!(parse_key(format!("é{}", "a".repeat(62)).as_bytes()).is_err());
    }
}
