//! Networks and optimisers as named flat `f32` tensors, for safetensors checkpoints.
//!
//! A checkpoint stores every vector a network's training touches: the shared parameters, the
//! task gains and biases, and Adam's moments (a Benna-Fusi chain's hidden variables are one
//! more flat vector, [`crate::memory::BennaFusiChain::hidden_all`]). These helpers name them
//! `<prefix>.params`, `<prefix>.task_params`, `<prefix>.m`, `<prefix>.v`, and restore them
//! with length checks, so a resumed run continues bit for bit. Adam's step count is a small
//! integer and belongs in the checkpoint's JSON state, not in a tensor.
//! (`experiment::rundir::save_checkpoint` writes the tensors; this module knows no files.)

use std::borrow::Cow;
use std::collections::HashMap;

use thiserror::Error;

use super::{Adam, Mlp};

/// Why a tensor could not be restored.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum TensorError {
    /// The checkpoint has no tensor of that name.
    #[error("checkpoint lacks tensor `{0}`")]
    Missing(String),
    /// The tensor's length differs from the model's (a different config).
    #[error("checkpoint tensor `{name}` has {found} values, the model needs {expected}")]
    Length {
        /// Tensor name.
        name: String,
        /// Length in the checkpoint.
        found: usize,
        /// Length the model needs.
        expected: usize,
    },
}

/// A named tensor: borrowed from the model, or owned where it is gathered for the checkpoint
/// (a replay field collected from its slab).
pub type Named<'a> = (String, Cow<'a, [f32]>);

/// The network's tensors: `<prefix>.params` and `<prefix>.task_params`.
pub fn mlp_tensors<'a>(prefix: &str, net: &'a Mlp) -> Vec<Named<'a>> {
    vec![
        (format!("{prefix}.params"), Cow::Borrowed(net.params())),
        (
            format!("{prefix}.task_params"),
            Cow::Borrowed(net.task_params()),
        ),
    ]
}

/// Adam's moments: `<prefix>.m` and `<prefix>.v`.
pub fn adam_tensors<'a>(prefix: &str, adam: &'a Adam) -> Vec<Named<'a>> {
    vec![
        (format!("{prefix}.m"), Cow::Borrowed(&adam.m[..])),
        (format!("{prefix}.v"), Cow::Borrowed(&adam.v[..])),
    ]
}

/// Copy the tensor `name` from `tensors` into `dst` (same length required).
pub fn restore_into(
    tensors: &HashMap<String, Vec<f32>>,
    name: &str,
    dst: &mut [f32],
) -> Result<(), TensorError> {
    let src = tensors
        .get(name)
        .ok_or_else(|| TensorError::Missing(name.to_string()))?;
    if src.len() != dst.len() {
        return Err(TensorError::Length {
            name: name.to_string(),
            found: src.len(),
            expected: dst.len(),
        });
    }
    dst.copy_from_slice(src);
    Ok(())
}

/// Restore a network saved by [`mlp_tensors`].
pub fn restore_mlp(
    tensors: &HashMap<String, Vec<f32>>,
    prefix: &str,
    net: &mut Mlp,
) -> Result<(), TensorError> {
    restore_into(tensors, &format!("{prefix}.params"), net.params_mut())?;
    restore_into(
        tensors,
        &format!("{prefix}.task_params"),
        net.task_params_mut(),
    )
}

/// Restore Adam's moments saved by [`adam_tensors`] and its step count `t`.
pub fn restore_adam(
    tensors: &HashMap<String, Vec<f32>>,
    prefix: &str,
    adam: &mut Adam,
    t: u64,
) -> Result<(), TensorError> {
    restore_into(tensors, &format!("{prefix}.m"), &mut adam.m)?;
    restore_into(tensors, &format!("{prefix}.v"), &mut adam.v)?;
    adam.t = t;
    Ok(())
}

/// Own a list of named tensors (tests, and callers that need a map).
pub fn to_map(named: &[Named<'_>]) -> HashMap<String, Vec<f32>> {
    named.iter().map(|(n, t)| (n.clone(), t.to_vec())).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::AdamParams;

    #[test]
    fn network_and_adam_round_trip() {
        let mut rng = crate::rng::stream(0, "ck");
        let mut net = Mlp::new(&[3, 5, 2], 2, &mut rng);
        let mut adam = Adam::new(net.params().len(), AdamParams::default());
        let g = vec![0.1f32; net.params().len()];
        adam.step(net.params_mut(), &g);
        let mut named = mlp_tensors("q", &net);
        named.extend(adam_tensors("adam", &adam));
        let map = to_map(&named);
        let mut net2 = Mlp::new(&[3, 5, 2], 2, &mut crate::rng::stream(1, "other"));
        let mut adam2 = Adam::new(net2.params().len(), AdamParams::default());
        restore_mlp(&map, "q", &mut net2).unwrap();
        restore_adam(&map, "adam", &mut adam2, adam.t).unwrap();
        assert_eq!(net2, net);
        assert_eq!(adam2, adam);
        let mut small = Mlp::new(&[3, 4, 2], 2, &mut rng);
        assert!(matches!(
            restore_mlp(&map, "q", &mut small),
            Err(TensorError::Length { .. })
        ));
        assert_eq!(
            restore_mlp(&map, "target", &mut net2),
            Err(TensorError::Missing("target.params".into()))
        );
    }
}
