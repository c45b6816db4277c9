//! An open-addressing hash map from integer voxel coordinates to `u32` indices, over a
//! caller-provided slot slice.
//!
//! Linear probing, a power-of-two table, a load factor capped at 1/2 (checked at insert), and a
//! fixed integer hash (the splitmix64 finaliser of the packed key), so host and target build
//! identical tables and identical kernel maps. This module does not allocate, does not resize
//! and never deletes single entries (only [`VoxelMap::clear`]).

use super::VoxelCoord;
use crate::Error;

/// Bits per axis of the packed key.
pub const COORD_BITS: u32 = 21;
/// Smallest coordinate the key can hold on every axis: `-2^20 = -1,048,576`.
pub const COORD_MIN: i32 = -(1 << (COORD_BITS - 1));
/// Largest coordinate the key can hold on every axis: `2^20 - 1 = 1,048,575`.
pub const COORD_MAX: i32 = (1 << (COORD_BITS - 1)) - 1;

/// Key of an empty slot. Packed keys use 63 bits, so this value never collides with one.
const EMPTY_KEY: u64 = u64::MAX;

/// One slot of a [`VoxelMap`]: a packed coordinate key split into two `u32` halves (so the slot
/// is 12 bytes with 4-byte alignment on every target) and its value.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(C)]
pub struct Slot {
    key_lo: u32,
    key_hi: u32,
    value: u32,
}

const _: () = assert!(core::mem::size_of::<Slot>() == 12);

impl Slot {
    /// An empty slot; fill buffers with it (`[Slot::EMPTY; N]`).
    pub const EMPTY: Slot = Slot {
        key_lo: u32::MAX,
        key_hi: u32::MAX,
        value: u32::MAX,
    };

    const fn key(&self) -> u64 {
        ((self.key_hi as u64) << 32) | self.key_lo as u64
    }

    const fn new(key: u64, value: u32) -> Self {
        Self {
            key_lo: key as u32,
            key_hi: (key >> 32) as u32,
            value,
        }
    }
}

impl Default for Slot {
    fn default() -> Self {
        Self::EMPTY
    }
}

/// Packs a coordinate into a 63-bit key: each axis offset by `2^20` into 21 bits, x in the low
/// bits. Coordinates outside `COORD_MIN..=COORD_MAX` on any axis are rejected.
///
/// # Errors
/// [`Error::CoordinateOutOfRange`] when an axis is outside `COORD_MIN..=COORD_MAX`.
pub const fn pack(c: VoxelCoord) -> Result<u64, Error> {
    if c.x < COORD_MIN
        || c.x > COORD_MAX
        || c.y < COORD_MIN
        || c.y > COORD_MAX
        || c.z < COORD_MIN
        || c.z > COORD_MAX
    {
        return Err(Error::CoordinateOutOfRange);
    }
    // In range, so each shifted axis is in 0..2^21 and the casts are exact.
    let x = (c.x - COORD_MIN) as u64;
    let y = (c.y - COORD_MIN) as u64;
    let z = (c.z - COORD_MIN) as u64;
    Ok(x | (y << COORD_BITS) | (z << (2 * COORD_BITS)))
}

/// The inverse of [`pack`] for keys it produced.
pub const fn unpack(key: u64) -> VoxelCoord {
    let m = (1u64 << COORD_BITS) - 1;
    VoxelCoord {
        x: (key & m) as i32 + COORD_MIN,
        y: ((key >> COORD_BITS) & m) as i32 + COORD_MIN,
        z: ((key >> (2 * COORD_BITS)) & m) as i32 + COORD_MIN,
    }
}

/// The fixed hash: splitmix64's finaliser.
const fn hash(key: u64) -> u64 {
    let mut z = key.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Slots needed for `max_entries` entries at the load-factor cap: the smallest power of two
/// `>= 2 * max_entries` (at least 2). Saturates at `2^31` slots.
pub const fn slots_for(max_entries: u32) -> usize {
    let need = (max_entries as u64).saturating_mul(2);
    let mut n: u64 = 2;
    while n < need && n < (1u64 << 31) {
        n *= 2;
    }
    n as usize
}

/// A hash map from [`VoxelCoord`] to `u32` over borrowed slots.
///
/// Coordinate range: every axis in `COORD_MIN..=COORD_MAX` (`-2^20 ..= 2^20 - 1`); at the
/// finest paper voxel size of 5 cm that is +-52 km. Capacity: at most `slots.len() / 2`
/// entries (load factor 1/2).
#[derive(Debug)]
pub struct VoxelMap<'a> {
    slots: &'a mut [Slot],
    len: u32,
    mask: u64,
}

