//! glTF rigs (feature `gltf`): [`Bone`]s from node extras or from name presets, attached when a
//! scene instance is ready.
//!
//! Every spawned glTF scene is read, with no user code: a node whose `extras` hold an `ik` object
//! gets a [`Bone`] from it (the schema is in the crate's README, section "IK data in glTF
//! extras"). Skeletons without extras can take the humanoid presets of [`crate::rig`]
//! (Mixamo, VRM, Blender, CMU, 3ds Max Biped, the Unreal mannequin, Human IK and the bundled
//! model's names) or explicit bones by name through
//! [`IkRig`] on the scene's root:
//!
//! ```no_run
//! use bevy::prelude::*;
//! use bevy::world_serialization::WorldAssetRoot;
//! use bevy_jacobian_ik::gltf::IkRig;
//! use bevy_jacobian_ik::prelude::*;
//!
//! fn spawn(mut commands: Commands, assets: Res<AssetServer>) {
//!     let character = commands
//!         .spawn((WorldAssetRoot(assets.load("character.glb#Scene0")), IkRig::humanoid()))
//!         .id();
//!     let target = commands.spawn((Transform::from_xyz(0.4, 1.3, 0.3), IkTarget::default())).id();
//!     // Resolved once the scene is ready; a missing name is reported on `IkStatus`.
//!     commands.spawn(IkChainByName::new(character, "RightUpperArm", "RightHand", target));
//! }
//! ```
//!
//! Which bone wins when several sources name one node: [`IkRig::bones`], then the node's extras,
//! then the preset. A node that already has a [`Bone`] keeps it.

use bevy::ecs::entity::EntityHashMap;
use bevy::gltf::GltfExtras;
use bevy::math::Affine3A;
use bevy::prelude::*;
use bevy::world_serialization::WorldInstanceReady;
use serde_json::Value;

use crate::components::{Bone, IkRoot, IkRootMotion};
use crate::rig::{self, BodyPart, BoneGeometry, Side};
use crate::solver::{ALL_EULER_ORDERS, Dof};
use crate::systems::find_descendant;

/// Bones to attach to the descendants of this entity once its scene instance is ready (on
/// [`WorldInstanceReady`]). A bone without a rest rotation takes the node's rotation in the freshly
/// spawned scene (its bind pose), not a later animated one.
#[derive(Component, Clone, Debug, Default, PartialEq, Reflect)]
#[reflect(Component, Debug, PartialEq, Default)]
pub struct IkRig {
    /// `(node name, bone)` pairs.
    pub bones: Vec<(String, Bone)>,
    /// Give every node whose name [`rig::classify`] recognises, and that has no other bone, the
    /// humanoid preset's [`Bone`] ([`rig::preset_bone`]).
    pub humanoid_preset: bool,
}

impl IkRig {
    /// The humanoid presets for every recognised bone name.
    #[must_use]
    pub fn humanoid() -> Self {
        Self { bones: Vec::new(), humanoid_preset: true }
    }

    /// Adds a bone for the node named `name`.
    #[must_use]
    pub fn with_bone(mut self, name: impl Into<String>, bone: Bone) -> Self {
        self.bones.push((name.into(), bone));
        self
    }
}

/// Written on the root of every spawned scene once its bones are attached: the entity with the
/// `WorldAssetRoot`, or the parent it was spawned under. A scene spawned without one
/// (`WorldInstanceSpawner::spawn`) has no root: its nodes get no bones and no report.
#[derive(Component, Clone, Debug, Default, PartialEq, Reflect)]
#[reflect(Component, Debug, PartialEq, Default)]
pub struct IkRigReady {
    /// Names of [`IkRig::bones`] that no descendant has (a warning is logged for each).
    pub missing: Vec<String>,
    /// How many bones were added from node extras (not counting nodes that [`IkRig::bones`]
    /// names, or that already had a [`Bone`]).
    pub from_extras: usize,
    /// How many bones were added from the humanoid preset (not counting nodes that had one
    /// from the rig or their extras, or already had a [`Bone`]).
    pub from_preset: usize,
    /// Nodes whose `extras.ik` could not be read, with the reason (a warning is logged for each).
    pub invalid_extras: Vec<(String, String)>,
}

