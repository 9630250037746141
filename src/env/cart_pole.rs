//! CartPole-v1 (work in progress).
