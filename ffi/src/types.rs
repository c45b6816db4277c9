//! The `repr(C)` types and constants of the C ABI, and their validation.
//!
//! Every field is a fixed-width integer, a `float` / `double` or a pointer, so any bit pattern
//! that C hands in is a valid Rust value: nothing here is an `enum` read from C. Choices that
//! look like enums (`normal_search`, `non_finite_policy`) are `uint32_t` checked against the
//! `TRAV_*` constants.
#![forbid(unsafe_code)]

use core::ffi::{c_char, c_void};

use trav_core::preprocess::config::{
    DEFAULT_CELL_SIZE, DEFAULT_CROP_RADIUS, DEFAULT_MAX_NN, DEFAULT_NORMAL_RADIUS, NonFinitePolicy,
    NormalSearch, PreprocessConfig,
};

use trav_core::point::{PointSource, StridedPoints};

use crate::status::trav_status;
use trav_core::kernels::{Isa, Kernels};

/// Alignment, in bytes, the workspace passed to `trav_engine_init` must have.
pub const TRAV_WORKSPACE_ALIGN: usize = 16;

/// Length of `trav_run_stats.voxels`: tensor-stride levels 1, 2, 4, 8 and 16.
pub const TRAV_LEVELS: usize = 5;

/// `trav_settings.normal_search`: Open3D hybrid search (radius, at most `max_nn` cells).
pub const TRAV_NORMALS_HYBRID: u32 = 0;
/// `trav_settings.normal_search`: the `max_nn` nearest cells, however far (the paper text).
pub const TRAV_NORMALS_KNN: u32 = 1;

/// `trav_settings.non_finite_policy`: drop NaN / infinite points and count them.
pub const TRAV_NON_FINITE_SKIP: u32 = 0;
/// `trav_settings.non_finite_policy`: fail the scan with `TRAV_STATUS_ERR_NON_FINITE`.
pub const TRAV_NON_FINITE_REJECT: u32 = 1;

/// `trav_settings.isa`: the fastest instruction set this CPU has (detected at init).
pub const TRAV_ISA_AUTO: u32 = 0;
/// `trav_settings.isa` / `trav_run_stats.isa`: the portable kernels (any CPU).
pub const TRAV_ISA_PORTABLE: u32 = 1;
/// x86-64 AVX2 kernels.
pub const TRAV_ISA_AVX2: u32 = 2;
/// x86-64 AVX-VNNI kernels (256-bit `vpdpbusd`).
pub const TRAV_ISA_AVX_VNNI: u32 = 3;
/// x86-64 AVX-512 VNNI kernels.
pub const TRAV_ISA_AVX512_VNNI: u32 = 4;
/// aarch64 NEON kernels (every ARMv8-A core).
pub const TRAV_ISA_NEON: u32 = 5;
/// aarch64 dot-product kernels (`sdot`, FEAT_DotProd).
pub const TRAV_ISA_NEON_DOT: u32 = 6;
/// aarch64 int8 matrix-multiply kernels (`smmla`, FEAT_I8MM).
pub const TRAV_ISA_NEON_I8MM: u32 = 7;
/// The largest `TRAV_ISA_*` code.
pub const TRAV_ISA_MAX: u32 = 7;

/// The `TRAV_ISA_*` code of a path (`repr(u8)` value + 1).
pub(crate) const fn isa_code(isa: Isa) -> u32 {
    isa as u32 + 1
}

/// The voxel size of the compiled-in model (metres, from its model card);
/// `trav_engine_run` checks `trav_settings.voxel_size` against it.
pub(crate) const DEFAULT_VOXEL_SIZE: f64 = trav_core::weights::VOXEL_SIZE;

/// Largest capacity accepted for points, cells and voxels, `UINT32_MAX - 4` (indices are
/// `uint32_t`; the top values are markers).
pub const TRAV_MAX_CAPACITY: u32 = 0xFFFF_FFFB;

