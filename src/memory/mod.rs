//! The three cascades of the thesis: memory kept at many timescales at once, as a chain of
//! stores, each slower and larger than the one before, with flow in both directions between
//! neighbours. Nothing here knows about agents or environments.
//!
//! | module | thesis | the cascade |
//! | --- | --- | --- |
//! | [`synapse`] | ch. 3, Benna-Fusi synapse | variables `u_1 .. u_N` per parameter |
//! | [`replay`] | ch. 5, multi-timescale replay | FIFO sub-buffers at growing timescales |
//!
//! Policy consolidation (ch. 4) joins this module in a later issue.

pub mod replay;
pub mod synapse;

pub use synapse::{BennaFusiChain, ChainError, ChainParams, FlowScaling};
