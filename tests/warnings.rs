//! The plugin logs each problem once, not once per frame: warnings captured by a global
//! `tracing` subscriber while headless apps run.
//!
//! One test function runs every case in turn, so that no other test of this binary logs into
//! the capture while a case counts its warnings.

mod common;

use std::sync::{Mutex, Once};

use bevy::ecs::entity_disabling::Disabled;
use bevy::log::tracing::field::{Field, Visit};
use bevy::log::tracing::{self, Event, Level, Subscriber};
use bevy::log::tracing_subscriber::layer::{Context, SubscriberExt};
use bevy::log::tracing_subscriber::{Layer, registry};
use bevy::prelude::*;
use bevy_jacobian_ik::prelude::*;
use common::*;

/// Every warning (or error) logged since the last [`take_warnings`].
static WARNINGS: Mutex<Vec<String>> = Mutex::new(Vec::new());

/// Records the message of every event at `WARN` or above into [`WARNINGS`].
struct Capture;

impl<S: Subscriber> Layer<S> for Capture {
    fn on_event(&self, event: &Event<'_>, _: Context<'_, S>) {
        // (More verbose levels compare greater: ERROR < WARN < INFO.)
        if *event.metadata().level() > Level::WARN {
            return;
        }
        struct Message(String);
        impl Visit for Message {
            fn record_debug(&mut self, field: &Field, value: &dyn core::fmt::Debug) {
                if field.name() == "message" {
                    self.0 = format!("{value:?}");
                }
            }
        }
        let mut message = Message(String::new());
        event.record(&mut message);
        WARNINGS.lock().unwrap_or_else(std::sync::PoisonError::into_inner).push(message.0);
    }
}

/// Installs the capture as the global subscriber (systems log from the task pool's threads).
fn capture_warnings() {
    static INSTALL: Once = Once::new();
    INSTALL.call_once(|| {
        tracing::subscriber::set_global_default(registry().with(Capture))
            .expect("no other global subscriber");
    });
    take_warnings();
}

/// The warnings logged since the last call that contain `what`.
fn take_warnings_about(what: &str) -> Vec<String> {
    take_warnings().into_iter().filter(|w| w.contains(what)).collect()
}

fn take_warnings() -> Vec<String> {
    core::mem::take(&mut *WARNINGS.lock().unwrap_or_else(std::sync::PoisonError::into_inner))
}

#[test]
fn each_problem_is_warned_about_once() {
    capture_warnings();
    a_failing_pin_is_warned_about_once_across_regrouping();
    a_chain_problem_is_warned_about_once_per_occurrence();
    a_chain_by_name_with_an_unknown_bone_is_warned_about_once();
    settings_a_full_body_set_does_not_use_are_warned_about_once();
    random_edits_never_panic_write_nan_or_repeat_a_warning();
}

/// Two hands from the spine are solved together with the first chain's settings: the other
/// chain's own, where they differ, are warned about once while they do (its error recording,
/// which is its own, does not count).
fn settings_a_full_body_set_does_not_use_are_warned_about_once() {
    let mut app = test_app();
    let (hips, left, right) = body(app.world_mut());
    let a_target = spawn_target(&mut app, Vec3::new(-0.45, 1.35, 0.3));
    let b_target = spawn_target(&mut app, Vec3::new(0.45, 1.35, 0.3));
    let a = app.world_mut().spawn((IkChain::new(hips, left, a_target), Name::new("Left hand"))).id();
    let b = app
        .world_mut()
        .spawn((IkChain::new(hips, right, b_target).with_recorded_errors(true), Name::new("Right hand")))
        .id();
    let frames = |app: &mut App, count: usize| {
        for _ in 0..count {
            app.update();
        }
        take_warnings_about("full-body problem")
    };
    assert!(frames(&mut app, 3).is_empty(), "the same settings but error recording: no warning");
    // Methods other than damped least squares apply to single-chain solves only: two of them
    // give a set the same settings (the default damping).
    app.world_mut().get_mut::<IkChain>(a).expect("chain").solver = IkSolver::pseudo_inverse();
    app.world_mut().get_mut::<IkChain>(b).expect("chain").solver = IkSolver::selectively_damped();
    assert!(frames(&mut app, 2).is_empty(), "two methods the set does not use: no warning");
    for chain in [a, b] {
        app.world_mut().get_mut::<IkChain>(chain).expect("chain").solver = IkSolver::default();
    }
    assert!(frames(&mut app, 1).is_empty());
    app.world_mut().get_mut::<IkChain>(b).expect("chain").rest_weight = 0.05;
    let warned = frames(&mut app, 4);
    assert_eq!(warned.len(), 1, "once over four frames: {warned:?}");
    assert!(
        warned[0].starts_with(&format!(
            "IK chain {b} (\"Right hand\") is solved together with chain {a} (\"Left hand\")"
        )),
        "{warned:?}"
    );
    app.world_mut().get_mut::<IkChain>(b).expect("chain").rest_weight = 0.0;
    assert!(frames(&mut app, 2).is_empty(), "the same again: no warning");
    app.world_mut().get_mut::<IkChain>(b).expect("chain").max_iterations = 50;
    assert_eq!(frames(&mut app, 3).len(), 1, "different again: warned again, once");
}

