//! [`IkPlugin`] and the [`IkSystems`] sets.

use bevy::app::AnimationSystems;
use bevy::prelude::*;
use bevy::transform::TransformSystems;

use crate::components::{
    Bone, ChainRole, IkChain, IkChainByName, IkPin, IkPinStatus, IkPriority, IkProblem, IkProblemReported,
    IkRoot, IkRootMotion, IkStatus, IkStopReason, IkTarget,
};
use crate::systems;

/// Adds inverse kinematics to an app.
///
/// Works with `DefaultPlugins` or with `MinimalPlugins` + `TransformPlugin`. Every frame, in
/// [`PostUpdate`], after [`AnimationSystems`] and before [`TransformSystems::Propagate`]:
/// 1. [`IkSystems::Prepare`]: [`IkChainByName`]s whose bones exist become [`IkChain`]s, and
///    bones without a rest rotation take their `Transform`'s. (A `Bone` added before
///    [`AnimationSystems`] takes its rest there, before animation, so a clip playing from that
///    frame does not become the rest; one added after animation in the frame takes the animated
///    pose as its rest, unless [`Bone::with_rest`](crate::components::Bone::with_rest) gives one.)
/// 2. [`IkSystems::Solve`]: every [`IkChain`] is read into plain data, grouped by skeleton
///    (hierarchy root), and solved: skeletons in parallel on the compute task pool. On one
///    skeleton, chains whose paths share a movable bone (two hands from the spine) or where one
///    moves a bone above the other's start (hips to hand beside thigh to foot), all chains of
///    a skeleton with [`IkPin`]s or [`IkRootMotion`], and a chain with an orientation goal, a
///    look-at or a pole, are solved as full-body problems ([`solver::body`](crate::solver::body));
///    the other chains one after the other in increasing [`IkChain::order`], then spawn order (entity index);
/// 3. [`IkSystems::Writeback`]: changed bone rotations, a pinned skeleton's root and every
///    [`IkStatus`] are written.
///
/// So IK starts from this frame's animated pose and targets, and the skin draws its result in the
/// same frame. Debug drawing is a separate plugin (`IkGizmosPlugin`, feature `gizmos`).
#[derive(Debug, Clone)]
pub struct IkPlugin {
    /// Solve different skeletons in parallel on the compute task pool (default `true`; needs
    /// the `multi_threaded` feature to use more than one thread).
    pub parallel: bool,
}

impl Default for IkPlugin {
    fn default() -> Self {
        Self { parallel: true }
    }
}

/// The phases of IK in [`PostUpdate`], chained in this order.
#[derive(SystemSet, Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum IkSystems {
    /// Turn resolvable [`IkChainByName`]s into chains and capture rest rotations of new bones.
    Prepare,
    /// Gather chains and solve them.
    Solve,
    /// Write rotations and statuses back.
    Writeback,
}

impl Plugin for IkPlugin {
    fn build(&self, app: &mut App) {
        app.register_type::<Bone>()
            .register_type::<IkChain>()
            .register_type::<IkChainByName>()
            .register_type::<IkTarget>()
            .register_type::<IkPin>()
            .register_type::<IkPinStatus>()
            .register_type::<IkRoot>()
            .register_type::<IkRootMotion>()
            .register_type::<IkStatus>()
            .register_type::<IkProblem>()
            .register_type::<ChainRole>()
            .register_type::<IkPriority>()
            .register_type::<IkStopReason>()
            .add_message::<IkProblemReported>()
            .init_resource::<systems::IkFrame>()
            .insert_resource(systems::IkConfig { parallel: self.parallel })
            .configure_sets(
                PostUpdate,
                (IkSystems::Prepare, IkSystems::Solve, IkSystems::Writeback)
                    .chain()
                    .after(AnimationSystems)
                    .before(TransformSystems::Propagate),
            )
            .add_systems(PostUpdate, systems::capture_rest_before_animation.before(AnimationSystems))
            .add_systems(
                PostUpdate,
                (
                    (systems::resolve_chains_by_name, systems::capture_rest)
                        .chain()
                        .in_set(IkSystems::Prepare),
                    (systems::gather_chains, systems::solve_chains).chain().in_set(IkSystems::Solve),
                    systems::write_back.in_set(IkSystems::Writeback),
                ),
            );
        #[cfg(feature = "gltf")]
        crate::gltf::plugin(app);
        #[cfg(feature = "asf")]
        crate::asf::plugin(app);
    }
}