impl<'a> VoxelMap<'a> {
    /// A map over `slots`, which are cleared.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] when `slots.len()` is not a power of two `>= 2` or exceeds
    /// `2^31`.
    pub fn new(slots: &'a mut [Slot]) -> Result<Self, Error> {
        let n = slots.len();
        if n < 2 || !n.is_power_of_two() || n as u64 > (1u64 << 31) {
            return Err(Error::InvalidConfig {
                what: "voxel map slots: power of two >= 2",
            });
        }
        slots.fill(Slot::EMPTY);
        Ok(Self {
            slots,
            len: 0,
            mask: (n as u64) - 1,
        })
    }

    /// Removes every entry.
    pub fn clear(&mut self) {
        self.slots.fill(Slot::EMPTY);
        self.len = 0;
    }

    /// Number of entries.
    pub fn len(&self) -> u32 {
        self.len
    }

    /// True when the map holds no entry.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Most entries the map accepts (`slots.len() / 2`).
    pub fn capacity(&self) -> u32 {
        (self.mask.div_ceil(2)) as u32
    }

    /// Finds the slot of `key`: `Ok(i)` where it is, `Err(i)` the empty slot where it would go.
    fn probe(&self, key: u64) -> Result<usize, usize> {
        let mut i = hash(key) & self.mask;
        // The load factor cap guarantees an empty slot, so this ends within `len + 1` probes;
        // the bound only guards against a corrupted table.
        for _ in 0..=self.mask {
            let idx = i as usize;
            match self.slots.get(idx) {
                Some(s) if s.key() == key => return Ok(idx),
                Some(s) if s.key() == EMPTY_KEY => return Err(idx),
                _ => {}
            }
            i = (i + 1) & self.mask;
        }
        Err(usize::MAX)
    }

    /// The value stored for `c`; `None` when absent or when `c` is outside the packable range
    /// (no such key can be stored).
    pub fn get(&self, c: VoxelCoord) -> Option<u32> {
        let key = pack(c).ok()?;
        let i = self.probe(key).ok()?;
        self.slots.get(i).map(|s| s.value)
    }

    /// The value of `c` if present; otherwise inserts `value` for `c`. Returns the value now
    /// stored and whether it was inserted.
    ///
    /// # Errors
    /// [`Error::CoordinateOutOfRange`] for a coordinate outside the packable range;
    /// [`Error::HashTableFull`] when inserting would exceed the load factor of 1/2.
    pub fn get_or_insert(&mut self, c: VoxelCoord, value: u32) -> Result<(u32, bool), Error> {
        let key = pack(c)?;
        match self.probe(key) {
            Ok(i) => self
                .slots
                .get(i)
                .map(|s| (s.value, false))
                .ok_or(Error::ShapeMismatch),
            Err(i) => {
                if self.len >= self.capacity() {
                    return Err(Error::HashTableFull);
                }
                let slot = self.slots.get_mut(i).ok_or(Error::HashTableFull)?;
                *slot = Slot::new(key, value);
                self.len += 1;
                Ok((value, true))
            }
        }
    }

