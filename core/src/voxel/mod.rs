//! Voxelisation at scale `v` with feature averaging, as MinkowskiEngine quantises.
//!
//! (Being written.)
