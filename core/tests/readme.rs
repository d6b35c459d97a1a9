//! The top-level README's "Embedding the core" example is the crate documentation's
//! (core/README.md, compiled and run as a doctest), character for character.

fn rust_blocks(markdown: &str) -> Vec<&str> {
    markdown
        .split("```rust\n")
        .skip(1)
        .filter_map(|rest| rest.split_once("```\n").map(|(block, _)| block))
        .collect()
}

#[test]
fn top_level_readme_embeds_the_compiled_example() {
    let crate_doc = include_str!("../README.md");
    let top = include_str!("../../README.md");
    let section = top
        .split_once("## Embedding the core\n")
        .and_then(|(_, rest)| rest.split("\n## ").next())
        .expect("README.md has an \"Embedding the core\" section");
    let ours = rust_blocks(crate_doc);
    assert_eq!(ours.len(), 1, "core/README.md has one example");
    assert_eq!(rust_blocks(section), ours);
}
