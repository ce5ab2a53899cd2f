//! Helpers the workspace's tests share, so that each crate's tests say only
//! what they test.
//!
//! * [`ScratchDir`]: a fresh folder per test, removed when the test passes
//!   and kept (its path printed) when it fails.
//! * [`copy_tree`]: a fixture folder copied where a test may change it.
//! * [`mutate`] (feature `proptest`): edits of a valid byte string, the
//!   inputs of every property test of a decoder that reads bytes from outside.
//!
//! A dev-dependency only: nothing in a shipped crate depends on it.

#[cfg(feature = "proptest")]
pub mod mutate;
mod scratch;
mod tree;

pub use scratch::ScratchDir;
pub use tree::copy_tree;
