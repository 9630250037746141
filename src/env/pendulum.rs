//! Pendulum-v1 (work in progress).