    /// Inserts or replaces the value of `c`; returns the previous value.
    ///
    /// # Errors
    /// As [`VoxelMap::get_or_insert`].
    pub fn insert(&mut self, c: VoxelCoord, value: u32) -> Result<Option<u32>, Error> {
        let key = pack(c)?;
        match self.probe(key) {
            Ok(i) => {
                let slot = self.slots.get_mut(i).ok_or(Error::ShapeMismatch)?;
                let old = slot.value;
                slot.value = value;
                Ok(Some(old))
            }
            Err(_) => self.get_or_insert(c, value).map(|_| None),
        }
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::collections::HashMap;
    use std::vec;

    #[test]
    fn pack_roundtrips_and_rejects_out_of_range() {
        for c in [
            VoxelCoord::new(0, 0, 0),
            VoxelCoord::new(COORD_MIN, COORD_MAX, -1),
            VoxelCoord::new(COORD_MAX, COORD_MIN, 17),
        ] {
            assert_eq!(unpack(pack(c).unwrap()), c);
            assert_ne!(pack(c).unwrap(), EMPTY_KEY);
        }
        assert_eq!(
            pack(VoxelCoord::new(COORD_MAX + 1, 0, 0)),
            Err(Error::CoordinateOutOfRange)
        );
        assert_eq!(
            pack(VoxelCoord::new(0, COORD_MIN - 1, 0)),
            Err(Error::CoordinateOutOfRange)
        );
        assert_eq!(
            pack(VoxelCoord::new(0, 0, i32::MIN)),
            Err(Error::CoordinateOutOfRange)
        );
    }

    #[test]
    fn rejects_bad_slot_lengths() {
        let mut s = vec![Slot::EMPTY; 6];
        assert!(VoxelMap::new(&mut s).is_err());
        let mut s = vec![Slot::EMPTY; 1];
        assert!(VoxelMap::new(&mut s).is_err());
        let mut s: [Slot; 0] = [];
        assert!(VoxelMap::new(&mut s).is_err());
    }

    #[test]
    fn load_factor_cap_is_enforced() {
        let mut s = vec![Slot::EMPTY; 8];
        let mut m = VoxelMap::new(&mut s).unwrap();
        for i in 0..4 {
            assert_eq!(
                m.get_or_insert(VoxelCoord::new(i, -i, 0), i as u32)
                    .unwrap(),
                (i as u32, true)
            );
        }
        // Present keys are still found when full.
        assert_eq!(
            m.get_or_insert(VoxelCoord::new(2, -2, 0), 99).unwrap(),
            (2, false)
        );
        assert_eq!(
            m.get_or_insert(VoxelCoord::new(9, 9, 9), 4),
            Err(Error::HashTableFull)
        );
        assert_eq!(m.len(), 4);
        m.clear();
        assert!(m.is_empty());
        assert_eq!(m.get(VoxelCoord::new(1, -1, 0)), None);
    }

    #[test]
    fn slots_for_is_a_power_of_two_at_half_load() {
        assert_eq!(slots_for(0), 2);
        assert_eq!(slots_for(1), 2);
        assert_eq!(slots_for(3), 8);
        assert_eq!(slots_for(4), 8);
        assert_eq!(slots_for(5), 16);
        assert_eq!(slots_for(u32::MAX), 1 << 31);
    }

    /// Deterministic model check against std's HashMap over a pseudo-random mix of inserts,
    /// replacements and look-ups, on clustered coordinates (many collisions) including
    /// negative and range-edge values.
    #[test]
    fn matches_std_hashmap() {
        let mut state = 0x1234_5678_9ABC_DEF0u64;
        let mut next = || {
            state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
            hash(state)
        };
        for round in 0..20u32 {
            let cap_log = 4 + round % 8;
            let mut slots = vec![Slot::EMPTY; 1 << cap_log];
            let mut m = VoxelMap::new(&mut slots).unwrap();
            let mut model: HashMap<VoxelCoord, u32> = HashMap::new();
            let spread = 1 + (round as i64 % 5) * 7;
            for _ in 0..(3u32 << cap_log) {
                let r = next();
                let coord = |v: u64| -> i32 {
                    if v.is_multiple_of(97) {
                        if v.is_multiple_of(2) {
                            COORD_MIN
                        } else {
                            COORD_MAX
                        }
                    } else {
                        ((v % (2 * spread as u64 + 1)) as i64 - spread) as i32
                    }
                };
                let c = VoxelCoord::new(coord(r), coord(r >> 16), coord(r >> 32));
                let v = (r >> 48) as u32;
                match r % 3 {
                    0 => {
                        let got = m.get_or_insert(c, v);
                        match model.get(&c) {
                            Some(&old) => assert_eq!(got, Ok((old, false))),
                            None if model.len() < m.capacity() as usize => {
                                assert_eq!(got, Ok((v, true)));
                                model.insert(c, v);
                            }
                            None => assert_eq!(got, Err(Error::HashTableFull)),
                        }
                    }
                    1 => {
                        let got = m.insert(c, v);
                        match model.get(&c).copied() {
                            Some(old) => {
                                assert_eq!(got, Ok(Some(old)));
                                model.insert(c, v);
                            }
                            None if model.len() < m.capacity() as usize => {
                                assert_eq!(got, Ok(None));
                                model.insert(c, v);
                            }
                            None => assert_eq!(got, Err(Error::HashTableFull)),
                        }
                    }
                    _ => assert_eq!(m.get(c), model.get(&c).copied()),
                }
                assert_eq!(m.len() as usize, model.len());
            }
            for (c, v) in &model {
                assert_eq!(m.get(*c), Some(*v));
            }
        }
    }
}