/// A pin that cannot be read (a NaN in its `Transform`) is ignored with one warning, however
/// often the grouping of the skeletons is made again, and its `IkPinStatus` says why while it
/// lasts; fixed and broken again, it is warned about again.
fn a_failing_pin_is_warned_about_once_across_regrouping() {
    let mut app = test_app();
    let (hips, left, right) = body(app.world_mut());
    let pin = app.world_mut().spawn((IkPin, Transform::from_xyz(f32::NAN, 0.0, 0.0), ChildOf(left))).id();
    let target = spawn_target(&mut app, Vec3::new(0.4, 1.4, 0.3));
    let chain = app.world_mut().spawn(IkChain::new(hips, right, target)).id();
    let frames = |app: &mut App, count: usize| {
        for _ in 0..count {
            // The target's `IkTarget` written every frame: the grouping is made again.
            app.world_mut().entity_mut(target).insert(IkTarget::default());
            app.update();
            let status = app.world().get::<IkStatus>(chain).expect("status");
            assert!(
                status.problem.is_none() && status.reached,
                "the chain solves without the pin: {status:?}"
            );
        }
        take_warnings_about("IK pin")
    };
    let pin_problem = |app: &App| app.world().get::<IkPinStatus>(pin).expect("a pin has a status").problem;
    let warned = frames(&mut app, 6);
    assert_eq!(warned.len(), 1, "one warning over six regrouped frames: {warned:?}");
    assert!(warned[0].contains(&pin.to_string()), "names the pin: {warned:?}");
    let unreadable = Some(IkProblem::NonFiniteTransform { entity: pin });
    assert_eq!(pin_problem(&app), unreadable, "the pin's status says why it is ignored");
    let in_use = |app: &App| app.world().get::<IkPinStatus>(pin).expect("a pin has a status").in_use;
    assert!(!in_use(&app));
    app.world_mut().get_mut::<Transform>(pin).expect("pin").translation = Vec3::new(0.05, 0.0, 0.0);
    let warned = frames(&mut app, 3);
    assert!(warned.is_empty(), "a pin that can be read is not warned about: {warned:?}");
    assert_eq!(pin_problem(&app), None, "and its status is clear");
    assert!(in_use(&app), "and it is in use");
    // Without a chain on its skeleton a pin does nothing, and says so (with no problem).
    app.world_mut().entity_mut(chain).remove::<IkChain>();
    app.update();
    assert_eq!(pin_problem(&app), None);
    assert!(!in_use(&app), "a pin on a skeleton without chains is not in use");
    assert!(take_warnings_about("IK pin").is_empty());
    app.world_mut().entity_mut(chain).insert(IkChain::new(hips, right, target));
    app.update();
    assert!(in_use(&app), "in use again with a chain");
    // A chain turned off (weight 0) solves nothing: the pin holds nothing either.
    app.world_mut().get_mut::<IkChain>(chain).expect("chain").weight = 0.0;
    app.update();
    assert!(!in_use(&app), "with its only chain at weight 0 a pin is not in use");
    app.world_mut().get_mut::<IkChain>(chain).expect("chain").weight = 1.0;
    app.update();
    assert!(in_use(&app));
    // Removed, it holds nothing (its status stays on the entity).
    app.world_mut().entity_mut(pin).remove::<IkPin>();
    app.update();
    assert!(!in_use(&app), "a removed pin is not in use");
    app.world_mut().entity_mut(pin).insert(IkPin);
    app.update();
    assert!(in_use(&app), "added again, it holds again");
    app.world_mut().get_mut::<Transform>(pin).expect("pin").translation.y = f32::INFINITY;
    let warned = frames(&mut app, 4);
    assert_eq!(warned.len(), 1, "broken again: warned again, once: {warned:?}");
    assert_eq!(pin_problem(&app), unreadable, "and reported again");
    // A pin whose skeleton cannot be found (a hierarchy that loops: the pin's bone parented to
    // a bone below it) is a problem too, said once and on its status, not only "not in use".
    app.world_mut().get_mut::<Transform>(pin).expect("pin").translation.y = 0.0;
    let below = app.world_mut().spawn((Transform::from_xyz(0.0, -0.1, 0.0), ChildOf(pin))).id();
    app.world_mut().entity_mut(pin).insert(ChildOf(below));
    let warned = frames(&mut app, 4);
    assert_eq!(warned.len(), 1, "a pin in a cycle: warned once: {warned:?}");
    assert!(warned[0].contains(&pin.to_string()), "names the pin: {warned:?}");
    assert_eq!(pin_problem(&app), Some(IkProblem::HierarchyTooDeep), "and says why");
    assert!(!in_use(&app));
    app.world_mut().entity_mut(pin).insert(ChildOf(left));
    let warned = frames(&mut app, 3);
    assert!(warned.is_empty(), "back on the body: {warned:?}");
    assert_eq!(pin_problem(&app), None);
    assert!(in_use(&app), "and in use again");
    // A pin entity without a `Transform` is named as the pin, not as a chain's start.
    app.world_mut().entity_mut(pin).remove::<ChildOf>().remove::<Transform>();
    let warned = frames(&mut app, 3);
    assert_eq!(warned.len(), 1, "no Transform: warned once: {warned:?}");
    assert!(warned[0].contains("the pin entity"), "{warned:?}");
    assert_eq!(pin_problem(&app), Some(IkProblem::MissingEntity { entity: pin, role: ChainRole::Pin }));
}

