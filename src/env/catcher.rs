//! Catcher (work in progress).
