//! Settings of the preprocessing and their validation.
//!
//! The defaults are the authors' final code (antonio-santo/traversability_analysis,
//! `src/dataloader2f.py`): 45 m crop, 3 cm down-sampling cells, normals over a hybrid
//! neighbourhood of radius 0.15 m capped at the 40 nearest cells. The paper text's variant,
//! the 6 nearest neighbours, is [`NormalSearch::Knn`]. Radius and neighbour count are settings
//! of a trained model: they must be the ones it was trained with.

use crate::Error;

/// Default range crop, metres (paper 4.4).
pub const DEFAULT_CROP_RADIUS: f64 = 45.0;
/// Default down-sampling cell edge, metres (authors' code: `voxel_down_sample_and_trace(0.03)`).
pub const DEFAULT_CELL_SIZE: f64 = 0.03;
/// Default hybrid search radius, metres (authors' final code).
pub const DEFAULT_NORMAL_RADIUS: f64 = 0.15;
/// Default neighbour cap of the hybrid search (authors' final code).
pub const DEFAULT_MAX_NN: u32 = 40;
/// Neighbour count of the paper text's k-nearest variant.
pub const PAPER_KNN: u32 = 6;
/// Largest neighbour count accepted by [`PreprocessConfig::validate`]; also the length of the
/// neighbour scratch of [`super::StaticPreprocess`].
pub const MAX_NEIGHBOURS: u32 = 256;

/// How the neighbourhood of a down-sampled cell is chosen for its normal.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(trav_defmt, derive(defmt::Format))]
pub enum NormalSearch {
    /// Open3D `KDTreeSearchParamHybrid(radius, max_nn)`: of the cells whose squared distance is
    /// strictly below `radius^2`, the `max_nn` nearest (the query cell itself included).
    Hybrid {
        /// Search radius, metres.
        radius: f64,
        /// Neighbour cap (1 ..= [`MAX_NEIGHBOURS`]).
        max_nn: u32,
    },
    /// Open3D `KDTreeSearchParamKNN(k)`: the `k` nearest cells, the query included, however far.
    Knn {
        /// Neighbour count (1 ..= [`MAX_NEIGHBOURS`]).
        k: u32,
    },
}

impl NormalSearch {
    /// The authors' final setting: hybrid, 0.15 m, 40 neighbours.
    pub const DEFAULT: Self = Self::Hybrid {
        radius: DEFAULT_NORMAL_RADIUS,
        max_nn: DEFAULT_MAX_NN,
    };
    /// The paper text's setting: the 6 nearest neighbours.
    pub const PAPER: Self = Self::Knn { k: PAPER_KNN };

    /// Most neighbours one query keeps: the length the neighbour scratch must have.
    pub const fn neighbours(&self) -> u32 {
        match *self {
            Self::Hybrid { max_nn, .. } => max_nn,
            Self::Knn { k } => k,
        }
    }
}

/// What to do with a point whose coordinates are NaN or infinite.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
#[cfg_attr(trav_defmt, derive(defmt::Format))]
pub enum NonFinitePolicy {
    /// Drop the point and count it in [`super::PreprocessStats::dropped_non_finite`].
    #[default]
    Skip,
    /// Fail the scan with [`Error::NonFiniteCoordinate`] naming the first such point.
    Reject,
}

/// All settings of the preprocessing.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(trav_defmt, derive(defmt::Format))]
pub struct PreprocessConfig {
    /// Keep points with `sqrt(x^2 + y^2 + z^2) < crop_radius` (metres, > 0;
    /// `f64::INFINITY` keeps every finite point).
    pub crop_radius: f64,
    /// Edge of the down-sampling cells, metres (finite, > 0).
    pub cell_size: f64,
    /// Neighbourhood of the normals.
    pub normals: NormalSearch,
    /// Policy for NaN / infinite coordinates.
    pub non_finite: NonFinitePolicy,
}

impl Default for PreprocessConfig {
    fn default() -> Self {
        Self::new()
    }
}

impl PreprocessConfig {
    /// The authors' final code: 45 m, 3 cm, hybrid 0.15 m / 40, NaN points skipped.
    pub const fn new() -> Self {
        Self {
            crop_radius: DEFAULT_CROP_RADIUS,
            cell_size: DEFAULT_CELL_SIZE,
            normals: NormalSearch::DEFAULT,
            non_finite: NonFinitePolicy::Skip,
        }
    }

    /// The paper text's variant: as [`Self::new`] with the 6 nearest neighbours.
    pub const fn paper_knn() -> Self {
        let mut c = Self::new();
        c.normals = NormalSearch::PAPER;
        c
    }

    /// Checks every setting.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] naming the first setting out of range.
    pub fn validate(&self) -> Result<(), Error> {
        if self.crop_radius.is_nan() || self.crop_radius <= 0.0 {
            return Err(Error::InvalidConfig {
                what: "crop_radius must be > 0",
            });
        }
        if !self.cell_size.is_finite() || self.cell_size <= 0.0 {
            return Err(Error::InvalidConfig {
                what: "cell_size must be finite and > 0",
            });
        }
        match self.normals {
            NormalSearch::Hybrid { radius, max_nn } => {
                if !radius.is_finite() || radius <= 0.0 {
                    return Err(Error::InvalidConfig {
                        what: "normal radius must be finite and > 0",
                    });
                }
                if max_nn == 0 || max_nn > MAX_NEIGHBOURS {
                    return Err(Error::InvalidConfig {
                        what: "max_nn must be in 1..=256",
                    });
                }
            }
            NormalSearch::Knn { k } => {
                if k == 0 || k > MAX_NEIGHBOURS {
                    return Err(Error::InvalidConfig {
                        what: "knn k must be in 1..=256",
                    });
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_authors_final_code() {
        let c = PreprocessConfig::default();
        assert_eq!(c.crop_radius, 45.0);
        assert_eq!(c.cell_size, 0.03);
        assert_eq!(
            c.normals,
            NormalSearch::Hybrid {
                radius: 0.15,
                max_nn: 40
            }
        );
        assert_eq!(c.non_finite, NonFinitePolicy::Skip);
        assert!(c.validate().is_ok());
        assert_eq!(
            PreprocessConfig::paper_knn().normals,
            NormalSearch::Knn { k: 6 }
        );
    }

    #[test]
    fn bad_settings_are_rejected() {
        let ok = PreprocessConfig::new();
        let bad = [
            PreprocessConfig {
                crop_radius: 0.0,
                ..ok
            },
            PreprocessConfig {
                crop_radius: f64::NAN,
                ..ok
            },
            PreprocessConfig {
                cell_size: -0.03,
                ..ok
            },
            PreprocessConfig {
                cell_size: f64::INFINITY,
                ..ok
            },
            PreprocessConfig {
                normals: NormalSearch::Hybrid {
                    radius: 0.0,
                    max_nn: 40,
                },
                ..ok
            },
            PreprocessConfig {
                normals: NormalSearch::Hybrid {
                    radius: 0.1,
                    max_nn: 0,
                },
                ..ok
            },
            PreprocessConfig {
                normals: NormalSearch::Hybrid {
                    radius: 0.1,
                    max_nn: 257,
                },
                ..ok
            },
            PreprocessConfig {
                normals: NormalSearch::Knn { k: 0 },
                ..ok
            },
        ];
        for c in bad {
            assert!(
                matches!(c.validate(), Err(Error::InvalidConfig { .. })),
                "{c:?}"
            );
        }
        let inf = PreprocessConfig {
            crop_radius: f64::INFINITY,
            ..ok
        };
        assert!(inf.validate().is_ok());
    }
}
