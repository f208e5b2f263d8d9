//! `rovctl demo`: the main job on the built-in plant. (Being written.)