const _: () = assert!(TRAV_MAX_CAPACITY == trav_core::preprocess::status::MAX_CELLS_LIMIT - 1);

/// `trav_capacities.flags`: size the workspace for `trav_engine_features` only (no network
/// buffers: a full KITTI scan needs about 25 MB instead of the network's). `trav_engine_run` on such
/// an engine returns `TRAV_STATUS_ERR_NO_NETWORK`.
pub const TRAV_CAPACITY_FEATURES_ONLY: u32 = 1;

/// Every flag this build knows; other bits of `trav_capacities.flags` must be zero.
const KNOWN_CAPACITY_FLAGS: u32 = TRAV_CAPACITY_FEATURES_ONLY;

/// The sizes an engine is built for. A scan with more points, more 3 cm cells after the crop
/// or more voxels fails with `TRAV_STATUS_ERR_CAPACITY`, never truncates. A zero-initialised
/// `flags` gives an engine that runs the network.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct trav_capacities {
    /// Most points in one scan (KITTI: about 130,000; an OS1-64: 131,072).
    pub max_points: u32,
    /// Most 3 cm down-sampling cells in one scan (at most `max_points` are ever needed).
    pub max_cells: u32,
    /// Most voxels at level 0 (at most `max_points` are ever needed).
    pub max_voxels: u32,
    /// 0, or `TRAV_CAPACITY_FEATURES_ONLY`; any other bit is `TRAV_STATUS_ERR_INVALID_ARGUMENT`.
    pub flags: u32,
}

impl trav_capacities {
    /// Checks every capacity is in `1..=TRAV_MAX_CAPACITY` and no unknown flag is set.
    pub fn validate(&self) -> Result<(), trav_status> {
        let ok = |c: u32| (1..=TRAV_MAX_CAPACITY).contains(&c);
        if ok(self.max_points)
            && ok(self.max_cells)
            && ok(self.max_voxels)
            && self.flags & !KNOWN_CAPACITY_FLAGS == 0
        {
            Ok(())
        } else {
            Err(trav_status::ErrInvalidArgument)
        }
    }

    /// Whether the workspace holds the network's buffers (`trav_engine_run` can run).
    pub const fn has_network(&self) -> bool {
        self.flags & TRAV_CAPACITY_FEATURES_ONLY == 0
    }
}

/// Length of `trav_level_capacities.max_voxels`: the levels coarser than level 0 (tensor
/// strides 2, 4, 8 and 16).
pub const TRAV_COARSE_LEVELS: usize = 4;

/// Voxel capacities of the levels coarser than level 0 (ABI 2.2), for
/// `trav_workspace_size_levels` and `trav_engine_init_levels`. A scan voxelised at 0.2 m
/// holds far fewer voxels at the coarse strides than at stride 1 (an HDL-64 scan: 29,506 /
/// 12,637 / 4,826 / 1,677 / 507), so sizing each level for its own count (`trav capacity`
/// measures them) shrinks the workspace several times. A zero-initialised struct, or NULL,
/// gives the conservative default: every coarse level sized like the one below it (a
/// coarse voxel holds at least one fine voxel, so that always suffices). A scan with more
/// voxels at a level than its capacity fails with `TRAV_STATUS_ERR_CAPACITY`, never
/// truncates.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct trav_level_capacities {
    /// Most voxels at tensor stride 2, 4, 8 and 16; 0 means "the finer level's capacity".
    pub max_voxels: [u32; TRAV_COARSE_LEVELS],
    /// Must be zero (room for capacities added later without changing the struct's size).
    pub reserved: [u32; 4],
}

impl trav_level_capacities {
    /// Every coarse level sized like the finer one (what NULL means).
    pub const DERIVED: Self = Self {
        max_voxels: [0; TRAV_COARSE_LEVELS],
        reserved: [0; 4],
    };