/// A chain's problem is warned about when it appears, not every frame it lasts; once solved
/// again, the same problem is a new occurrence.
fn a_chain_problem_is_warned_about_once_per_occurrence() {
    let mut app = test_app();
    let (_, left, right) = body(app.world_mut());
    let target = spawn_target(&mut app, Vec3::new(f32::NAN, 1.4, 0.3));
    let chain = app.world_mut().spawn((IkChain::new(left, right, target), Name::new("Both hands"))).id();
    let frames = |app: &mut App, count: usize| {
        for _ in 0..count {
            app.update();
        }
        take_warnings_about("IK chain")
    };
    let warned = frames(&mut app, 5);
    assert_eq!(warned.len(), 1, "one warning over five frames: {warned:?}");
    assert!(
        warned[0].contains(&format!("IK chain {chain} (\"Both hands\"): ")),
        "names the chain: {warned:?}"
    );
    app.world_mut().get_mut::<Transform>(target).expect("target").translation = Vec3::new(0.3, 1.2, 0.3);
    assert!(frames(&mut app, 2).is_empty(), "no warning while it solves");
    assert!(app.world().get::<IkStatus>(chain).expect("status").problem.is_none());
    app.world_mut().get_mut::<Transform>(target).expect("target").translation.z = f32::NEG_INFINITY;
    let warned = frames(&mut app, 4);
    assert_eq!(warned.len(), 1, "the problem again: warned again, once: {warned:?}");
}

