//! Shared helpers of the model tests: the reference fixtures (discovery, loading, tolerances).

#![allow(dead_code)]

pub mod fixtures;
