//! Renders the depth study as markdown.

use super::StudyData;

/// The whole of docs/validation/depth.md.
pub fn markdown(d: &StudyData) -> String {
    format!("{} runs, {} waves\n", d.runs.len(), d.waves.len())
}