/// A chain by name whose end bone the character does not have is warned about once while it
/// waits for one.
fn a_chain_by_name_with_an_unknown_bone_is_warned_about_once() {
    let mut app = test_app();
    let (hips, _, _) = body(app.world_mut());
    app.world_mut().entity_mut(hips).insert(Name::new("hips"));
    let target = spawn_target(&mut app, Vec3::new(0.4, 1.4, 0.3));
    app.world_mut().spawn(IkChainByName::new(hips, "hips", "no such hand", target));
    for _ in 0..5 {
        app.update();
    }
    let warned = take_warnings_about("no such hand");
    assert_eq!(warned.len(), 1, "one warning over five frames: {warned:?}");
    // A body part that two bones are (as CMU's `rwrist` and `rhand`): the warning names both.
    let (hips, left, right) = body(app.world_mut());
    for (bone, name) in [(hips, "root"), (left, "rhand")] {
        app.world_mut().entity_mut(bone).insert(Name::new(name));
    }
    let elbow = app.world().get::<ChildOf>(right).expect("hand").parent();
    app.world_mut().entity_mut(elbow).insert(Name::new("rwrist"));
    app.world_mut().spawn(IkChainByName::new(hips, "root", "RightHand", target));
    app.update();
    let warned = take_warnings_about("\"RightHand\"");
    assert_eq!(warned.len(), 1, "{warned:?}");
    assert!(
        warned[0].contains("the bones of that body part are \"rwrist\", \"rhand\": name one"),
        "{warned:?}"
    );
}

/// The values an edit writes into an `f32` setting: good ones and every kind of bad one.
const ODD_FLOATS: [f32; 10] =
    [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, -1.0, 0.0, 1e-30, 0.05, 0.5, 1.0, 1e6];

/// Random edits of the kinds a game (or a bug in one) makes between frames, good and bad, from a
/// seeded source, on a scene with chains of several kinds (a full-body set of a hand by name and
/// a planted hand with a pin, a chain from hand to hand, a random limb): entities despawned,
/// moved, reparented, disabled, given NaN, zero, huge or negative values, components removed,
/// chains pointed at any entity (despawned ones too) with any settings, and a third of the
/// edits putting an entity back as it was. After every frame no `Transform` is
/// non-finite but those an edit made so, no status holds a NaN and every bone's angles are
/// finite; once a frame after the edit has settled it, two more frames log no IK warning (a
/// problem that lasts is warned about once, not every frame). Nothing panics.
fn random_edits_never_panic_write_nan_or_repeat_a_warning() {
    let mut all = Tally::default();
    for seed in 1..=40 {
        let tally = random_edits(seed, 60);
        println!(
            "seed {seed}: chains reached in {} frames, missed in {}; {} warnings; problems {:?}",
            tally.reached, tally.missed, tally.warnings, tally.problems
        );
        all.reached += tally.reached;
        all.missed += tally.missed;
        all.warnings += tally.warnings;
        all.problems.extend(tally.problems);
    }
    println!(
        "in all: chains reached in {} frames, missed in {}; {} warnings; {} kinds of problem: {:?}",
        all.reached,
        all.missed,
        all.warnings,
        all.problems.len(),
        all.problems
    );
    // Not a vacuous run: chains solved and reached between the edits, and the problems came.
    assert!(all.reached >= 5000 && all.missed >= 1000 && all.warnings >= 100, "{all:?}");
    assert!(all.problems.len() >= 10, "{:?}", all.problems);
}

/// What a run of [`random_edits`] saw, frame by frame and chain by chain.
#[derive(Debug, Default)]
struct Tally {
    reached: usize,
    missed: usize,
    warnings: usize,
    /// The kinds of problem reported.
    problems: std::collections::BTreeSet<String>,
}

