//! Linear response: the stiffness tensor of a frozen state from its contact
//! network, on the elastic branch (every contact sticks) and the sliding
//! branch (contacts at the Coulomb limit or sliding along the loading path
//! slide), without dynamics (see `physics::linear_response`). It starts
//! from the state's probe reference, the same relaxed packing the probes
//! start from, and solves each strain column for the probes' forward sign.
//! The contacts that slide along the loading path are those sliding in the
//! frozen state, at the end of its last loading step: the reference's
//! relaxation at fixed cell lets nearly all of them fall just below the
//! limit (2 to 5 of 11 000 contacts stay at it in the paper's states).

use super::probe::{ForwardSigns, Reference};
use super::{PackingState, StageError};
use crate::physics::linear_response::{Branch, LinearResponse, linear_responses};
use serde::{Deserialize, Serialize};
use std::collections::BTreeSet;

/// The linear-response tensors of one state, one per computed branch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LinearTensor {
    /// One per branch (first: a stored object opens with its length).
    pub responses: Vec<LinearResponse>,
    /// The forward signs the columns were solved for.
    pub forward: ForwardSigns,
}

impl LinearTensor {
    /// The tensor of `branch`, if computed.
    pub fn branch(&self, branch: Branch) -> Option<&LinearResponse> {
        self.responses.iter().find(|r| r.branch == branch)
    }
}

/// Every branch of `branches` at the reference state; `frozen` is the
/// state the reference was relaxed from (its sliding contacts are the
/// loading path's).
pub fn linear(
    reference: &Reference,
    frozen: &PackingState,
    branches: &[Branch],
) -> Result<LinearTensor, StageError> {
    let f = reference.forward;
    // the 23 column is not probed: its sign is the shear convention's (+)
    let signs = [f.e11, f.e22, f.e33, f.e12, f.e13, 1.0];
    let mut network = reference.state.system.network();
    let slid: BTreeSet<(u32, u32)> = frozen
        .system
        .contact_states()
        .into_iter()
        .filter(|c| c.2)
        .map(|c| (c.0, c.1))
        .collect();
    for c in &mut network.contacts {
        c.slid_on_path = slid.contains(&(c.i.min(c.j), c.i.max(c.j)));
    }
    let responses =
        linear_responses(&network, branches, signs).map_err(|e| StageError::Failed {
            stage: "linear",
            message: e.to_string(),
        })?;
    Ok(LinearTensor {
        forward: f,
        responses,
    })
}

impl crate::store::Validate for LinearTensor {
    /// Finite moduli and residuals, one tensor per branch.
    fn validate(&self) -> Result<(), String> {
        for r in &self.responses {
            crate::physics::neighbor::first_non_finite(
                &format!("{} tensor", r.branch.label()),
                r.voigt.iter().flatten(),
            )?;
            if !r.residual.is_finite() {
                return Err(format!(
                    "{} residual {} is not finite",
                    r.branch.label(),
                    r.residual
                ));
            }
        }
        Ok(())
    }
}
