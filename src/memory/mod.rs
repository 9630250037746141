//! The three cascades of the thesis: memory kept at many timescales at once, as a chain of
//! stores, each slower and larger than the one before, with flow in both directions between
//! neighbours. Nothing here knows about agents or environments.
//!
//! | module | thesis | the cascade |
//! | --- | --- | --- |
//! | [`synapse`] | ch. 3, Benna-Fusi synapse | variables `u_1 .. u_N` per parameter |
//! | [`policy`] | ch. 4, policy consolidation | policies `π_1 .. π_N`, KL-linked |
//! | [`replay`] | ch. 5, multi-timescale replay | FIFO sub-buffers at growing timescales |

pub mod policy;
pub mod replay;
pub mod synapse;

pub use synapse::{BennaFusiChain, ChainError, ChainParams, FlowScaling};
