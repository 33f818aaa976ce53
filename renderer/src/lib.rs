//! Offscreen renderer of the downward RGB-D cameras (see issue #3; not yet implemented).