fn random_edits(seed: u64, edits: usize) -> Tally {
    let mut app = test_app();
    let mut rng = Rng(seed.wrapping_mul(0x5DEE_CE66));
    let world = app.world_mut();
    // A character with root motion and a full-body set (a hand by name, the other planted as a
    // primary goal with an orientation, the chest looking at a point, a pin), a second body
    // with a chain from hand to hand, and a random limb.
    let character = world.spawn((Transform::default(), Name::new("Character"), IkRootMotion::default())).id();
    let (hips, left, right) = body(world);
    world.entity_mut(hips).insert((ChildOf(character), Name::new("Hips")));
    world.entity_mut(left).insert(Name::new("LeftHand"));
    world.entity_mut(right).insert(Name::new("RightHand"));
    world.spawn((IkPin, Transform::from_xyz(0.0, -0.1, 0.0), ChildOf(hips)));
    let (other, other_left, other_right) = body(world);
    world.get_mut::<Transform>(other).expect("hips").translation.x = -3.0;
    let (_, limb, limb_target, _) = spawn_random_chain(world, &mut rng, 6, Vec3::new(3.0, 0.0, 0.0));
    let target = |world: &mut World, at: Vec3| {
        world.spawn((Transform::from_translation(at), IkTarget::default())).id()
    };
    let targets = [
        target(world, Vec3::new(-0.45, 1.35, 0.3)),
        target(world, Vec3::new(0.45, 1.35, 0.3)),
        target(world, Vec3::new(-3.0, 1.6, 0.3)),
        target(world, limb_target),
        target(world, Vec3::new(0.0, 1.6, 2.0)),
    ];
    world.entity_mut(targets[1]).insert(IkTarget::WITH_ROTATION);
    // hand → elbow → shoulder → chest.
    let chest = (0..3).fold(left, |e, _| world.get::<ChildOf>(e).expect("the arm").parent());
    world.spawn(IkChain { aim: Some(Vec3::Z), ..IkChain::new(hips, chest, targets[4]) });
    world.spawn((IkChainByName::new(character, "Hips", "LeftHand", targets[0]), Name::new("Left hand")));
    world.spawn(IkChain::new(hips, right, targets[1]).with_priority(IkPriority::Primary));
    world.spawn(IkChain::new(other_left, other_right, targets[2]));
    world.spawn(IkChain::new(limb[0], limb[5], targets[3]));
    // Every entity ever spawned, despawned ones kept (an edit may point a chain at one).
    let mut pool: Vec<Entity> = world.query::<Entity>().iter(world).collect();
    pool.push(Entity::PLACEHOLDER);
    // Each entity as it was, to repair it.
    let mut first: Vec<First> = world
        .query::<(Entity, &Transform, Option<&Bone>, Option<&ChildOf>, Option<&IkChain>, Option<&IkChainByName>)>()
        .iter(world)
        .map(|(entity, transform, bone, parent, chain, by_name)| First {
            entity,
            transform: *transform,
            bone: bone.cloned(),
            parent: parent.map(ChildOf::parent),
            chain: chain.cloned(),
            by_name: by_name.cloned(),
        })
        .collect();
    let mut log = Vec::new();
    let mut tally = Tally::default();
    capture_warnings();
    for edit in 0..edits {
        let what = random_edit(app.world_mut(), &mut rng, &mut pool, &mut first);
        log.push(what.clone());
        let world = app.world_mut();
        let made_bad: Vec<Entity> = world
            .query::<(Entity, &Transform)>()
            .iter(world)
            .filter(|(_, t)| !(t.translation.is_finite() && t.rotation.is_finite() && t.scale.is_finite()))
            .map(|(e, _)| e)
            .collect();
        for frame in 0..4 {
            app.update();
            let world = app.world_mut();
            let context = || format!("seed {seed}, edit {edit} ({what}), frame {frame}; edits: {log:?}");
            assert!(
                all_transforms_finite_except(world, &made_bad),
                "a Transform made non-finite: {}",
                context()
            );
            for (e, status) in world.query::<(Entity, &IkStatus)>().iter(world) {
                if let Some(problem) = status.problem {
                    let name = format!("{problem:?}");
                    tally.problems.insert(name.split([' ', '(']).next().unwrap_or_default().to_owned());
                } else if status.reached {
                    tally.reached += 1;
                } else {
                    tally.missed += 1;
                }
                assert!(
                    !status.error.is_nan()
                        && !status.errors.iter().any(|x| x.is_nan())
                        && (!status.reached || status.error.is_finite()),
                    "chain {e}: {status:?}: {}",
                    context()
                );
            }
            for (e, bone) in world.query::<(Entity, &Bone)>().iter(world) {
                assert!(
                    bone.angles.is_finite() || made_bad.contains(&e),
                    "bone {e}: {bone:?}: {}",
                    context()
                );
            }
            let warned = take_warnings_about("IK ");
            tally.warnings += warned.len();
            assert!(
                frame < 2 || warned.is_empty(),
                "warned again with nothing edited: {warned:?}: {}",
                context()
            );
        }
    }
    tally
}

