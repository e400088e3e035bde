//! Property: any untrusted text renders as exactly one quoted block whose JSON string decodes
//! back to the text, so it can neither close the block nor add placeholders or instructions
//! outside it (DESIGN.md principle 4).

// Tests may unwrap: a panic is a failure with its message.
#![allow(clippy::unwrap_used)]

use cairn_kb::{PromptVars, Template};
use proptest::prelude::*;

proptest! {
    #[test]
    fn untrusted_text_round_trips_inside_one_block(text in any::<String>(), tail in "[a-z ]{0,12}") {
        let t = Template::parse("p", "before {{d}} middle {{x}} after").unwrap();
        let vars = PromptVars::new().untrusted("d", text.clone()).trusted("x", tail.clone());
        let out = t.render(&vars).unwrap();
        let open = "<untrusted_data name=\"d\">";
        prop_assert_eq!(out.matches(open).count(), 1);
        prop_assert_eq!(out.matches("</untrusted_data>").count(), 1);
        let start = out.find(open).unwrap() + open.len();
        let end = out.find("</untrusted_data>").unwrap();
        let decoded: String = serde_json::from_str(&out[start..end]).unwrap();
        prop_assert_eq!(decoded, text);
        prop_assert!(!out[start..end].contains('\n') && !out[start..end].contains('<'));
        let suffix = format!(" middle {tail} after");
        prop_assert!(out.starts_with("before ") && out.ends_with(&suffix));
    }
}
