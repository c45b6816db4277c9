//! The paper's preprocessing: crop, 3 cm down-sample, normals, features.
//!
//! (Being written.)
