//! Scan and label input/output in the formats of datasets and users' tools.
//!
//! Readers return owned point and label vectors; they validate sizes and headers and never
//! panic on malformed files. Nothing here computes features.

pub mod npy;
