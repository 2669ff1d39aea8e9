//! Cross-crate integration tests of tandem live in `tests/`; this library is empty.
//!
//! Run them with the rest of the workspace: `cargo test --workspace`.
