//! The bottom layer: small helpers every other layer may use, with no dependency on any of them.
//!
//! * [`fs`]: writing a file atomically (temporary sibling, fsync, rename);
//! * [`rng`]: the one seeded generator (SplitMix64) and the normal draws built on it.

pub mod fs;
pub mod rng;
