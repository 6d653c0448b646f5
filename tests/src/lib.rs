//! End-to-end tests of the egovox workspace: the `egovox` binary runs as separate processes
//! (replayer, recorder, inspect, control) that talk over loopback TCP zenoh, and the tests check
//! what reaches the files and the bus: counts, bytes, order and error messages.
//!
//! The tests live in `tests/*.rs`, their shared helpers in `tests/common/mod.rs`; this library is
//! empty on purpose.