/// The first descendant of `root` (breadth first, `root` included) named `name`, or else the
/// first whose name after a `namespace:` prefix is `name` (so `"RightHand"` finds
/// `"mixamorig:RightHand"`). [`IkRig::with_bone`] names are found so (a bone written for one
/// exporter's axes is not put on another's by body part, as an
/// [`IkChainByName`](crate::components::IkChainByName) may find its bones).
#[must_use]
pub fn find_named(
    root: Entity,
    name: &str,
    children: &Query<&Children>,
    names: &Query<&Name>,
) -> Option<Entity> {
    crate::systems::find_named(root, name, children, names)
}

/// Reads the `ik` object of a node's glTF extras (see the README for the schema) into a
/// [`Bone`]. `Ok(None)` when the extras have no `ik` key.
///
/// # Errors
/// A message naming the field when the JSON is malformed or a value is out of range.
pub fn bone_from_extras(extras: &str) -> Result<Option<Bone>, String> {
    let value: Value = serde_json::from_str(extras).map_err(|e| format!("extras are not JSON: {e}"))?;
    let Some(ik) = value.get("ik") else { return Ok(None) };
    let ik = ik.as_object().ok_or("`ik` must be an object")?;
    // A misspelt key would otherwise leave its setting at the default without a word.
    const KEYS: [&str; 6] = ["dof", "min", "max", "stiffness", "euler", "frame"];
    if let Some(key) = ik.keys().find(|k| !KEYS.contains(&k.as_str())) {
        return Err(format!("unknown key `ik.{key}` (expected dof, min, max, stiffness, euler, frame)"));
    }
    let dof = match ik.get("dof") {
        None => return Err("`ik.dof` is missing (a string such as \"xz\", or \"\" for rigid)".into()),
        Some(Value::String(s)) => {
            let mut dof = Dof::NONE;
            for c in s.chars() {
                dof |= match c.to_ascii_lowercase() {
                    'x' => Dof::X,
                    'y' => Dof::Y,
                    'z' => Dof::Z,
                    _ => return Err(format!("`ik.dof` {s:?}: only the letters x, y and z are allowed")),
                };
            }
            dof
        }
        Some(_) => return Err("`ik.dof` must be a string such as \"xyz\"".into()),
    };
    // A JSON number as f32; one beyond f32's range is an error rather than an infinite limit.
    let number = |key: &str, n: &serde_json::Number| -> Result<f32, String> {
        let v = n.as_f64().map_or(f32::NAN, |v| v as f32);
        if v.is_finite() {
            Ok(v)
        } else {
            Err(format!("`ik.{key}` holds {n}, which is not a finite 32-bit number"))
        }
    };
    let triple = |key: &str, default: f32| -> Result<Vec3, String> {
        match ik.get(key) {
            None => Ok(Vec3::splat(default)),
            Some(Value::Number(n)) => number(key, n).map(Vec3::splat),
            Some(Value::Array(a)) if a.len() == 3 => {
                let mut out = [default; 3];
                for (o, v) in out.iter_mut().zip(a) {
                    match v {
                        Value::Null => {}
                        Value::Number(n) => *o = number(key, n)?,
                        _ => return Err(format!("`ik.{key}` must hold numbers (or null for none)")),
                    }
                }
                Ok(Vec3::from(out))
            }
            Some(_) => Err(format!("`ik.{key}` must be a number or an array of 3 numbers")),
        }
    };
    let min = triple("min", f32::NEG_INFINITY)?;
    let max = triple("max", f32::INFINITY)?;
    let stiffness = triple("stiffness", 1.0)?;
    // Every axis is checked, free or not: the panel can free a locked one later, and wrong
    // data is wrong wherever it is.
    for axis in 0..3 {
        if min[axis].is_nan() || max[axis].is_nan() || min[axis] > max[axis] {
            return Err(format!("`ik.min` > `ik.max` on angle {axis} ({} > {})", min[axis], max[axis]));
        }
        // Its reciprocal, the angle's weight, must be finite too (1e-39 is not a stiffness).
        if !(stiffness[axis] > 0.0 && stiffness[axis].is_finite() && stiffness[axis].recip().is_finite()) {
            return Err(format!(
                "`ik.stiffness` must be positive and finite (with a finite reciprocal), got {}",
                stiffness[axis]
            ));
        }
    }
    let euler = match ik.get("euler") {
        None => EulerRot::XYZ,
        // Any of glam's 24 orders, by its variant's name (`XYZ`, the proper `ZXZ`, the extrinsic
        // `XYZEx`), case ignored.
        Some(Value::String(s)) => {
            match ALL_EULER_ORDERS.into_iter().find(|o| format!("{o:?}").eq_ignore_ascii_case(s)) {
                Some(order) => order,
                None => {
                    return Err(format!(
                        "`ik.euler` {s:?}: expected a glam `EulerRot` name, such as XYZ, ZXZ or XYZEx (24 of them)"
                    ));
                }
            }
        }
        Some(_) => return Err("`ik.euler` must be a string such as \"XYZ\"".into()),
    };
    // `to_radians` is one multiplication by π/180: it cannot overflow a finite limit.
    let mut bone = Bone::new(dof)
        .with_limits(min.map(f32::to_radians), max.map(f32::to_radians))
        .with_stiffness(stiffness)
        .with_euler(euler);
    if let Some(frame) = ik.get("frame") {
        let q = frame
            .as_array()
            .filter(|a| a.len() == 4)
            .and_then(|a| a.iter().map(|v| v.as_f64().map(|x| x as f32)).collect::<Option<Vec<f32>>>())
            .map(|v| Vec4::new(v[0], v[1], v[2], v[3]))
            // Scaled by its largest component first: neither tiny nor huge values lose it.
            .filter(|q| q.is_finite() && q.abs().max_element() > 0.0)
            .map(|q| q / q.abs().max_element())
            .and_then(Vec4::try_normalize)
            .map(Quat::from_vec4)
            .ok_or("`ik.frame` must be a non-zero quaternion [x, y, z, w]")?;
        bone = bone.with_frame(q);
    }
    Ok(Some(bone))
}

