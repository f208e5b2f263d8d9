//! `rovctl demo`: the main job on the built-in plant. (Being written.)

pub mod children;
pub mod mission;
#[cfg(feature = "plots")]
pub mod plot;
pub mod record;
pub mod summary;
