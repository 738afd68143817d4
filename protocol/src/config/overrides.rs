//! `--set key=value` overrides, applied to the TOML document before it is parsed, so
//! that they are validated exactly like the file.

use super::ConfigError;

/// Applies one `dotted.key=value` to the document; the value is read as TOML
/// (`0.5`, `true`, `[1, 2]`, `"text"`) or, failing that, as a bare string.
pub(super) fn apply_override(
    doc: &mut toml_edit::DocumentMut,
    arg: &str,
) -> Result<(), ConfigError> {
    let err = |message: &str| ConfigError::Override {
        arg: arg.to_string(),
        message: message.to_string(),
    };
    let (key, raw) = arg.split_once('=').ok_or_else(|| err("no '='"))?;
    let path: Vec<&str> = key.trim().split('.').collect();
    if path.iter().any(|p| p.is_empty()) {
        return Err(err("empty key segment"));
    }
    let raw = raw.trim();
    let value: toml_edit::Value = raw.parse().unwrap_or_else(|_| toml_edit::Value::from(raw));
    let (last, parents) = path
        .split_last()
        .expect("split yields one segment at least");
    let mut table = doc.as_table_mut();
    for part in parents {
        let entry = table
            .entry(part)
            .or_insert_with(|| toml_edit::Item::Table(toml_edit::Table::new()));
        table = entry
            .as_table_mut()
            .ok_or_else(|| err(&format!("'{part}' is not a table")))?;
    }
    table.insert(last, toml_edit::Item::Value(value));
    Ok(())
}

/// The line of `text` a parse error's span starts in, trimmed (None if empty).
pub(super) fn offending_line(text: &str, span: Option<std::ops::Range<usize>>) -> Option<String> {
    let start = span?.start.min(text.len());
    let begin = text[..start].rfind('\n').map_or(0, |i| i + 1);
    let line = text[begin..].lines().next().unwrap_or("").trim();
    (!line.is_empty()).then(|| line.to_string())
}