/// Rest-pose world transforms of a scene's nodes, relative to its root.
fn rest_world(
    root: Entity,
    children: &Query<&Children>,
    transforms: &Query<&Transform>,
) -> EntityHashMap<Affine3A> {
    let mut world = EntityHashMap::default();
    let mut stack = vec![(root, Affine3A::IDENTITY)];
    while let Some((e, parent)) = stack.pop() {
        let here = parent
            * transforms.get(e).map_or(Affine3A::IDENTITY, |t| {
                Transform { rotation: unit_rotation(t.rotation), ..*t }.compute_affine()
            });
        // Each node once: a cyclic hierarchy ends instead of growing the stack without end.
        if world.contains_key(&e) {
            continue;
        }
        world.insert(e, here);
        if let Ok(c) = children.get(e) {
            stack.extend(c.iter().map(|child| (child, here)));
        }
    }
    world
}

/// `rotation` normalised, as the solver reads it (a file's rotation that is not a unit
/// quaternion would scale the frames the presets measure in), or the identity for a zero or
/// non-finite one (the solver reports that bone's rotation when it is used).
fn unit_rotation(rotation: Quat) -> Quat {
    let length = rotation.length();
    if length.is_finite() && length > 0.0 { rotation / length } else { Quat::IDENTITY }
}

/// World rotation of an affine frame (scale removed).
fn rotation_of(a: &Affine3A) -> Quat {
    let (_, rotation, _) = a.to_scale_rotation_translation();
    if rotation.is_finite() { rotation.normalize() } else { Quat::IDENTITY }
}

/// The queries the presets read.
struct PresetInput<'a, 'w, 's> {
    root: Entity,
    children: &'a Query<'w, 's, &'static Children>,
    names: &'a Query<'w, 's, &'static Name>,
    transforms: &'a Query<'w, 's, &'static Transform>,
    parents: &'a Query<'w, 's, &'static ChildOf>,
}

