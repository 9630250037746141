//! Replay buffers (thesis ch. 5): work in progress.
