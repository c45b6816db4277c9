//! Open-addressing table from packed integer cell coordinates to dense indices.
//!
//! Used twice per scan over the same caller memory: first by the down-sampling (3 cm cell ->
//! cell index), then by the neighbour grid (bucket -> bucket index). Keys are three
//! non-negative coordinates below 2^21 packed into 63 bits, so `u64::MAX` is free to mark an
//! empty slot. Linear probing from a fixed integer hash (the splitmix64 finaliser, reduced to
//! the table length by a multiply-shift, so any length works): the same keys give the same
//! layout on every machine.
//!
//! The load factor stays at or below 1/2 because callers give the table at least two slots per
//! key they may insert and check their key capacity before inserting; a probe sequence longer
//! than the table is nevertheless guarded ([`Error::HashTableFull`]) rather than looped on.

use crate::Error;

/// Bits per axis of a packed key.
pub const AXIS_BITS: u32 = 21;
/// Coordinates must be in `0..AXIS_LIMIT`.
pub const AXIS_LIMIT: i64 = 1 << AXIS_BITS;
/// The empty-slot marker (never a packed key: bit 63 of a key is 0).
pub const EMPTY: u64 = u64::MAX;

/// Packs three coordinates in `0..AXIS_LIMIT` into one key, or `None` when one is out of range.
#[inline]
pub fn pack(c: [i64; 3]) -> Option<u64> {
    let mut key = 0u64;
    for (axis, &v) in c.iter().enumerate() {
        if !(0..AXIS_LIMIT).contains(&v) {
            return None;
        }
        // In range: 0 <= v < 2^21, so the cast is lossless and the shift stays below 63 bits.
        key |= (v as u64) << (AXIS_BITS * axis as u32);
    }
    Some(key)
}

/// The inverse of [`pack`].
#[inline]
pub fn unpack(key: u64) -> [i64; 3] {
    let m = (1u64 << AXIS_BITS) - 1;
    [
        (key & m) as i64,
        ((key >> AXIS_BITS) & m) as i64,
        ((key >> (2 * AXIS_BITS)) & m) as i64,
    ]
}

#[inline]
fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// A key -> `u32` table over borrowed slots.
pub struct KeyTable<'a> {
    keys: &'a mut [u64],
    vals: &'a mut [u32],
}

impl<'a> KeyTable<'a> {
    /// A cleared table over the first `slots` entries of `keys` and `vals` (fewer when they
    /// are shorter).
    pub fn new(keys: &'a mut [u64], vals: &'a mut [u32], slots: usize) -> Self {
        let mut t = Self { keys, vals };
        t.reset(slots);
        t
    }

    /// Empties the table and shrinks it to `slots` slots (never grows it).
    pub fn reset(&mut self, slots: usize) {
        let n = slots.min(self.keys.len()).min(self.vals.len());
        let keys = core::mem::take(&mut self.keys);
        let vals = core::mem::take(&mut self.vals);
        self.keys = match keys.get_mut(..n) {
            Some(k) => k,
            None => &mut [],
        };
        self.vals = match vals.get_mut(..n) {
            Some(v) => v,
            None => &mut [],
        };
        self.keys.fill(EMPTY);
    }

    /// Number of slots.
    pub fn slots(&self) -> usize {
        self.keys.len()
    }

    /// Home slot of a key. Keys differing only in the two low bits of x (4 neighbouring cells
    /// along x) get consecutive home slots, so the x-neighbours that grid queries look up
    /// together share cache lines; groups are scattered by the hash.
    #[inline]
    fn home(&self, key: u64) -> usize {
        let len = self.keys.len();
        // Multiply-shift reduction: (h * len) >> 64 < len for every h.
        let base = ((u128::from(mix(key & !3)) * len as u128) >> 64) as usize;
        let i = base + (key & 3) as usize;
        if i < len {
            i
        } else if len >= 4 {
            i - len // base < len and key & 3 <= 3, so i < 2 len
        } else {
            // Tiny tables (and len == 0, where every slot access misses: the callers treat
            // that as a full / empty table).
            i.checked_rem(len).unwrap_or(0)
        }
    }

