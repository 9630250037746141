//! Agents. Each one reads top to bottom beside the thesis section it implements.
//!
//! | module | thesis | what |
//! | --- | --- | --- |
//! | [`q_lambda`] | §3.2.2, §3.3.1 | tabular naive Q(λ): control, Benna-Fusi and modified Benna-Fusi |
//! | [`sac`] | §5.2.1, §5.3.2 | soft actor-critic, with the MTR-IRM policy penalty |

pub mod q_lambda;
pub mod sac;

pub use q_lambda::{Consolidation, QLambda, QLambdaParams};