/// Preset bones for every recognised node under `root`.
fn preset_bones(input: &PresetInput<'_, '_, '_>) -> Vec<(Entity, Bone)> {
    let world = rest_world(input.root, input.children, input.transforms);
    let classes: Vec<(Entity, rig::BoneClass)> = world
        .keys()
        .filter_map(|&e| input.names.get(e).ok().and_then(|n| rig::classify(n)).map(|c| (e, c)))
        .collect();
    let position = |e: Entity| world.get(&e).map_or(Vec3::ZERO, |a| Vec3::from(a.translation));
    let find = |part: BodyPart, side: Side| {
        classes.iter().find(|(_, c)| c.part == part && c.side == side).map(|p| p.0)
    };
    // The character's up and left from the skeleton itself; forward = left × up.
    let hips = find(BodyPart::Hips, Side::Center).or_else(|| find(BodyPart::Spine, Side::Center));
    let top = find(BodyPart::Head, Side::Center).or_else(|| find(BodyPart::Neck, Side::Center));
    let up = match (hips, top) {
        (Some(h), Some(t)) => (position(t) - position(h)).try_normalize(),
        _ => None,
    }
    .unwrap_or(Vec3::Y);
    let pair = |part| Some(position(find(part, Side::Left)?) - position(find(part, Side::Right)?));
    let left = pair(BodyPart::Thigh)
        .or_else(|| pair(BodyPart::UpperArm))
        .and_then(|l| (l - up * l.dot(up)).try_normalize())
        .unwrap_or_else(|| up.cross(Vec3::Z).cross(up).try_normalize().map_or(Vec3::X, |f| up.cross(f)));
    let forward = left.cross(up).normalize();

    let direction = |e: Entity| -> Option<Vec3> {
        let here = position(e);
        let kids = input.children.get(e).ok()?;
        let (sum, n) = kids
            .iter()
            .filter_map(|c| world.get(&c))
            .fold((Vec3::ZERO, 0), |(s, n), a| (s + Vec3::from(a.translation) - here, n + 1));
        (n > 0).then_some(sum).and_then(Vec3::try_normalize)
    };
    let mut out = Vec::new();
    for &(e, class) in &classes {
        let parent = input.parents.get(e).ok().map(ChildOf::parent);
        let parent_dir = parent.and_then(direction);
        let Some(dir) = direction(e).or(parent_dir) else { continue };
        // The frame the bone's axes live in: parent world rotation · rest rotation.
        let parent_rot = parent.and_then(|p| world.get(&p)).map_or(Quat::IDENTITY, rotation_of);
        let rest = input.transforms.get(e).map_or(Quat::IDENTITY, |t| unit_rotation(t.rotation));
        let to_local = (parent_rot * rest).inverse();
        let geometry = BoneGeometry {
            direction: (to_local * dir).normalize(),
            parent_direction: parent_dir.map(|d| (to_local * d).normalize()),
            forward: (to_local * forward).normalize(),
        };
        if let Some(bone) = rig::preset_bone(class, &geometry) {
            out.push((e, bone));
        }
    }
    out
}

/// Where [`attach_bones`] took a node's bone from.
#[derive(Clone, Copy, Debug)]
enum BoneSource {
    /// [`IkRig::bones`].
    Rig,
    /// The node's glTF extras.
    Extras,
    /// The humanoid preset.
    Preset,
}

/// On a rigged scene's root made an [`IkRoot`] by [`attach_bones`] (not by the game).
#[derive(Component, Clone, Copy, Debug, Default)]
pub(crate) struct AutoIkRoot;

/// On the root of a scene that got bones when it spawned (and that the game has not taken its
/// automatic root from): whether it is an automatic root follows whether the entity holding it
/// has [`IkRootMotion`] (see [`holder_has_motion`]).
#[derive(Component, Clone, Copy, Debug, Default)]
pub(crate) struct RiggedScene;

/// On a [`RiggedScene`] root whose automatic root gave way to root motion on its holder: it
/// is one again when the holder loses root motion or the scene root is moved elsewhere.
#[derive(Component, Clone, Copy, Debug, Default)]
pub(crate) struct GaveWay;

/// On a scene root whose automatic root the game removed: the crate leaves it alone, also
/// when the scene respawns.
#[derive(Component, Clone, Copy, Debug, Default)]
pub(crate) struct NoAutoRoot;