    /// The value of `key`, inserting `value` first when the key is absent. Returns the value
    /// and whether it was inserted.
    ///
    /// # Errors
    /// [`Error::HashTableFull`] when no free slot is found.
    #[inline]
    pub fn get_or_insert(&mut self, key: u64, value: u32) -> Result<(u32, bool), Error> {
        let len = self.keys.len();
        let mut i = self.home(key);
        for _ in 0..len {
            match self.keys.get(i).copied() {
                Some(EMPTY) => {
                    if let (Some(k), Some(v)) = (self.keys.get_mut(i), self.vals.get_mut(i)) {
                        *k = key;
                        *v = value;
                        return Ok((value, true));
                    }
                    return Err(Error::HashTableFull);
                }
                Some(k) if k == key => {
                    return self
                        .vals
                        .get(i)
                        .map(|&v| (v, false))
                        .ok_or(Error::HashTableFull);
                }
                Some(_) => {}
                None => return Err(Error::HashTableFull),
            }
            i += 1;
            if i == len {
                i = 0;
            }
        }
        Err(Error::HashTableFull)
    }

    /// The value of `key`, if present.
    #[inline]
    pub fn get(&self, key: u64) -> Option<u32> {
        let len = self.keys.len();
        let mut i = self.home(key);
        for _ in 0..len {
            match self.keys.get(i).copied() {
                Some(EMPTY) | None => return None,
                Some(k) if k == key => return self.vals.get(i).copied(),
                Some(_) => {}
            }
            i += 1;
            if i == len {
                i = 0;
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pack_roundtrip_and_range() {
        for c in [[0, 0, 0], [1, 2, 3], [AXIS_LIMIT - 1, 0, AXIS_LIMIT - 1]] {
            assert_eq!(unpack(pack(c).unwrap()), c);
        }
        assert_eq!(pack([-1, 0, 0]), None);
        assert_eq!(pack([0, AXIS_LIMIT, 0]), None);
        assert_ne!(pack([AXIS_LIMIT - 1; 3]), Some(EMPTY));
    }

    #[test]
    fn insert_get_and_full() {
        let mut keys = [0u64; 8];
        let mut vals = [0u32; 8];
        let mut t = KeyTable::new(&mut keys, &mut vals, 8);
        for i in 0..8u32 {
            let k = pack([i64::from(i), 7, 1]).unwrap();
            assert_eq!(t.get_or_insert(k, i).unwrap(), (i, true));
            assert_eq!(t.get_or_insert(k, 99).unwrap(), (i, false));
        }
        for i in 0..8u32 {
            assert_eq!(t.get(pack([i64::from(i), 7, 1]).unwrap()), Some(i));
        }
        assert_eq!(t.get(pack([9, 9, 9]).unwrap()), None);
        assert_eq!(
            t.get_or_insert(pack([9, 9, 9]).unwrap(), 8),
            Err(Error::HashTableFull)
        );
        for len in 1..6 {
            let mut keys = [0u64; 6];
            let mut vals = [0u32; 6];
            let mut t = KeyTable::new(&mut keys, &mut vals, len);
            for x in 0..len as i64 {
                let k = pack([x + 3, 1, 2]).unwrap();
                assert_eq!(
                    t.get_or_insert(k, x as u32).unwrap(),
                    (x as u32, true),
                    "len {len}"
                );
            }
            for x in 0..len as i64 {
                assert_eq!(t.get(pack([x + 3, 1, 2]).unwrap()), Some(x as u32));
            }
        }
        let mut none_k: [u64; 0] = [];
        let mut none_v: [u32; 0] = [];
        let mut empty = KeyTable::new(&mut none_k, &mut none_v, 4);
        assert_eq!(empty.get_or_insert(1, 0), Err(Error::HashTableFull));
        assert_eq!(empty.get(1), None);
    }
}
