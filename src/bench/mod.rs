//! `bench`: see the architecture table in README.md. (Being written.)

pub mod mpc;
