//! The field table written for people: README's "Scene fields" table and docs/service.md's
//! lists are these functions' output (`dem fields --markdown`), and `dem/tests/docs.rs`
//! fails when a document holds an older copy.

use super::{ValueType, SCENE_FIELDS};

/// The marker lines around a generated block in a Markdown document: the block between
/// `<!-- begin: NAME -->` and `<!-- end: NAME -->` is `NAME`'s output.
pub fn markers(name: &str) -> (String, String) {
    (
        format!("<!-- begin: {name} -->"),
        format!("<!-- end: {name} -->"),
    )
}

/// The scene fields as a Markdown table: field, unit, default, range, meaning.
pub fn scene_table() -> String {
    let mut out =
        String::from("| field | unit | default | range | meaning |\n|---|---|---|---|---|\n");
    for f in SCENE_FIELDS {
        let default = match (f.value_type, f.default) {
            (_, None) => "unset".to_string(),
            (ValueType::Bool, Some(x)) => (x != 0.0).to_string(),
            (_, Some(x)) => super::declare::bound(x),
        };
        let range = match (f.range, f.value_type) {
            (Some(r), _) => r.describe("-"),
            (None, ValueType::Bool) => "true, false".to_string(),
            (None, ValueType::Integer) => format!("[0, {}]", crate::scene::MAX_SEED),
            (None, _) => "any".to_string(),
        };
        let roles: Vec<&str> = [
            (f.packing, "packing"),
            (f.knob.is_some(), "fidelity knob"),
            (!f.fit_group, "varies within a fit group"),
        ]
        .iter()
        .filter(|(on, _)| *on)
        .map(|(_, r)| *r)
        .collect();
        let roles = if roles.is_empty() {
            String::new()
        } else {
            format!(" ({})", roles.join(", "))
        };
        out.push_str(&format!(
            "| `{}` | {} | {} | {} | {}{} |\n",
            f.name,
            f.unit,
            default,
            range,
            f.doc.replace('|', "\\|"),
            roles
        ));
    }
    out
}

/// The fidelity knobs, as a sentence's list: "`dt_fraction`, `youngs_modulus`, ...".
pub fn knob_list() -> String {
    let names: Vec<String> = SCENE_FIELDS
        .iter()
        .filter(|f| f.knob.is_some())
        .map(|f| format!("`{}`", f.name))
        .collect();
    names.join(", ")
}

/// The block called `name` (`scene-fields` or `knobs`), as it stands between its markers.
pub fn block(name: &str) -> Option<String> {
    match name {
        "scene-fields" => Some(scene_table()),
        "knobs" => Some(knob_list()),
        _ => None,
    }
}

/// The names of the generated blocks.
pub const BLOCKS: &[&str] = &["scene-fields", "knobs"];

/// `text` with every generated block replaced by this build's, and the names of the blocks
/// that were stale (empty when the document is up to date).
pub fn refresh(text: &str) -> (String, Vec<&'static str>) {
    let mut out = text.to_string();
    let mut stale = Vec::new();
    for name in BLOCKS {
        let (begin, end) = markers(name);
        let Some(body) = block(name) else { continue };
        let mut from = 0;
        while let Some(b) = out[from..].find(&begin).map(|i| i + from + begin.len()) {
            let Some(e) = out[b..].find(&end).map(|i| i + b) else {
                break;
            };
            let inline = !out[b..e].starts_with('\n');
            let want = if inline {
                body.clone()
            } else {
                format!("\n{body}")
            };
            if out[b..e] != want {
                stale.push(*name);
                out.replace_range(b..e, &want);
            }
            from = b + want.len() + end.len();
        }
    }
    (out, stale)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_has_a_row_per_field_and_refresh_mends_a_stale_block() {
        let table = scene_table();
        assert_eq!(table.lines().count(), 2 + SCENE_FIELDS.len());
        assert!(table.contains("| `youngs_modulus` | mg/d^2 | 1e4 | [100, 1e8] |"));
        let (begin, end) = markers("knobs");
        let doc = format!("One per knob ({begin}`old`{end}).\n");
        let (fresh, stale) = refresh(&doc);
        assert_eq!(stale, vec!["knobs"]);
        assert_eq!(
            fresh,
            format!("One per knob ({begin}{}{end}).\n", knob_list())
        );
        assert_eq!(refresh(&fresh).1, Vec::<&str>::new());
    }
}