    /// Checks every capacity is at most `TRAV_MAX_CAPACITY` and `reserved` is zero.
    pub fn validate(&self) -> Result<(), trav_status> {
        if self.max_voxels.iter().all(|&v| v <= TRAV_MAX_CAPACITY) && self.reserved == [0; 4] {
            Ok(())
        } else {
            Err(trav_status::ErrInvalidArgument)
        }
    }

    /// The network capacities of an engine with `caps` and these coarse capacities (zeros
    /// resolved to the finer level's).
    pub const fn network(&self, caps: &trav_capacities) -> trav_core::workspace::NetworkCapacity {
        let [a, b, c, d] = self.max_voxels;
        trav_core::workspace::NetworkCapacity::per_level(
            caps.max_points,
            [caps.max_voxels, a, b, c, d],
        )
    }
}

/// `trav_overflow.what`: the last run did not fail with `TRAV_STATUS_ERR_CAPACITY`.
pub const TRAV_OVERFLOW_NONE: u32 = 0;
/// `trav_overflow.what`: more points than `max_points`.
pub const TRAV_OVERFLOW_POINTS: u32 = 1;
/// `trav_overflow.what`: more 3 cm cells than `max_cells`.
pub const TRAV_OVERFLOW_CELLS: u32 = 2;
/// `trav_overflow.what`: more voxels at level `trav_overflow.level` than its capacity.
pub const TRAV_OVERFLOW_VOXELS: u32 = 3;
/// `trav_overflow.what`: an internal hash table reached its load cap.
pub const TRAV_OVERFLOW_HASH_TABLE: u32 = 4;

/// What the engine's last `trav_engine_run` or `trav_engine_features` overflowed when it
/// returned `TRAV_STATUS_ERR_CAPACITY` (`trav_engine_last_overflow`, ABI 2.2).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct trav_overflow {
    /// One of the `TRAV_OVERFLOW_*` codes.
    pub what: u32,
    /// For `TRAV_OVERFLOW_VOXELS`: the level (0 = stride 1, ..., 4 = stride 16); else 0.
    pub level: u32,
    /// The capacity that was exceeded (0 for `TRAV_OVERFLOW_HASH_TABLE` and `NONE`).
    pub capacity: u32,
    /// Zero.
    pub reserved: u32,
}

impl trav_overflow {
    /// No overflow.
    pub const NONE: Self = Self {
        what: TRAV_OVERFLOW_NONE,
        level: 0,
        capacity: 0,
        reserved: 0,
    };

    /// The overflow a core error reports, if it is one.
    pub fn of(e: &trav_core::Error) -> Option<Self> {
        use trav_core::Error;
        let (what, level, capacity) = match *e {
            Error::TooManyPoints { max } => (TRAV_OVERFLOW_POINTS, 0, max),
            Error::TooManyCells { max } => (TRAV_OVERFLOW_CELLS, 0, max),
            Error::TooManyVoxels { level, max } => (TRAV_OVERFLOW_VOXELS, u32::from(level), max),
            Error::HashTableFull => (TRAV_OVERFLOW_HASH_TABLE, 0, 0),
            _ => return None,
        };
        Some(Self {
            what,
            level,
            capacity,
            reserved: 0,
        })
    }

    /// Packed into two header words.
    pub(crate) const fn to_words(self) -> [u64; 2] {
        [
            self.what as u64 | (self.level as u64) << 32,
            self.capacity as u64,
        ]
    }

    /// Unpacked from two header words.
    pub(crate) const fn from_words(w: [u64; 2]) -> Self {
        Self {
            what: w[0] as u32,
            level: (w[0] >> 32) as u32,
            capacity: w[1] as u32,
            reserved: 0,
        }
    }
}

