//! Scan and label input/output in the formats of datasets and users' tools.
//!
//! (Being written.)