/// The rigged scene roots whose automatic root gave way, and that have no `IkRoot` now.
type GaveWayScenes<'w, 's> = Query<'w, 's, (), (With<GaveWay>, With<RiggedScene>, Without<IkRoot>)>;

/// Of a rigged scene root: whether it is an automatic root, has given way, has an `IkRoot`.
type SceneState = (Has<AutoIkRoot>, Has<GaveWay>, Has<IkRoot>);

/// Whether the entity holding `scene` (its parent) has [`IkRootMotion`]: that entity is then
/// the character's root (a player entity holding the model).
fn holder_has_motion(
    scene: Entity,
    parents: &Query<&'static ChildOf>,
    motion: &Query<(), With<IkRootMotion>>,
) -> bool {
    parents.get(scene).is_ok_and(|p| motion.contains(p.parent()))
}

/// Makes `scene` an automatic root.
fn make_auto_root(commands: &mut Commands, scene: Entity) {
    commands.entity(scene).try_remove::<GaveWay>().try_insert((IkRoot, AutoIkRoot));
}

/// Takes `scene`'s automatic root away (the marker first, so that [`game_took_root`] sees that
/// the crate removes it).
fn drop_auto_root(commands: &mut Commands, scene: Entity) {
    commands.entity(scene).try_remove::<AutoIkRoot>();
    commands.entity(scene).try_remove::<IkRoot>();
}

/// Takes `scene`'s automatic root away in favour of its holder's root motion.
fn give_way(commands: &mut Commands, scene: Entity) {
    drop_auto_root(commands, scene);
    commands.entity(scene).try_insert(GaveWay);
}

/// Puts a rigged scene root (`auto`: an automatic root now; `gave_way`: given way) in the state
/// its holder asks for: given way below root motion (`held`), else an automatic root.
fn settle(commands: &mut Commands, scene: Entity, auto: bool, gave_way: bool, held: bool) {
    if held {
        if auto || !gave_way {
            give_way(commands, scene);
        }
    } else if !auto {
        make_auto_root(commands, scene);
    }
}

