//! Sparse tensor geometry: coordinate sets per tensor stride and kernel maps.
//!
//! (Being written.)
