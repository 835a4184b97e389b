//! Rig helpers for spawned scenes (feature `gltf`): find bones by [`Name`] once a glTF scene is
//! ready and attach [`Bone`] components to them.
//!
//! ```no_run
//! use bevy::prelude::*;
//! use bevy::world_serialization::WorldAssetRoot;
//! use bevy_jacobian_ik::gltf::IkRig;
//! use bevy_jacobian_ik::prelude::*;
//!
//! fn spawn_fox(mut commands: Commands, assets: Res<AssetServer>) {
//!     commands.spawn((
//!         WorldAssetRoot(assets.load("fox/Fox.glb#Scene0")),
//!         IkRig::default()
//!             .with_bone("b_RightUpperArm_06", Bone::new(Dof::XYZ))
//!             .with_bone("b_RightForeArm_07", Bone::new(Dof::Z)),
//!     ));
//! }
//! ```

use bevy::prelude::*;
use bevy::world_serialization::WorldInstanceReady;

use crate::components::Bone;

/// Bones to attach by name to the descendants of this entity once its scene instance is ready
/// (on [`WorldInstanceReady`]). A bone without a rest rotation takes the node's rotation in the
/// freshly spawned scene (its bind pose), not a later animated one.
#[derive(Component, Clone, Debug, Default, PartialEq, Reflect)]
#[reflect(Component, Debug, PartialEq, Default)]
pub struct IkRig {
    /// `(node name, bone)` pairs.
    pub bones: Vec<(String, Bone)>,
}

impl IkRig {
    /// Adds a bone for the node named `name`.
    #[must_use]
    pub fn with_bone(mut self, name: impl Into<String>, bone: Bone) -> Self {
        self.bones.push((name.into(), bone));
        self
    }
}

/// Written on an [`IkRig`] entity when its scene is ready and the bones are attached.
#[derive(Component, Clone, Debug, Default, PartialEq, Reflect)]
#[reflect(Component, Debug, PartialEq, Default)]
pub struct IkRigReady {
    /// Names of [`IkRig::bones`] that no descendant has (a warning is logged for each).
    pub missing: Vec<String>,
}

/// The first descendant of `root` (breadth first, `root` included) named `name`.
#[must_use]
pub fn find_named(
    root: Entity,
    name: &str,
    children: &Query<&Children>,
    names: &Query<&Name>,
) -> Option<Entity> {
    let mut queue = std::collections::VecDeque::from([root]);
    while let Some(e) = queue.pop_front() {
        if names.get(e).is_ok_and(|n| n.as_str() == name) {
            return Some(e);
        }
        if let Ok(c) = children.get(e) {
            queue.extend(c.iter());
        }
    }
    None
}

fn attach_rig(
    ready: On<WorldInstanceReady>,
    rigs: Query<&IkRig>,
    children: Query<&Children>,
    names: Query<&Name>,
    transforms: Query<&Transform>,
    mut commands: Commands,
) {
    let root = ready.entity;
    let Ok(rig) = rigs.get(root) else { return };
    let mut missing = Vec::new();
    for (name, bone) in &rig.bones {
        match find_named(root, name, &children, &names) {
            Some(entity) => {
                let mut bone = bone.clone();
                if bone.rest.is_none() {
                    bone.rest = transforms.get(entity).ok().map(|t| t.rotation);
                }
                commands.entity(entity).insert(bone);
            }
            None => {
                warn!("IkRig on {root}: no node named {name:?} in the spawned scene");
                missing.push(name.clone());
            }
        }
    }
    commands.entity(root).insert(IkRigReady { missing });
}

/// Registers the rig types and the observer.
pub(crate) fn plugin(app: &mut App) {
    app.register_type::<IkRig>().register_type::<IkRigReady>().add_observer(attach_rig);
}
