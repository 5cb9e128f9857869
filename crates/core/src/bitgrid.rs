//! A packed boolean field: 64 cells per `u64` along x, rows of `words_per_row` words,
//! row `(k·ny + j)`. Bits past `nx` in a row's last word are always zero.

use crate::{Dims, Error, Result};

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BitGrid {
    dims: Dims,
    wpr: usize,
    words: Vec<u64>,
}

impl BitGrid {
    pub fn zeros(dims: Dims) -> BitGrid {
        let wpr = dims.nx.div_ceil(64);
        BitGrid { dims, wpr, words: vec![0; wpr * dims.ny * dims.nz] }
    }

    pub fn dims(&self) -> Dims {
        self.dims
    }

    /// Words per row along x: `ceil(nx / 64)`.
    pub fn words_per_row(&self) -> usize {
        self.wpr
    }

    /// Mask of the valid bits in a row's last word.
    pub fn last_word_mask(&self) -> u64 {
        match self.dims.nx % 64 {
            0 => !0,
            r => (1u64 << r) - 1,
        }
    }

    pub fn words(&self) -> &[u64] {
        &self.words
    }

    /// Mutable words; callers must keep the bits past `nx` zero (see [`BitGrid::clear_padding`]).
    pub fn words_mut(&mut self) -> &mut [u64] {
        &mut self.words
    }

    /// Row `(j, k)` as a slice of words.
    #[inline]
    pub fn row(&self, j: usize, k: usize) -> &[u64] {
        let s = (k * self.dims.ny + j) * self.wpr;
        &self.words[s..s + self.wpr]
    }

    #[inline]
    pub fn row_mut(&mut self, j: usize, k: usize) -> &mut [u64] {
        let s = (k * self.dims.ny + j) * self.wpr;
        &mut self.words[s..s + self.wpr]
    }

    #[inline]
    pub fn get(&self, i: usize, j: usize, k: usize) -> bool {
        let w = self.words[(k * self.dims.ny + j) * self.wpr + i / 64];
        (w >> (i % 64)) & 1 == 1
    }

    #[inline]
    pub fn set(&mut self, i: usize, j: usize, k: usize, v: bool) {
        let idx = (k * self.dims.ny + j) * self.wpr + i / 64;
        let bit = 1u64 << (i % 64);
        if v {
            self.words[idx] |= bit;
        } else {
            self.words[idx] &= !bit;
        }
    }

    /// Zero the bits past `nx` in every row (restores the invariant after word-level writes).
    pub fn clear_padding(&mut self) {
        let m = self.last_word_mask();
        if m != !0 {
            for row in self.words.chunks_exact_mut(self.wpr) {
                *row.last_mut().expect("wpr >= 1") &= m;
            }
        }
    }

    pub fn count_ones(&self) -> u64 {
        self.words.iter().map(|w| w.count_ones() as u64).sum()
    }

    /// One byte per cell, x fastest, values 0/1.
    pub fn to_bytes(&self) -> Vec<u8> {
        let d = self.dims;
        let mut out = vec![0u8; d.cells()];
        for k in 0..d.nz {
            for j in 0..d.ny {
                let row = self.row(j, k);
                let base = d.index(0, j, k);
                for i in 0..d.nx {
                    out[base + i] = ((row[i / 64] >> (i % 64)) & 1) as u8;
                }
            }
        }
        out
    }

    /// From one byte per cell (x fastest); any value other than 0 and 1 is an error.
    pub fn from_bytes(dims: Dims, bytes: &[u8]) -> Result<BitGrid> {
        if bytes.len() != dims.cells() {
            return Err(Error::new(format!(
                "expected {} cells for a {dims} grid, got {}",
                dims.cells(),
                bytes.len()
            )));
        }
        let mut g = BitGrid::zeros(dims);
        for k in 0..dims.nz {
            for j in 0..dims.ny {
                for i in 0..dims.nx {
                    match bytes[dims.index(i, j, k)] {
                        0 => {}
                        1 => g.set(i, j, k, true),
                        v => {
                            return Err(Error::new(format!(
                                "cell ({i}, {j}, {k}) holds {v}; a boolean variable holds 0 or 1"
                            )))
                        }
                    }
                }
            }
        }
        Ok(g)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bytes_roundtrip_and_padding() {
        let d = Dims::new(70, 3, 2, 1.0).unwrap();
        let mut g = BitGrid::zeros(d);
        g.set(69, 2, 1, true);
        g.set(0, 0, 0, true);
        assert_eq!(g.words_per_row(), 2);
        assert_eq!(g.count_ones(), 2);
        let b = g.to_bytes();
        assert_eq!(BitGrid::from_bytes(d, &b).unwrap(), g);
        g.words_mut()[1] = !0;
        g.clear_padding();
        assert_eq!(g.words()[1], (1 << 6) - 1);
        assert!(BitGrid::from_bytes(d, &vec![2; d.cells()]).is_err());
    }
}