/// Settings fixed at `trav_engine_init`. Start from `trav_settings_default()` and change
/// fields; the radii and the neighbour count are settings of the trained model and must be
/// the ones it was trained with.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct trav_settings {
    /// Keep points with range strictly below this, metres (> 0; `INFINITY` keeps every
    /// finite point). Default 45.
    pub crop_radius: f64,
    /// Edge of the down-sampling cells, metres (finite, > 0). Default 0.03.
    pub cell_size: f64,
    /// Hybrid search radius of the normals, metres (finite, > 0; unused by the k-nearest
    /// search). Default 0.15.
    pub normal_radius: f64,
    /// Voxel edge, metres (finite, > 0). Default: the compiled-in model's
    /// (`trav_model_info_get`); `trav_engine_run` requires it to equal the model's
    /// (`trav_engine_features` accepts any).
    pub voxel_size: f64,
    /// Neighbour cap of the hybrid search, or `k` of the k-nearest search (1..=256).
    /// Default 40.
    pub max_nn: u32,
    /// `TRAV_NORMALS_HYBRID` (default) or `TRAV_NORMALS_KNN`.
    pub normal_search: u32,
    /// `TRAV_NON_FINITE_SKIP` (default) or `TRAV_NON_FINITE_REJECT`.
    pub non_finite_policy: u32,
    /// Probability above which `trav_engine_run` labels a point traversable, in `[0, 1]`; a
    /// negative value (default -1) uses the compiled-in model's own threshold. Converted to
    /// the integer domain as `round(255 * p)`: a point is traversable when its u8 probability
    /// is at least that.
    pub threshold_override: f32,
    /// Instruction set of the int8 convolutions: `TRAV_ISA_AUTO` (default: the fastest this
    /// CPU has) or one `TRAV_ISA_*` path; a path the CPU lacks fails `trav_engine_init` with
    /// `TRAV_STATUS_ERR_UNSUPPORTED_ISA`. The outputs are bit-identical on every path.
    pub isa: u32,
    /// Must be zero (room for settings added later without changing the struct's size).
    pub reserved: [u32; 3],
}

impl Default for trav_settings {
    fn default() -> Self {
        Self::DEFAULT
    }
}

impl trav_settings {
    /// The authors' final code: 45 m, 3 cm, hybrid 0.15 m / 40, NaN points skipped.
    pub const DEFAULT: Self = Self {
        crop_radius: DEFAULT_CROP_RADIUS,
        cell_size: DEFAULT_CELL_SIZE,
        normal_radius: DEFAULT_NORMAL_RADIUS,
        voxel_size: DEFAULT_VOXEL_SIZE,
        max_nn: DEFAULT_MAX_NN,
        normal_search: TRAV_NORMALS_HYBRID,
        non_finite_policy: TRAV_NON_FINITE_SKIP,
        threshold_override: -1.0,
        isa: TRAV_ISA_AUTO,
        reserved: [0; 3],
    };

    /// The kernels `isa` selects.
    ///
    /// # Errors
    /// `ERR_INVALID_ARGUMENT` for an unknown code, `ERR_UNSUPPORTED_ISA` for a path this CPU
    /// cannot run.
    pub fn kernels(&self) -> Result<Kernels, trav_status> {
        if self.isa == TRAV_ISA_AUTO {
            return Ok(Kernels::detect());
        }
        let isa = self
            .isa
            .checked_sub(1)
            .and_then(|v| u8::try_from(v).ok())
            .and_then(Isa::from_u8)
            .ok_or(trav_status::ErrInvalidArgument)?;
        Kernels::new(isa).ok_or(trav_status::ErrUnsupportedIsa)
    }

