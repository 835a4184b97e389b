//! The plugin logs each problem once, not once per frame: warnings captured by a global
//! `tracing` subscriber while headless apps run.
//!
//! One test function runs every case in turn, so that no other test of this binary logs into
//! the capture while a case counts its warnings.

mod common;

use std::sync::{Mutex, Once};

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
