#![doc = include_str!("../README.md")]
//!
//! # Modules
//! - [`solver`]: the inverse-kinematics math over glam, with no ECS: chains, skeletons, the
//!   Jacobian, the least-squares methods, limits and the solve loop.
//! - [`components`]: [`Bone`](components::Bone), [`IkChain`](components::IkChain),
//!   [`IkTarget`](components::IkTarget), [`IkStatus`](components::IkStatus).
//! - [`plugin`]: [`IkPlugin`](plugin::IkPlugin) and the [`IkSystems`](plugin::IkSystems) sets.
//! - [`prelude`]: everything above a Bevy user needs.

pub mod components;
#[cfg(feature = "gizmos")]
pub mod debug;
#[cfg(feature = "gltf")]
pub mod gltf;
pub mod plugin;
pub mod prelude;
pub mod solver;
mod systems;
