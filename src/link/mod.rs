//! `link`: see the architecture table in README.md. (Being written.)