#[expect(clippy::too_many_arguments, reason = "an observer's queries")]
fn attach_bones(
    ready: On<WorldInstanceReady>,
    rigs: Query<&IkRig>,
    children: Query<&'static Children>,
    names: Query<&'static Name>,
    transforms: Query<&'static Transform>,
    parents: Query<&'static ChildOf>,
    extras: Query<(Entity, &GltfExtras, Option<&Name>)>,
    existing: Query<(), With<Bone>>,
    roots: Query<Has<AutoIkRoot>, With<IkRoot>>,
    motion: Query<(), With<IkRootMotion>>,
    gave_way: Query<(), With<GaveWay>>,
    opted_out: Query<(), With<NoAutoRoot>>,
    mut commands: Commands,
) {
    let root = ready.entity;
    if root == Entity::PLACEHOLDER {
        // An instance spawned without an entity to hold it (`WorldInstanceSpawner::spawn`, not
        // a `WorldAssetRoot`): there is no root to rig below or to report on.
        debug!("a world instance spawned without a parent entity: its IK extras are not read");
        return;
    }
    let rig = rigs.get(root).ok();
    // Each node's bone and where it came from; the first source wins (rig, extras, preset).
    let mut chosen: EntityHashMap<(Bone, BoneSource)> = EntityHashMap::default();
    let mut report = IkRigReady::default();
    if let Some(rig) = rig {
        for (name, bone) in &rig.bones {
            match find_named(root, name, &children, &names) {
                Some(entity) => {
                    // Two names can find one node ("RightHand" and "mixamorig:RightHand"): the
                    // later entry is kept, as with any builder, and the clash said once.
                    if chosen.insert(entity, (bone.clone(), BoneSource::Rig)).is_some() {
                        warn!(
                            "IkRig on {root}: {name:?} names a node an earlier entry named; the later bone is used"
                        );
                    }
                }
                None => {
                    warn!("IkRig on {root}: no node named {name:?} in the spawned scene");
                    report.missing.push(name.clone());
                }
            }
        }
    }
    // Nodes whose extras are malformed: skipped, not rigged by the preset instead (their author
    // meant to set them up, and the warning says how).
    let mut invalid = Vec::new();
    // (Each node once: a hierarchy made cyclic by the game ends instead of hanging.)
    find_descendant(root, &children, |entity| {
        let Ok((_, extra, name)) = extras.get(entity) else { return false };
        if entity == root {
            return false;
        }
        match bone_from_extras(&extra.value) {
            Ok(Some(bone)) => {
                chosen.entry(entity).or_insert((bone, BoneSource::Extras));
            }
            Ok(None) => {}
            Err(reason) => {
                let name = name.map_or_else(|| entity.to_string(), |n| n.to_string());
                warn!("glTF node {name:?}: ignoring its IK extras: {reason}");
                report.invalid_extras.push((name, reason));
                invalid.push(entity);
            }
        }
        false
    });
    if rig.is_some_and(|r| r.humanoid_preset) {
        let input = PresetInput {
            root,
            children: &children,
            names: &names,
            transforms: &transforms,
            parents: &parents,
        };
        for (entity, bone) in preset_bones(&input) {
            if !invalid.contains(&entity) {
                chosen.entry(entity).or_insert((bone, BoneSource::Preset));
            }
        }
    }
    // A scene with bones is a character: its root becomes its skeleton's root, so that a level,
    // a vehicle or a player entity it is spawned under (an `IkRoot` of its own or not) is the
    // base it hangs from, not part of its skeleton, and a pin or a pinned chain moves the
    // character, not what carries it. Not where the game made the scene root an `IkRoot`
    // itself, nor where the entity holding it has `IkRootMotion` (that one is then the
    // character's root). A respawn as a scene without bones takes an automatic root away.
    let rigged =
        !chosen.is_empty() || find_descendant(root, &children, |e| e != root && existing.contains(e));
    let auto = roots.get(root) == Ok(true);
    let game_root = roots.get(root) == Ok(false);
    if opted_out.contains(root) {
        // The game took the automatic root away: its choice.
    } else if game_root || !rigged {
        commands.entity(root).try_remove::<(RiggedScene, GaveWay)>();
        if auto {
            drop_auto_root(&mut commands, root);
        }
    } else {
        commands.entity(root).try_insert(RiggedScene);
        let held = holder_has_motion(root, &parents, &motion);
        settle(&mut commands, root, auto, gave_way.contains(root), held);
    }
    for (entity, (mut bone, source)) in chosen {
        if existing.contains(entity) {
            continue;
        }
        match source {
            BoneSource::Rig => {}
            BoneSource::Extras => report.from_extras += 1,
            BoneSource::Preset => report.from_preset += 1,
        }
        if bone.rest.is_none() {
            // Only a rotation that is one (finite, not zero): a node matrix with a zero-scale
            // axis decomposes to a NaN rotation. Left `None`, the rest is taken later from
            // whatever the bone's `Transform` holds then (see `capture_rest`), as for a `Bone`
            // the game inserts; stored, it would fail the chain every frame for good.
            bone.rest = transforms
                .get(entity)
                .ok()
                .map(|t| t.rotation)
                .filter(|q| q.is_finite() && q.length_squared() > 1e-12);
        }
        // (Another observer of the same event may have despawned the scene.)
        commands.entity(entity).try_insert(bone);
    }
    commands.entity(root).try_insert(report);
}

/// `IkRootMotion` the game adds to the entity holding a rigged scene takes over from the scene's
/// automatic root: the character's root is then that entity, as if the scene had never been
/// given one. On an automatic root itself, it makes it the game's.
fn replace_auto_roots(
    added: On<Add, IkRootMotion>,
    auto: Query<(), With<AutoIkRoot>>,
    children: Query<&'static Children>,
    mut commands: Commands,
) {
    let holder = added.entity;
    if auto.contains(holder) {
        commands.entity(holder).try_remove::<(AutoIkRoot, RiggedScene, GaveWay)>();
    }
    for &scene in children.get(holder).into_iter().flatten() {
        if auto.contains(scene) {
            give_way(&mut commands, scene);
        }
    }
}