/// An entity of a [`random_edits`] scene as it was spawned.
struct First {
    entity: Entity,
    transform: Transform,
    bone: Option<Bone>,
    parent: Option<Entity>,
    chain: Option<IkChain>,
    by_name: Option<IkChainByName>,
}

impl First {
    /// Puts the entity back as it was (a chain despawned since is spawned again, and is then
    /// the one repaired).
    fn repair(&mut self, world: &mut World) {
        let Ok(mut entity) = world.get_entity_mut(self.entity) else {
            if self.chain.is_some() || self.by_name.is_some() {
                let mut again = world.spawn_empty();
                if let Some(by_name) = &self.by_name {
                    again.insert(by_name.clone());
                } else if let Some(chain) = &self.chain {
                    again.insert(chain.clone());
                }
                self.entity = again.id();
            }
            return;
        };
        entity.remove::<Disabled>().insert(self.transform);
        if let Some(bone) = &self.bone {
            entity.insert(bone.clone());
        }
        if let Some(by_name) = &self.by_name {
            entity.insert(by_name.clone());
        } else if let Some(chain) = &self.chain {
            entity.insert(chain.clone());
        }
        // (Not under itself: an edit may have put its old parent below it.)
        if let Some(parent) = self.parent
            && world.get_entity(parent).is_ok()
            && !below(world, self.entity).contains(&parent)
        {
            world.entity_mut(self.entity).insert(ChildOf(parent));
        }
    }
}

/// `e` and every entity below it.
fn below(world: &World, e: Entity) -> Vec<Entity> {
    let mut below = vec![e];
    let mut k = 0;
    while k < below.len() {
        if let Some(children) = world.get::<Children>(below[k]) {
            below.extend(children.iter());
        }
        k += 1;
    }
    below
}

