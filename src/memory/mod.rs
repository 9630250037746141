//! The three cascades of the thesis: memory kept at many timescales at once, as a chain of
//! stores, each slower and larger than the one before, with flow in both directions between
//! neighbours. Nothing here knows about agents or environments.
//!
//! | module | thesis | the cascade |
//! | --- | --- | --- |
//! | [`synapse`] | ch. 3, Benna-Fusi synapse | variables `u_1 .. u_N` per parameter |
//!
//! Policy consolidation (ch. 4) and multi-timescale replay (ch. 5) join this module in later
//! issues.

pub mod synapse;

pub use synapse::{BennaFusiChain, ChainError, ChainParams};
