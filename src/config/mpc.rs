//! Configuration for the MPC: raw TOML structs and their validation. (Being written.)

/// Shipped `config/` documents of this area, embedded in the binary.
pub const BUILTIN: &[(&str, &str)] = &[];
