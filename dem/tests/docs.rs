//! The documents' copies of the field table are this build's: README's "Scene fields" table
//! and docs/service.md's list of knobs are generated blocks (`dem fields --markdown`), and a
//! field added, renamed or re-documented without `dem fields --refresh README.md
//! docs/service.md` fails here.

use std::path::Path;

use dem::fields::markdown::{markers, refresh, BLOCKS};

#[test]
fn the_generated_blocks_of_readme_and_service_md_are_current() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut found = Vec::new();
    for doc in ["README.md", "docs/service.md"] {
        let text = std::fs::read_to_string(root.join(doc)).expect("the document");
        let (_, stale) = refresh(&text);
        assert!(
            stale.is_empty(),
            "{doc}: the blocks {stale:?} are stale; run `dem fields --refresh README.md docs/service.md`"
        );
        found.extend(BLOCKS.iter().filter(|b| text.contains(&markers(b).0)));
    }
    // Each block stands in one of the documents at least.
    for b in BLOCKS {
        assert!(found.contains(b), "no document holds the block `{b}`");
    }
}
