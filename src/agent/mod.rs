//! Agents. Each one reads top to bottom beside the thesis section it implements.
//!
//! | module | thesis | what |
//! | --- | --- | --- |
//! | [`q_lambda`] | §3.2.2, §3.3.1 | tabular naive Q(λ): control, Benna-Fusi and modified Benna-Fusi |
//! | [`soft_q`] | §3.2.2, §3.3.2–3.3.3 | soft Q-learning with task gains/biases: control and Benna-Fusi deep agents |
//! | [`ppo`] | §4.2.1, §4.3.2 | PPO (clipped, fixed-KL, adaptive-KL) and policy consolidation |
//! | [`sac`] | §5.2.1, §5.3.2 | soft actor-critic, with the MTR-IRM policy penalty |

pub mod ppo;
pub mod q_lambda;
pub mod sac;
pub mod soft_q;

pub use q_lambda::{Consolidation, QLambda, QLambdaParams};