    /// The core preprocessing configuration, after checking every field.
    pub fn to_config(&self) -> Result<PreprocessConfig, trav_status> {
        let normals = match self.normal_search {
            TRAV_NORMALS_HYBRID => NormalSearch::Hybrid {
                radius: self.normal_radius,
                max_nn: self.max_nn,
            },
            TRAV_NORMALS_KNN => NormalSearch::Knn { k: self.max_nn },
            _ => return Err(trav_status::ErrInvalidArgument),
        };
        let non_finite = match self.non_finite_policy {
            TRAV_NON_FINITE_SKIP => NonFinitePolicy::Skip,
            TRAV_NON_FINITE_REJECT => NonFinitePolicy::Reject,
            _ => return Err(trav_status::ErrInvalidArgument),
        };
        let t = self.threshold_override;
        let threshold_ok = t < 0.0 || (0.0..=1.0).contains(&t);
        let voxel_ok = self.voxel_size.is_finite() && self.voxel_size > 0.0;
        let isa_known = self.isa <= TRAV_ISA_MAX;
        if !threshold_ok || !voxel_ok || !isa_known || self.reserved != [0; 3] {
            return Err(trav_status::ErrInvalidArgument);
        }
        let config = PreprocessConfig {
            crop_radius: self.crop_radius,
            cell_size: self.cell_size,
            normals,
            non_finite,
        };
        config.validate().map_err(trav_status::from)?;
        Ok(config)
    }
}

/// A read-only point buffer in the ROS `sensor_msgs/PointCloud2` layout: `count` records of
/// `point_step` bytes, x, y and z as little-endian `float` at the given byte offsets inside a
/// record. KITTI `.bin` scans are `{ data, n, 16, 0, 4, 8 }`; so is an Ouster cloud exported as
/// `(x, y, z, intensity)`. `data` needs no alignment. The buffer is read in place (no copy).
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct trav_points {
    /// First byte of the first record; may be NULL only when `count` is 0.
    pub data: *const c_void,
    /// Number of records.
    pub count: usize,
    /// Bytes per record (> 0).
    pub point_step: usize,
    /// Byte offset of x inside a record (`x_offset + 4 <= point_step`).
    pub x_offset: usize,
    /// Byte offset of y inside a record.
    pub y_offset: usize,
    /// Byte offset of z inside a record.
    pub z_offset: usize,
}

impl trav_points {
    /// The records in `bytes` (this layout's `byte_len()` bytes) as the core's strided point
    /// source.
    ///
    /// # Errors
    /// `ERR_INVALID_ARGUMENT` for a layout the core rejects; `ERR_INTERNAL` when `bytes` does
    /// not hold exactly `count` records.
    pub fn source<'b>(&self, bytes: &'b [u8]) -> Result<StridedPoints<'b>, trav_status> {
        let source = StridedPoints::new(
            bytes,
            self.point_step,
            self.x_offset,
            self.y_offset,
            self.z_offset,
        )
        .map_err(trav_status::from)?;
        if source.len() != self.count {
            return Err(trav_status::ErrInternal);
        }
        Ok(source)
    }

    /// Bytes the records span (`count * point_step`), after checking the layout.
    ///
    /// Order of checks: `count == 0` (`ERR_EMPTY_SCAN`, `data` not looked at), NULL `data`
    /// (`ERR_NULL`), the layout (`ERR_INVALID_ARGUMENT`: `point_step` 0, an offset + 4 past
    /// the step, a byte length that overflows or exceeds `isize::MAX`).
    pub fn byte_len(&self) -> Result<usize, trav_status> {
        if self.count == 0 {
            return Err(trav_status::ErrEmptyScan);
        }
        if self.data.is_null() {
            return Err(trav_status::ErrNull);
        }
        if self.point_step == 0 {
            return Err(trav_status::ErrInvalidArgument);
        }
        for off in [self.x_offset, self.y_offset, self.z_offset] {
            match off.checked_add(4) {
                Some(end) if end <= self.point_step => {}
                _ => return Err(trav_status::ErrInvalidArgument),
            }
        }
        match self.count.checked_mul(self.point_step) {
            Some(n) if isize::try_from(n).is_ok() => Ok(n),
            _ => Err(trav_status::ErrInvalidArgument),
        }
    }
}

