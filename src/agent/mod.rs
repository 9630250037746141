//! Agents. Each one reads top to bottom beside the thesis section it implements.
//!
//! | module | thesis | what |
//! | --- | --- | --- |
//! | [`q_lambda`] | §3.2.2, §3.3.1 | tabular naive Q(λ): control, Benna-Fusi and modified Benna-Fusi |

pub mod q_lambda;

pub use q_lambda::{Consolidation, QLambda, QLambdaParams};