/// The holder of a rigged scene losing its `IkRootMotion`: the scene root is an automatic root
/// again.
fn restore_auto_roots(
    removed: On<Remove, IkRootMotion>,
    gave_way: GaveWayScenes,
    children: Query<&'static Children>,
    mut commands: Commands,
) {
    for &scene in children.get(removed.entity).into_iter().flatten() {
        if gave_way.contains(scene) {
            make_auto_root(&mut commands, scene);
        }
    }
}

/// A rigged scene's root that gave way detached from its holder: a root again (at the top of
/// its hierarchy it is one anyway, and one under whatever it is put below later).
fn detached_scene(detached: On<Remove, ChildOf>, gave_way: GaveWayScenes, mut commands: Commands) {
    if gave_way.contains(detached.entity) {
        make_auto_root(&mut commands, detached.entity);
    }
}

/// A rigged scene's root moved: below a holder with root motion its automatic root gives way,
/// elsewhere it has one again.
fn reparented_scene(
    moved: On<Insert, ChildOf>,
    scenes: Query<SceneState, With<RiggedScene>>,
    parents: Query<&'static ChildOf>,
    motion: Query<(), With<IkRootMotion>>,
    mut commands: Commands,
) {
    let scene = moved.entity;
    let Ok((auto, gave_way, root)) = scenes.get(scene) else { return };
    if root && !auto {
        // The game made it a root of its own: its choice.
        commands.entity(scene).try_remove::<(RiggedScene, GaveWay)>();
        return;
    }
    settle(&mut commands, scene, auto, gave_way, holder_has_motion(scene, &parents, &motion));
}

/// The game removing a scene's automatic root, or inserting an `IkRoot` of its own over it: it
/// is its choice, and the crate leaves that scene root alone from then on, also when it
/// respawns. (The crate's own removals take the marker off first, and it never inserts over an
/// `IkRoot`.)
fn game_took_root(taken: On<Discard, IkRoot>, auto: Query<(), With<AutoIkRoot>>, mut commands: Commands) {
    if auto.contains(taken.entity) {
        commands
            .entity(taken.entity)
            .try_remove::<(AutoIkRoot, RiggedScene, GaveWay)>()
            .try_insert(NoAutoRoot);
    }
}

/// Registers the rig types and the observers.
pub(crate) fn plugin(app: &mut App) {
    app.register_type::<IkRig>()
        .register_type::<IkRigReady>()
        .add_observer(attach_bones)
        .add_observer(replace_auto_roots)
        .add_observer(restore_auto_roots)
        .add_observer(reparented_scene)
        .add_observer(detached_scene)
        .add_observer(game_took_root);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_glam_euler_order_is_read_by_its_name() {
        for order in ALL_EULER_ORDERS {
            for name in [format!("{order:?}"), format!("{order:?}").to_ascii_lowercase()] {
                let json = format!(r#"{{"ik": {{"dof": "x", "euler": "{name}"}}}}"#);
                let bone = bone_from_extras(&json).expect("valid").expect("a bone");
                assert_eq!(bone.euler, order, "{name}");
            }
        }
    }

    #[test]
    fn rest_world_ends_on_a_cyclic_hierarchy() {
        // Bevy does not rule out a cycle (a character parented to its own hand socket): each
        // node is visited once.
        let mut world = World::new();
        let root = world.spawn(Transform::from_xyz(0.0, 1.0, 0.0)).id();
        let arm = world.spawn((Transform::from_xyz(1.0, 0.0, 0.0), ChildOf(root))).id();
        let hand = world.spawn((Transform::from_xyz(1.0, 0.0, 0.0), ChildOf(arm))).id();
        world.entity_mut(root).insert(ChildOf(hand));
        let mut state =
            bevy::ecs::system::SystemState::<(Query<&Children>, Query<&Transform>)>::new(&mut world);
        let (children, transforms) = state.get(&world).expect("valid queries");
        let rest = rest_world(root, &children, &transforms);
        assert_eq!(rest.len(), 3);
        assert_eq!(rest[&hand].translation, Vec3A::new(2.0, 1.0, 0.0), "through the root, once");
        let mut visited = 0;
        assert!(!find_descendant(root, &children, |_| {
            visited += 1;
            false
        }));
        assert_eq!(visited, 3);
    }
}
