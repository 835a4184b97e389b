#![doc = include_str!("../README.md")]
//!
//! # Modules
//! - [`solver`]: the inverse-kinematics math over glam, with no ECS: chains, skeletons, the
//!   Jacobian, the least-squares methods, limits and the solve loop.
//! - [`components`]: [`Bone`](components::Bone), [`IkChain`](components::IkChain),
//!   [`IkTarget`](components::IkTarget), [`IkStatus`](components::IkStatus).
//! - [`plugin`]: [`IkPlugin`](plugin::IkPlugin) and the [`IkSystems`](plugin::IkSystems) sets.
//! - [`rig`]: humanoid presets: body part from a bone name, limits and hinge axes from the rest
//!   pose.
//! - `asf` (feature `asf`, default): Acclaim ASF skeletons and AMC motions.
//! - `gltf` (feature `gltf`): bones from glTF node extras when a scene spawns, and from humanoid
//!   presets when its root has `IkRig::humanoid()`.
//! - `debug` (feature `gizmos`): debug drawing, `IkGizmosPlugin` and its `IkGizmos` settings.
//! - `ui` (feature `egui`): the live tuning panel, `IkEguiPlugin`.
//! - [`prelude`]: everything above a Bevy user needs.

#[cfg(feature = "asf")]
pub mod asf;
pub mod components;
#[cfg(feature = "gizmos")]
pub mod debug;
#[cfg(feature = "gltf")]
pub mod gltf;
pub mod plugin;
pub mod prelude;
pub mod rig;
pub mod solver;
mod systems;
#[cfg(feature = "egui")]
pub mod ui;