/// One random edit; returns what it did.
fn random_edit(world: &mut World, rng: &mut Rng, pool: &mut Vec<Entity>, first: &mut [First]) -> String {
    let pick = |rng: &mut Rng, n: usize| ((rng.unit() * n as f32) as usize).min(n.saturating_sub(1));
    let odd = |rng: &mut Rng| ODD_FLOATS[pick(rng, ODD_FLOATS.len())];
    let any = pool[pick(rng, pool.len())];
    let of = |world: &mut World, rng: &mut Rng, filter: fn(&World, Entity) -> bool| {
        let mut all: Vec<Entity> = world.query::<Entity>().iter(world).collect();
        all.retain(|&e| filter(world, e));
        (!all.is_empty()).then(|| all[((rng.unit() * all.len() as f32) as usize).min(all.len() - 1)])
    };
    let bone = of(world, rng, |w, e| w.get::<Bone>(e).is_some());
    let chain = of(world, rng, |w, e| w.get::<IkChain>(e).is_some());
    let target = of(world, rng, |w, e| w.get::<IkTarget>(e).is_some());
    let moved = of(world, rng, |w, e| w.get::<Transform>(e).is_some());
    let kind = pick(rng, 32);
    match kind {
        0 | 1 => {
            let Some(t) = target else { return "no target".into() };
            let at = rng.direction() * rng.range(0.0, 4.0) + Vec3::Y;
            world.get_mut::<Transform>(t).expect("target").translation = at;
            format!("target {t} to {at}")
        }
        2 => {
            let Some(t) = target else { return "no target".into() };
            let v = odd(rng);
            world.get_mut::<Transform>(t).expect("target").translation.x = v;
            format!("target {t} x = {v}")
        }
        3 => {
            let Some(t) = target else { return "no target".into() };
            let w = odd(rng);
            let q = Quat::from_xyzw(odd(rng), 0.0, 0.0, 1.0);
            world.get_mut::<IkTarget>(t).expect("target").rotation_weight = w;
            world.get_mut::<Transform>(t).expect("target").rotation = q;
            format!("target {t} rotation weight {w}, rotation {q}")
        }
        4 => {
            let Some(e) = moved else { return "nothing".into() };
            if let Ok(ent) = world.get_entity_mut(e) {
                ent.despawn();
            }
            format!("despawned {e}")
        }
        5 => {
            let at = rng.direction() * 0.8 + Vec3::Y;
            let t = world.spawn((Transform::from_translation(at), IkTarget::default())).id();
            pool.push(t);
            if let Some(c) = chain {
                world.get_mut::<IkChain>(c).expect("chain").target = t;
            }
            format!("new target {t} for {chain:?}")
        }
        6 => {
            let Some(c) = chain else { return "no chain".into() };
            let mut ic = world.get_mut::<IkChain>(c).expect("chain");
            match pick(rng, 5) {
                0 => ic.start = any,
                1 => ic.end = any,
                2 => ic.target = any,
                3 => ic.end = ic.start,
                _ => ic.pole = (rng.unit() < 0.7).then_some(any),
            }
            format!("chain {c} entity -> {any}")
        }
        7 | 8 => {
            let Some(c) = chain else { return "no chain".into() };
            let v = odd(rng);
            let f = pick(rng, 12);
            let mut ic = world.get_mut::<IkChain>(c).expect("chain");
            match f {
                0 => ic.step = v,
                1 => ic.epsilon = (rng.unit() < 0.8).then_some(v),
                2 => ic.max_iterations = [0, 1, 5, 100, 400][pick(rng, 5)],
                3 => ic.restarts = [0, 1, 3, 20][pick(rng, 4)],
                4 => {
                    ic.solver = [
                        IkSolver::default(),
                        IkSolver::pseudo_inverse(),
                        IkSolver::selectively_damped(),
                        IkSolver::Transpose,
                        IkSolver::DampedLeastSquares { lambda: v },
                        IkSolver::PseudoInverse { threshold: v },
                        IkSolver::SelectivelyDamped { gamma_max: v },
                    ][pick(rng, 7)];
                }
                5 => ic.effector_offset = Vec3::new(v, 0.0, 0.1),
                6 => ic.weight = v,
                7 => ic.rest_weight = v,
                8 => ic.use_limits = !ic.use_limits,
                9 => ic.order = [-1, 0, 3][pick(rng, 3)],
                10 => {
                    ic.priority = if ic.priority == IkPriority::Primary {
                        IkPriority::Secondary
                    } else {
                        IkPriority::Primary
                    };
                }
                _ => ic.aim = (rng.unit() < 0.7).then_some(Vec3::new(v, 1.0, 0.0)),
            }
            format!("chain {c} setting {f} ({v})")
        }
        9 => {
            let Some(c) = chain else { return "no chain".into() };
            let (start, end, target) = {
                let ic = world.get::<IkChain>(c).expect("chain");
                (ic.start, ic.end, ic.target)
            };
            world.entity_mut(c).insert(IkChain::new(start, end, target));
            format!("chain {c} settings reset")
        }
        10 | 11 => {
            let Some(b) = bone else { return "no bone".into() };
            let v = odd(rng);
            let f = pick(rng, 7);
            let mut bn = world.get_mut::<Bone>(b).expect("bone");
            match f {
                0 => bn.min.x = v,
                1 => bn.max.y = -v,
                2 => bn.dof = Dof::from_bits(pick(rng, 8) as u8),
                3 => bn.stiffness.z = v,
                4 => bn.euler = [EulerRot::XYZ, EulerRot::ZYX, EulerRot::YXZ, EulerRot::XZY][pick(rng, 4)],
                5 => bn.rest = (rng.unit() < 0.7).then_some(Quat::from_xyzw(v, 0.0, 0.0, 1.0)),
                _ => bn.frame = Quat::from_xyzw(0.0, v, 0.0, 1.0),
            }
            format!("bone {b} field {f} ({v})")
        }
        12 => {
            let Some(b) = bone else { return "no bone".into() };
            let (lo, hi) = (Vec3::splat(rng.range(-2.0, 0.0)), Vec3::splat(rng.range(0.0, 2.0)));
            world.entity_mut(b).insert(Bone::new(Dof::XYZ).with_limits(lo, hi));
            format!("bone {b} made again")
        }
        13 | 14 => {
            let Some(e) = moved else { return "nothing".into() };
            let v = odd(rng);
            let f = pick(rng, 5);
            let mut t = world.get_mut::<Transform>(e).expect("transform");
            match f {
                0 => t.translation = Vec3::new(v, 0.0, 0.0),
                1 => t.translation = Vec3::ZERO,
                2 => t.rotation = Quat::from_xyzw(v, 0.0, 0.0, 1.0),
                3 => t.scale = Vec3::new(v, 1.0, 1.0),
                _ => t.scale = Vec3::splat(v),
            }
            format!("transform {e} field {f} ({v})")
        }
        15 | 16 => {
            let f = &mut first[pick(rng, first.len())];
            f.repair(world);
            format!("{} repaired", f.entity)
        }
        17 => {
            let Some(e) = moved else { return "nothing".into() };
            // A new parent that is not `e` or below it: no cycle.
            let below = below(world, e);
            if rng.unit() < 0.2 {
                world.entity_mut(e).remove::<ChildOf>();
                format!("{e} detached")
            } else if !below.contains(&any) && world.get_entity(any).is_ok() && any != Entity::PLACEHOLDER {
                world.entity_mut(e).insert(ChildOf(any));
                format!("{e} under {any}")
            } else {
                "no reparenting".into()
            }
        }
        18 => {
            let Some(e) = moved else { return "nothing".into() };
            if world.get::<Disabled>(e).is_some() {
                world.entity_mut(e).remove::<Disabled>();
            } else {
                world.entity_mut(e).insert(Disabled);
            }
            format!("{e} disabled toggled")
        }
        19 => {
            // Disabled entities are not in the queries above: enable them all again.
            let disabled: Vec<Entity> =
                world.query_filtered::<Entity, With<Disabled>>().iter(world).collect();
            for &e in &disabled {
                world.entity_mut(e).remove::<Disabled>();
            }
            format!("enabled {disabled:?}")
        }
        20 => {
            let Some(e) = moved else { return "nothing".into() };
            match pick(rng, 6) {
                0 => {
                    world.entity_mut(e).insert(IkPin);
                }
                1 => {
                    world.entity_mut(e).remove::<IkPin>();
                }
                2 => {
                    world.entity_mut(e).insert(IkRootMotion::default().with_return_weight(odd(rng)));
                }
                3 => {
                    world.entity_mut(e).remove::<(IkRootMotion, IkRoot)>();
                }
                4 => {
                    world.entity_mut(e).remove::<Bone>();
                }
                _ => {
                    world.entity_mut(e).remove::<IkTarget>();
                }
            }
            format!("{e} components edited")
        }
        21 => {
            if pool.len() > 60 {
                return "pool full".into();
            }
            let (s, e, t) =
                (pool[pick(rng, pool.len())], pool[pick(rng, pool.len())], pool[pick(rng, pool.len())]);
            let c = world.spawn(IkChain::new(s, e, t)).id();
            pool.push(c);
            format!("new chain {c}: {s} -> {e} at {t}")
        }
        22 => {
            let Some(c) = chain else { return "no chain".into() };
            if rng.unit() < 0.5 {
                world.entity_mut(c).remove::<IkChain>();
            } else {
                world.entity_mut(c).despawn();
            }
            format!("chain {c} removed")
        }
        23 => {
            let names = ["Hips", "RightHand", "LeftHand", "Nobody"];
            let Some(b) = bone else { return "no bone".into() };
            let name = names[pick(rng, names.len())];
            world.entity_mut(b).insert(Name::new(name));
            format!("bone {b} named {name}")
        }
        _ => {
            // A third of the edits repair: the scene is mostly one that works.
            let f = &mut first[pick(rng, first.len())];
            f.repair(world);
            format!("{} repaired", f.entity)
        }
    }
}
