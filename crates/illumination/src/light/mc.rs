//! Monte Carlo reference for what a light volume approximates (placeholder until written).