/// What one call did. Written only on success (and only when the pointer is not NULL).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct trav_run_stats {
    /// Points in the scan (`trav_points.count`).
    pub points_in: u32,
    /// Points kept by the crop (they have features and a voxel).
    pub points_used: u32,
    /// Points dropped for a NaN or infinite coordinate (skip policy).
    pub dropped_non_finite: u32,
    /// "No return" slots dropped (x = y = z = 0 exactly, as Ouster writes them).
    pub dropped_no_return: u32,
    /// Points dropped at or beyond the crop radius.
    pub dropped_outside_crop: u32,
    /// 3 cm down-sampling cells.
    pub cells: u32,
    /// Cells whose neighbourhood held fewer than 3 cells or whose solver output was not
    /// finite: their normal is (0, 0, 1).
    pub degenerate_cells: u32,
    /// Voxels per tensor-stride level (1, 2, 4, 8, 16). `trav_engine_features` fills level 0
    /// only and leaves the others 0; `trav_engine_run` fills all five.
    pub voxels: [u32; TRAV_LEVELS],
    /// Points `trav_engine_run` labelled traversable (0 from `trav_engine_features`).
    pub points_traversable: u32,
    /// The threshold `trav_engine_run` applied, as a probability: its u8 threshold / 255 (0
    /// from `trav_engine_features`).
    pub threshold: f32,
    /// The `TRAV_ISA_*` path the convolutions ran on (0 from `trav_engine_features`).
    pub isa: u32,
    /// Zero (room for statistics added later without changing the struct's size).
    pub reserved: [u32; 3],
}

/// The compiled-in model, as `trav_model_info_get` reports it. The strings are static; never free
/// them.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct trav_model_info {
    /// The model's name: the file stem of the checkpoint the build generated it from (e.g.
    /// `"minkunet34c_kitti"`), NUL-terminated.
    pub name: *const c_char,
    /// The architecture (`"MinkUNet34C"`, another MinkowskiEngine family name, or
    /// `"MinkUNet (custom)"`), NUL-terminated.
    pub architecture: *const c_char,
    /// The voxel edge the model was trained with, metres (`trav_settings.voxel_size` must
    /// equal it for `trav_engine_run`).
    pub voxel_size: f64,
    /// The model card's decision threshold (probability).
    pub threshold: f64,
    /// The same threshold in the integer domain: a point is traversable when its u8
    /// probability is at least this (unless `trav_settings.threshold_override` is set).
    pub threshold_u8: u32,
    /// Number of convolutions.
    pub convolutions: u32,
    /// Bytes of packed weights (both int8 parts of 16-bit weights).
    pub weight_bytes: u64,
    /// FNV-1a 64 (offset basis 0xcbf29ce484222325, prime 0x100000001b3) of the packed int8
    /// weights of every convolution, concatenated in state-dict order: identifies the
    /// weights, not a cryptographic hash.
    pub weights_fnv1a64: u64,
    /// The `TRAV_ISA_*` path `TRAV_ISA_AUTO` selects on this CPU (the fastest it has).
    pub isa: u32,
    /// Bits per activation of the compiled-in network: 8 (int8), or 16 (two int8 planes, a
    /// model built with 16-bit activations: about twice the activation workspace, which
    /// `trav_workspace_size*` already counts). (ABI 2.3.)
    pub activation_bits: u32,
    /// Bits per weight: 8 (int8), or 16 (two int8 parts, a model built with 16-bit weights
    /// and activations: `weight_bytes` is then twice the int8 size). (ABI 2.4.)
    pub weight_bits: u32,
    /// Zero (room for fields added later without changing the struct's size).
    pub reserved: [u32; 1],
}

/// The opaque engine: it lives at the start of the caller's workspace. Obtain one from
/// `trav_engine_init`; it stays valid as long as that memory does. There is nothing to free.
/// Not thread-safe: one call at a time per engine.
pub struct trav_engine {
    _private: [u8; 0],
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_settings_are_the_core_defaults() {
        let c = trav_settings::DEFAULT.to_config().unwrap();
        assert_eq!(c, PreprocessConfig::new());
    }

