//! Egocentric Voxel Lifting (EVL) in candle.
