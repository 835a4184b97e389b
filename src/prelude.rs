//! `use bevy_jacobian_ik::prelude::*;` brings the plugin, the components and the solver types a
//! Bevy user needs.

pub use crate::components::{
    Bone, ChainRole, IkChain, IkChainByName, IkPin, IkPinStatus, IkPriority, IkProblem, IkProblemReported,
    IkRoot, IkRootMotion, IkSolver, IkStatus, IkStopReason, IkTarget,
};
#[cfg(feature = "gizmos")]
pub use crate::debug::{IkGizmos, IkGizmosPlugin};
#[cfg(feature = "gltf")]
pub use crate::gltf::{IkRig, IkRigReady};
pub use crate::plugin::{IkPlugin, IkSystems};
pub use crate::solver::Dof;
#[cfg(feature = "egui")]
pub use crate::ui::IkEguiPlugin;