    #[test]
    fn bad_settings_are_invalid() {
        let d = trav_settings::DEFAULT;
        let bad = [
            trav_settings {
                crop_radius: 0.0,
                ..d
            },
            trav_settings {
                crop_radius: f64::NAN,
                ..d
            },
            trav_settings {
                cell_size: -1.0,
                ..d
            },
            trav_settings {
                normal_radius: f64::INFINITY,
                ..d
            },
            trav_settings {
                voxel_size: 0.0,
                ..d
            },
            trav_settings {
                voxel_size: f64::NAN,
                ..d
            },
            trav_settings { max_nn: 0, ..d },
            trav_settings { max_nn: 257, ..d },
            trav_settings {
                normal_search: 2,
                ..d
            },
            trav_settings {
                non_finite_policy: 2,
                ..d
            },
            trav_settings {
                threshold_override: 1.5,
                ..d
            },
            trav_settings {
                threshold_override: f32::NAN,
                ..d
            },
            trav_settings {
                reserved: [0, 0, 1],
                ..d
            },
        ];
        for s in bad {
            assert_eq!(s.to_config(), Err(trav_status::ErrInvalidArgument), "{s:?}");
        }
        let knn = trav_settings {
            normal_search: TRAV_NORMALS_KNN,
            max_nn: 6,
            ..d
        };
        assert_eq!(knn.to_config().unwrap().normals, NormalSearch::Knn { k: 6 });
        let t = trav_settings {
            threshold_override: 0.42,
            ..d
        };
        assert!(t.to_config().is_ok());
    }

    #[test]
    fn point_layouts() {
        let buf = [0u8; 64];
        let p = trav_points {
            data: buf.as_ptr().cast(),
            count: 4,
            point_step: 16,
            x_offset: 0,
            y_offset: 4,
            z_offset: 8,
        };
        assert_eq!(p.byte_len(), Ok(64));
        assert_eq!(
            trav_points { count: 0, ..p }.byte_len(),
            Err(trav_status::ErrEmptyScan)
        );
        let null = trav_points {
            data: core::ptr::null(),
            ..p
        };
        assert_eq!(null.byte_len(), Err(trav_status::ErrNull));
        assert_eq!(
            trav_points { count: 0, ..null }.byte_len(),
            Err(trav_status::ErrEmptyScan)
        );
        let bad = [
            trav_points { point_step: 0, ..p },
            trav_points { z_offset: 13, ..p },
            trav_points {
                x_offset: usize::MAX,
                ..p
            },
            trav_points {
                point_step: 11,
                ..p
            },
            trav_points {
                count: usize::MAX,
                ..p
            },
        ];
        for b in bad {
            assert_eq!(b.byte_len(), Err(trav_status::ErrInvalidArgument), "{b:?}");
        }
        assert_eq!(
            trav_points {
                point_step: 12,
                ..p
            }
            .byte_len(),
            Ok(48)
        );
    }

    #[test]
    fn capacities() {
        let c = trav_capacities {
            max_points: 10,
            max_cells: 10,
            max_voxels: 10,
            flags: 0,
        };
        assert!(c.validate().is_ok() && c.has_network());
        let fo = trav_capacities {
            flags: TRAV_CAPACITY_FEATURES_ONLY,
            ..c
        };
        assert!(fo.validate().is_ok() && !fo.has_network());
        for bad in [
            trav_capacities { flags: 2, ..c },
            trav_capacities {
                flags: u32::MAX,
                ..c
            },
            trav_capacities { max_points: 0, ..c },
            trav_capacities { max_cells: 0, ..c },
            trav_capacities {
                max_voxels: u32::MAX,
                ..c
            },
        ] {
            assert_eq!(bad.validate(), Err(trav_status::ErrInvalidArgument));
        }
    }
}
