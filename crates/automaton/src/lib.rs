//! The cloud cellular automaton (paper §2; Nagel & Raschke 1992, Dobashi 1998/2000), bit-packed
//! 64 cells per word along x.

use nimbus_core::{BitGrid, Dims};

/// The automaton's state at one step.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct State {
    pub dims: Dims,
    pub step: u64,
    pub hum: BitGrid,
    pub act: BitGrid,
    pub cld: BitGrid,
    pub ext: BitGrid,
    /// Extinction countdown, bit-sliced: `timer[b]` holds bit b of each cell's remaining count.
    pub timer: Vec<BitGrid>,
}
