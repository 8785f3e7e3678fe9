//! JSON reading with errors that name the field: `at reward.members: invalid type: string
//! "5", expected usize at line 6 column 20`, where serde_json alone gives only the line and
//! column. Every reader of a JSON file a user writes or edits goes through [`from_str`].

use serde::de::DeserializeOwned;

/// Parses `text` as `T`; the error names the path of the offending field when there is one.
pub fn from_str<T: DeserializeOwned>(text: &str) -> std::result::Result<T, String> {
    let mut de = serde_json::Deserializer::from_str(text);
    match serde_path_to_error::deserialize(&mut de) {
        Ok(v) => de
            .end()
            .map(|()| v)
            .map_err(|e| format!("after the value: {e}")),
        Err(e) => Err(describe(e)),
    }
}

/// `at <field path>: <serde's message>` (just the message at the top level).
fn describe(e: serde_path_to_error::Error<serde_json::Error>) -> String {
    let path = e.path().to_string();
    let inner = e.into_inner();
    if path.is_empty() || path == "." {
        inner.to_string()
    } else {
        format!("at {path}: {inner}")
    }
}

/// Converts an already-parsed `value` to `T`, naming the offending field as [`from_str`].
pub fn from_value<T: DeserializeOwned>(value: serde_json::Value) -> std::result::Result<T, String> {
    serde_path_to_error::deserialize(value).map_err(describe)
}

#[cfg(test)]
mod tests {
    #[derive(Debug, serde::Deserialize)]
    #[allow(dead_code)]
    struct Outer {
        reward: Inner,
    }
    #[derive(Debug, serde::Deserialize)]
    #[allow(dead_code)]
    struct Inner {
        members: usize,
    }

    #[test]
    fn errors_name_the_field() {
        let e = super::from_str::<Outer>("{\"reward\": {\"members\": \"5\"}}").unwrap_err();
        assert!(
            e.starts_with("at reward.members: invalid type: string"),
            "{e}"
        );
        assert!(e.contains("line 1 column"), "{e}");
        let e = super::from_str::<Outer>("{\"reward\": {\"members\": 5}} x").unwrap_err();
        assert!(e.contains("trailing"), "{e}");
        assert_eq!(
            super::from_str::<Outer>("{\"reward\": {\"members\": 5}}")
                .unwrap()
                .reward
                .members,
            5
        );
    }
}
