//! Full-body IK through `IkPlugin`, headless, on the bundled humanoid's skeleton spawned as
//! entities: chains that share the spine, planted feet with root motion, pins, orientation
//! targets, look-at, pole entities, and their problems.

mod common;

#[path = "../examples/support/humanoid_glb.rs"]
mod humanoid_glb;

use bevy::platform::collections::HashMap;
use bevy::prelude::*;
use bevy_jacobian_ik::prelude::*;
use common::*;

/// The humanoid under a `Character` root at `at`: entities by joint name, and the root.
fn spawn_humanoid(world: &mut World, at: Vec3) -> (Entity, HashMap<&'static str, Entity>) {
    let root = world.spawn((Name::new("Character"), Transform::from_translation(at))).id();
    let mut by_name = HashMap::default();
    let mut entities: Vec<Entity> = Vec::new();
    for spec in humanoid_glb::skeleton() {
        let transform = Transform::from_translation(spec.translation).with_rotation(spec.rotation);
        let parent = spec.parent.map_or(root, |p| entities[p]);
        let mut entity = world.spawn((Name::new(spec.name), transform, ChildOf(parent)));
        if let Some(ik) = spec.ik {
            entity.insert(ik.bone());
        }
        entities.push(entity.id());
        by_name.insert(spec.name, entity.id());
    }
    (root, by_name)
}

fn global(app: &App, e: Entity) -> GlobalTransform {
    *app.world().get::<GlobalTransform>(e).expect("entity has a GlobalTransform")
}

fn status(app: &App, chain: Entity) -> IkStatus {
    app.world().get::<IkStatus>(chain).expect("IkChain requires IkStatus").clone()
}

fn target(app: &mut App, transform: Transform, target: IkTarget) -> Entity {
    app.world_mut().spawn((transform, target)).id()
}

/// Random in-limit angles for the bones from `start` down to `end`'s ancestors.
fn pose_path(app: &mut App, start: Entity, end: Entity, rng: &mut Rng) {
    for e in path_up(app, start, end) {
        let Some(bone) = app.world().get::<Bone>(e).cloned() else { continue };
        let mut a = Vec3::ZERO;
        for axis in 0..3 {
            if bone.dof.has(axis) {
                a[axis] = rng.range(bone.min[axis], bone.max[axis]);
            }
        }
        app.world_mut().get_mut::<Transform>(e).expect("bone").rotation = posed_rotation(&bone, a);
    }
}

#[test]
fn chains_sharing_the_spine_are_solved_together() {
    let mut app = test_app();
    let mut rng = Rng(3);
    let cases = 40;
    let mut characters = Vec::new();
    for k in 0..cases {
        let (_, bones) = spawn_humanoid(app.world_mut(), Vec3::new(k as f32 * 3.0, 0.0, 0.0));
        characters.push(bones);
    }
    // Targets: both hands of a random in-limit upper-body pose.
    app.update();
    let mut goals = Vec::new();
    for bones in &characters {
        pose_path(&mut app, bones["Spine"], bones["LeftHand"], &mut rng);
        pose_path(&mut app, bones["RightClavicle"], bones["RightHand"], &mut rng);
    }
    app.update();
    for bones in &characters {
        goals.push([
            global(&app, bones["LeftHand"]).translation(),
            global(&app, bones["RightHand"]).translation(),
        ]);
    }
    // Back to rest; one chain per hand from the spine.
    let mut chains = Vec::new();
    for (bones, goal) in characters.iter().zip(&goals) {
        for (&hand, &at) in ["LeftHand", "RightHand"].iter().zip(goal) {
            for e in path_up(&app, bones["Spine"], bones[hand]) {
                if let Some(bone) = app.world().get::<Bone>(e).cloned() {
                    app.world_mut().get_mut::<Transform>(e).expect("bone").rotation =
                        posed_rotation(&bone, Vec3::ZERO);
                }
            }
            let t = target(&mut app, Transform::from_translation(at), IkTarget::POSITION);
            let chain = app.world_mut().spawn(IkChain::new(bones["Spine"], bones[hand], t)).id();
            chains.push((chain, bones[hand], at));
        }
    }
    app.update();
    let mut both = 0;
    for pair in chains.chunks(2) {
        let mut ok = true;
        for &(chain, hand, at) in pair {
            let s = status(&app, chain);
            assert!(s.problem.is_none(), "no problem: {:?}", s.problem);
            assert!(s.full_body, "two hands from the spine are one full-body problem");
            let distance = global(&app, hand).translation().distance(at);
            if s.reached {
                assert!(distance <= s.error + 1e-4, "reported reached, but {distance} from the target");
            }
            ok &= s.reached;
        }
        both += usize::from(ok);
    }
    assert!(bones_within_limits(app.world_mut()), "limits hold");
    println!("plugin: both hands reached in {both} of {cases} characters, in one frame");
    assert!(both as f64 >= 0.95 * cases as f64, "both hands reached in only {both} of {cases}");
}

#[test]
fn planted_feet_stay_while_the_root_moves_for_a_hand() {
    let mut app = test_app();
    let (root, bones) = spawn_humanoid(app.world_mut(), Vec3::ZERO);
    app.world_mut().entity_mut(root).insert(IkRootMotion::default());
    app.update();
    let mut feet = Vec::new();
    for (thigh, foot) in [("LeftThigh", "LeftFoot"), ("RightThigh", "RightFoot")] {
        let planted = global(&app, bones[foot]);
        let t = target(&mut app, planted.compute_transform(), IkTarget::WITH_ROTATION);
        app.world_mut().spawn(IkChain::new(bones[thigh], bones[foot], t).with_priority(IkPriority::Primary));
        feet.push((bones[foot], planted));
    }
    // Low, forward and to the right: only a lowered, turned body gets the hand there.
    let goal = Vec3::new(-0.55, 0.65, 0.45);
    let t = target(&mut app, Transform::from_translation(goal), IkTarget::POSITION);
    let hand = app.world_mut().spawn(IkChain::new(bones["Spine"], bones["RightHand"], t)).id();
    app.update();
    let s = status(&app, hand);
    assert!(s.reached, "the hand reaches by moving the body: {s:?}");
    assert!(
        global(&app, bones["RightHand"]).translation().distance(goal) <= s.error + 1e-4,
        "hand at the target"
    );
    for (foot, planted) in feet {
        let now = global(&app, foot);
        let moved = now.translation().distance(planted.translation());
        let turned = now.rotation().angle_between(planted.rotation()).to_degrees();
        println!("plugin: planted foot moved {moved:.2e} m, turned {turned:.4}°");
        assert!(moved < 1e-4 * 1.75, "a planted foot moved {moved} m");
        assert!(turned < 0.5, "a planted foot turned {turned}°");
    }
    let root_now = *app.world().get::<Transform>(root).expect("root");
    assert!(root_now.translation.distance(Vec3::ZERO) > 0.01, "the root moved: {root_now:?}");
    assert!(bones_within_limits(app.world_mut()), "limits hold");
    assert!(all_transforms_finite(app.world_mut()), "finite");
}

#[test]
fn a_pinned_bone_keeps_its_world_pose() {
    let mut app = test_app();
    let (root, bones) = spawn_humanoid(app.world_mut(), Vec3::new(0.0, 0.0, 1.0));
    app.world_mut().entity_mut(bones["LeftHand"]).insert(IkPin);
    app.update();
    let before = global(&app, bones["LeftHand"]);
    let goal = Vec3::new(-0.3, 1.1, 1.4);
    let t = target(&mut app, Transform::from_translation(goal), IkTarget::POSITION);
    let chain = app.world_mut().spawn(IkChain::new(bones["Spine"], bones["RightHand"], t)).id();
    for frame in 0..3 {
        app.world_mut().get_mut::<Transform>(t).expect("target").translation.y = 1.1 + 0.02 * frame as f32;
        app.update();
        let s = status(&app, chain);
        assert!(s.reached, "frame {frame}: the right hand reaches: {s:?}");
        let now = global(&app, bones["LeftHand"]);
        let moved = now.translation().distance(before.translation());
        assert!(moved < 1e-4, "frame {frame}: pinned hand moved {moved} m");
        assert!(now.rotation().angle_between(before.rotation()).to_degrees() < 0.1, "pinned hand turned");
    }
    assert!(
        app.world().get::<Transform>(root).expect("root").translation != Vec3::new(0.0, 0.0, 1.0),
        "root moved"
    );
}

#[test]
fn orientation_targets_turn_the_end_bone() {
    let mut app = test_app();
    let mut rng = Rng(5);
    let (_, bones) = spawn_humanoid(app.world_mut(), Vec3::ZERO);
    let (start, end) = (bones["RightUpperArm"], bones["RightHand"]);
    let t = target(&mut app, Transform::default(), IkTarget::WITH_ROTATION);
    let chain = app.world_mut().spawn(IkChain::new(start, end, t).with_max_iterations(300)).id();
    let cases = 30;
    let mut ok = 0;
    for _ in 0..cases {
        app.world_mut().get_mut::<IkChain>(chain).expect("chain").weight = 0.0;
        pose_path(&mut app, start, end, &mut rng);
        app.update();
        let goal = global(&app, end).compute_transform();
        for e in path_up(&app, start, end) {
            if let Some(bone) = app.world().get::<Bone>(e).cloned() {
                app.world_mut().get_mut::<Transform>(e).expect("bone").rotation =
                    posed_rotation(&bone, Vec3::ZERO);
            }
        }
        *app.world_mut().get_mut::<Transform>(t).expect("target") = goal;
        app.world_mut().get_mut::<IkChain>(chain).expect("chain").weight = 1.0;
        app.update();
        let now = global(&app, end);
        let angle = now.rotation().angle_between(goal.rotation).to_degrees();
        let s = status(&app, chain);
        if s.reached {
            assert!(angle <= 0.5, "reported reached but {angle}° off");
            assert!(now.translation().distance(goal.translation) <= s.error + 1e-4, "and at the position");
            ok += 1;
        }
    }
    println!("plugin: hand position + orientation reached in {ok} of {cases}");
    assert!(ok as f64 >= 0.9 * cases as f64, "orientation targets reached in {ok} of {cases}");
}

#[test]
fn look_at_aims_the_head() {
    let mut app = test_app();
    let (_, bones) = spawn_humanoid(app.world_mut(), Vec3::ZERO);
    let point = Vec3::new(0.8, 1.9, 1.5);
    let t = target(&mut app, Transform::from_translation(point), IkTarget::POSITION);
    let chain =
        app.world_mut().spawn(IkChain::new(bones["Neck"], bones["Head"], t).with_look_at(Vec3::Z)).id();
    app.update();
    let s = status(&app, chain);
    assert!(s.reached, "the head turns to the point: {s:?}");
    let head = global(&app, bones["Head"]);
    let angle = (head.rotation() * Vec3::Z).angle_between(point - head.translation()).to_degrees();
    assert!(angle < 0.5, "the head's forward axis is {angle}° off the point");
}

#[test]
fn pole_entities_choose_the_bend_plane() {
    let mut app = test_app();
    let mut elbows = Vec::new();
    for (k, pole_offset) in [Vec3::new(-0.3, -0.6, -0.1), Vec3::new(-0.5, 0.3, -0.2)].into_iter().enumerate()
    {
        let at = Vec3::new(k as f32 * 3.0, 0.0, 0.0);
        let (_, bones) = spawn_humanoid(app.world_mut(), at);
        app.update();
        let shoulder = global(&app, bones["RightUpperArm"]).translation();
        let pole = app.world_mut().spawn(Transform::from_translation(shoulder + pole_offset)).id();
        let t = target(
            &mut app,
            Transform::from_translation(at + Vec3::new(-0.35, 1.15, 0.35)),
            IkTarget::POSITION,
        );
        let chain = app
            .world_mut()
            .spawn(IkChain::new(bones["RightUpperArm"], bones["RightHand"], t).with_pole(pole))
            .id();
        elbows.push((chain, bones["RightForearm"], at));
    }
    app.update();
    let mut positions = Vec::new();
    for &(chain, elbow, at) in &elbows {
        let s = status(&app, chain);
        assert!(s.reached && s.problem.is_none(), "reached with a pole: {s:?}");
        positions.push(global(&app, elbow).translation() - at);
    }
    println!("plugin: elbows {:?}, {:.3} m apart", positions, positions[0].distance(positions[1]));
    assert!(positions[0].y < positions[1].y - 0.05, "the low pole's elbow is lower than the high pole's");
}

/// The angle at the shoulder–hand line between the elbow's offset from it and `pole`'s, degrees.
fn right_bend_angle(app: &App, bones: &HashMap<&'static str, Entity>, pole: Vec3) -> f32 {
    let shoulder = global(app, bones["RightUpperArm"]).translation();
    let axis = (global(app, bones["RightHand"]).translation() - shoulder).normalize();
    let off = |p: Vec3| (p - shoulder).reject_from_normalized(axis);
    off(global(app, bones["RightForearm"]).translation()).angle_between(off(pole)).to_degrees()
}

/// A pole that the chain's own bones carry (a child of the upper arm) turns with the bend it
/// asks for (before: the arm turned to its limit, the elbow 66° from the pole, and the chain
/// said it had reached): it is a problem, reported once, and the other chains go on. A pole on
/// the body above the chain's start is used.
#[test]
fn a_pole_the_chain_moves_is_a_problem() {
    let mut app = test_app();
    let (_, bones) = spawn_humanoid(app.world_mut(), Vec3::ZERO);
    let pole_at = Transform::from_xyz(-0.3, -0.5, -0.1);
    let carried = app.world_mut().spawn((pole_at, ChildOf(bones["RightUpperArm"]))).id();
    let t = target(&mut app, Transform::from_xyz(-0.35, 1.15, 0.35), IkTarget::POSITION);
    let chain = app
        .world_mut()
        .spawn(IkChain::new(bones["RightUpperArm"], bones["RightHand"], t).with_pole(carried))
        .id();
    let other_t = target(&mut app, Transform::from_xyz(0.35, 1.15, 0.35), IkTarget::POSITION);
    let other = app.world_mut().spawn(IkChain::new(bones["LeftUpperArm"], bones["LeftHand"], other_t)).id();
    let arm = *app.world().get::<Transform>(bones["RightUpperArm"]).expect("arm");
    let mut reports = 0;
    for _ in 0..4 {
        app.update();
        reports += take_reports(&mut app, chain);
    }
    let s = status(&app, chain);
    assert_eq!(s.problem, Some(IkProblem::PoleMovesWithChain), "{s:?}");
    assert!(IkProblem::PoleMovesWithChain.to_string().contains("pole"), "the message says what");
    assert_eq!(reports, 1, "reported once");
    assert_eq!(
        *app.world().get::<Transform>(bones["RightUpperArm"]).expect("arm"),
        arm,
        "the arm keeps its pose"
    );
    assert!(status(&app, other).reached, "the other chain keeps solving");
    // The same pole on the chest, above the chain's start: used.
    let chest = app.world().get::<ChildOf>(bones["RightUpperArm"]).expect("parent").parent();
    app.world_mut().entity_mut(carried).insert(ChildOf(chest));
    app.update();
    app.update();
    let s = status(&app, chain);
    assert!(s.reached && s.problem.is_none(), "a pole on the body above the start: {s:?}");
}

/// A pole hanging from bones that a chain solved earlier in the frame moved (the left hand,
/// which the left arm's chain moves first) is where that chain put it when the right arm is
/// solved, as a target there would be: the elbow bends as it does for a pole that stood there
/// all along (a second character, the same frame's solve from the same pose).
#[test]
fn a_pole_follows_the_bones_an_earlier_chain_moved() {
    let mut app = test_app();
    let (_, bones) = spawn_humanoid(app.world_mut(), Vec3::ZERO);
    let pole = app.world_mut().spawn((Transform::from_xyz(0.0, -0.4, 0.0), ChildOf(bones["LeftHand"]))).id();
    app.update();
    let left_t = target(&mut app, Transform::from_xyz(0.05, 1.45, 0.45), IkTarget::POSITION);
    app.world_mut().spawn(IkChain::new(bones["LeftUpperArm"], bones["LeftHand"], left_t).with_order(0));
    let right = |app: &mut App, at: Vec3, bones: &HashMap<&'static str, Entity>, pole: Entity| {
        let t = target(app, Transform::from_translation(at + Vec3::new(-0.3, 1.2, 0.4)), IkTarget::POSITION);
        app.world_mut()
            .spawn(IkChain::new(bones["RightUpperArm"], bones["RightHand"], t).with_pole(pole).with_order(1))
            .id()
    };
    let chain = right(&mut app, Vec3::ZERO, &bones, pole);
    let read_at = global(&app, pole).translation();
    app.update();
    let s = status(&app, chain);
    assert!(s.reached && s.problem.is_none(), "{s:?}");
    let now = global(&app, pole).translation();
    let (followed, stale) = (right_bend_angle(&app, &bones, now), right_bend_angle(&app, &bones, read_at));
    // The same right arm on a second character, its pole standing where the first one's ended.
    let at = Vec3::new(3.0, 0.0, 0.0);
    let (_, other) = spawn_humanoid(app.world_mut(), at);
    let standing = app.world_mut().spawn(Transform::from_translation(now + at)).id();
    let control = right(&mut app, at, &other, standing);
    app.update();
    assert!(status(&app, control).reached);
    let expected = right_bend_angle(&app, &other, now + at);
    println!(
        "plugin: the pole moved {:.3} m; the elbow is {followed:.2}° from it ({stale:.2}° from where it was read), with a pole there all along {expected:.2}°",
        now.distance(read_at)
    );
    assert!(now.distance(read_at) > 0.2, "the left hand carried the pole away");
    assert!(
        (followed - expected).abs() < 0.1,
        "bent for the pole where it is: {followed}° against {expected}°"
    );
}

/// A target with a zero scale has a position but no rotation: with an orientation goal it is
/// `NonFiniteTarget` (reported once, and the message says that a zero scale can be the cause);
/// a position-only chain on the same target reaches it.
#[test]
fn a_zero_scaled_target_has_no_rotation_to_match() {
    let mut app = test_app();
    let (_, bones) = spawn_humanoid(app.world_mut(), Vec3::ZERO);
    let at = Transform::from_xyz(-0.35, 1.15, 0.35).with_scale(Vec3::ZERO);
    let t = target(&mut app, at, IkTarget::WITH_ROTATION);
    let chain = app.world_mut().spawn(IkChain::new(bones["RightUpperArm"], bones["RightHand"], t)).id();
    let mut reports = 0;
    for _ in 0..3 {
        app.update();
        reports += take_reports(&mut app, chain);
    }
    let s = status(&app, chain);
    assert_eq!(s.problem, Some(IkProblem::NonFiniteTarget), "{s:?}");
    assert!(IkProblem::NonFiniteTarget.to_string().contains("zero scale"), "the message names the cause");
    assert_eq!(reports, 1, "reported once");
    assert!(all_transforms_finite(app.world_mut()));
    app.world_mut().entity_mut(t).insert(IkTarget::POSITION);
    app.update();
    let s = status(&app, chain);
    assert!(s.reached && s.problem.is_none(), "position only: {s:?}");
}

#[test]
fn a_missing_pole_is_one_problem() {
    let mut app = test_app();
    let (_, bones) = spawn_humanoid(app.world_mut(), Vec3::ZERO);
    let pole = app.world_mut().spawn(Transform::default()).id();
    app.world_mut().despawn(pole);
    let t = target(&mut app, Transform::from_xyz(-0.35, 1.15, 0.35), IkTarget::POSITION);
    let chain = app
        .world_mut()
        .spawn(IkChain::new(bones["RightUpperArm"], bones["RightHand"], t).with_pole(pole))
        .id();
    let other_t = target(&mut app, Transform::from_xyz(0.35, 1.15, 0.35), IkTarget::POSITION);
    let other = app.world_mut().spawn(IkChain::new(bones["LeftUpperArm"], bones["LeftHand"], other_t)).id();
    let mut reports = 0;
    for _ in 0..3 {
        app.update();
        reports += take_reports(&mut app, chain);
    }
    let s = status(&app, chain);
    assert_eq!(s.problem, Some(IkProblem::MissingEntity { entity: pole, role: ChainRole::Pole }), "named");
    assert_eq!(reports, 1, "reported once");
    assert!(status(&app, other).reached, "the other chain keeps solving");
    assert!(all_transforms_finite(app.world_mut()), "finite");
}

#[test]
fn joint_solve_with_weight_zero_leaves_the_pose() {
    let mut app = test_app();
    let (root, bones) = spawn_humanoid(app.world_mut(), Vec3::ZERO);
    app.world_mut().entity_mut(root).insert(IkRootMotion::default());
    app.update();
    let before: Vec<(Entity, Transform)> =
        bones.values().map(|&e| (e, *app.world().get::<Transform>(e).expect("bone"))).collect();
    for hand in ["LeftHand", "RightHand"] {
        let t = target(&mut app, Transform::from_xyz(0.0, 1.2, 0.5), IkTarget::POSITION);
        app.world_mut().spawn(IkChain::new(bones["Spine"], bones[hand], t).with_weight(0.0));
    }
    app.update();
    for (e, t) in before {
        let now = *app.world().get::<Transform>(e).expect("bone");
        assert!(now.rotation.angle_between(t.rotation) < 1e-5, "weight 0 leaves {e} as it was");
    }
    assert_eq!(*app.world().get::<Transform>(root).expect("root"), Transform::IDENTITY, "root unmoved");
}

/// A chain faded out (weight 0) solved with others that are not (the feet, primary, with root
/// motion) moves nothing: not the root, not the bones it shares with them. The pose is the one
/// the other chains give alone, bit for bit, and its status is measured there with no
/// iteration, also where the incoming pose has an angle outside its limits (the right elbow
/// here), which a solve would clamp. (Before, its goal took part in the solve: the hips dropped
/// towards its target.)
#[test]
fn a_chain_at_weight_zero_moves_nothing_in_a_full_body_solve() {
    let mut app = test_app();
    let mut characters = Vec::new();
    for (k, faded_hand) in [true, false].into_iter().enumerate() {
        let at = Vec3::new(k as f32 * 3.0, 0.0, 0.0);
        let (root, bones) = spawn_humanoid(app.world_mut(), at);
        app.world_mut().entity_mut(root).insert(IkRootMotion::default());
        app.update();
        // (After the bone took its rest.)
        let elbow = bones["RightForearm"];
        let max = app.world().get::<Bone>(elbow).map(|b| b.max.y).expect("elbow bone");
        app.world_mut().get_mut::<Transform>(elbow).expect("forearm").rotation *=
            Quat::from_rotation_y(max + 0.4);
        for (thigh, foot) in [("LeftThigh", "LeftFoot"), ("RightThigh", "RightFoot")] {
            let standing = global(&app, bones[foot]);
            let t = target(&mut app, Transform::from_matrix(standing.to_matrix()), IkTarget::WITH_ROTATION);
            let chain = IkChain::new(bones[thigh], bones[foot], t).with_priority(IkPriority::Primary);
            app.world_mut().spawn(chain);
        }
        // A low target ahead, which the hand reaches only if the hips drop and turn.
        let t = target(
            &mut app,
            Transform::from_translation(at + Vec3::new(-0.3, 0.45, 0.55)),
            IkTarget::POSITION,
        );
        let hand = faded_hand.then(|| {
            app.world_mut().spawn(IkChain::new(bones["Spine"], bones["RightHand"], t).with_weight(0.0)).id()
        });
        characters.push((root, bones, at, hand, t));
    }
    for _ in 0..3 {
        app.update();
    }
    let (faded, alone) = (&characters[0], &characters[1]);
    let local = |app: &App, e: Entity| *app.world().get::<Transform>(e).expect("transform");
    let mut root = local(&app, faded.0);
    root.translation += alone.2 - faded.2;
    assert_eq!(root, local(&app, alone.0), "the root is where the feet alone put it");
    for (name, &e) in &faded.1 {
        assert_eq!(local(&app, e), local(&app, alone.1[name]), "{name} is as the feet alone put it");
    }
    let hand = faded.3.expect("the faded chain");
    let s = status(&app, hand);
    let distance =
        global(&app, faded.1["RightHand"]).translation().distance(global(&app, faded.4).translation());
    assert!(s.problem.is_none() && !s.reached && s.iterations == 0, "{s:?}");
    assert!((s.error - distance).abs() < 1e-4, "measured where the hand is: {} against {distance}", s.error);
    // Faded in, the hand reaches, the hips moving for it.
    app.world_mut().get_mut::<IkChain>(hand).expect("chain").weight = 1.0;
    app.update();
    let s = status(&app, hand);
    assert!(s.reached, "weight 1: {s:?}");
    assert_ne!(
        local(&app, faded.0).translation + alone.2 - faded.2,
        local(&app, alone.0).translation,
        "the root moved for the hand"
    );
}

/// A chain at weight 0 joins no set: two leg chains beside a chain from the hips (above both
/// thighs) faded out are each solved alone by their own method, as without it (before, the three
/// were one full-body set).
#[test]
fn a_chain_at_weight_zero_joins_no_set() {
    let mut app = test_app();
    let (_, bones) = spawn_humanoid(app.world_mut(), Vec3::ZERO);
    app.world_mut().entity_mut(bones["Hips"]).insert(Bone::new(Dof::XYZ));
    app.update();
    let mut legs = Vec::new();
    for (thigh, foot) in [("LeftThigh", "LeftFoot"), ("RightThigh", "RightFoot")] {
        let at = global(&app, bones[foot]).translation() + Vec3::new(0.0, 0.1, 0.1);
        let t = target(&mut app, Transform::from_translation(at), IkTarget::POSITION);
        legs.push(app.world_mut().spawn(IkChain::new(bones[thigh], bones[foot], t)).id());
    }
    let t = target(&mut app, Transform::from_xyz(0.2, 1.4, 0.5), IkTarget::POSITION);
    let faded = app.world_mut().spawn(IkChain::new(bones["Hips"], bones["Head"], t).with_weight(0.0)).id();
    app.update();
    for &leg in &legs {
        let s = status(&app, leg);
        assert!(s.reached && !s.full_body, "a leg solved alone: {s:?}");
    }
    let s = status(&app, faded);
    assert!(s.problem.is_none() && s.iterations == 0 && !s.full_body, "{s:?}");
}

/// A scene like the `full_body` example's on a test app: feet planted on a step and the ground
/// (primary, with orientation and knee poles), both hands (their targets lower than the
/// example's) and a look-at, root motion. Returns
/// each chain with its target and kind ("foot", "hand" or "look").
fn full_body_scene(app: &mut App) -> Vec<(Entity, Entity, &'static str)> {
    let (root, bones) = spawn_humanoid(app.world_mut(), Vec3::ZERO);
    app.world_mut().entity_mut(root).insert(IkRootMotion::default());
    let step = 0.18;
    let mut chains = Vec::new();
    for (thigh, foot, at, x) in [
        ("LeftThigh", "LeftFoot", Vec3::new(0.10, step + 0.08, 0.12), 0.10),
        ("RightThigh", "RightFoot", Vec3::new(-0.10, 0.08, -0.02), -0.10),
    ] {
        let t = target(app, Transform::from_translation(at), IkTarget::WITH_ROTATION);
        let pole = app.world_mut().spawn(Transform::from_xyz(x, 0.5, 1.5)).id();
        let chain =
            IkChain::new(bones[thigh], bones[foot], t).with_priority(IkPriority::Primary).with_pole(pole);
        chains.push((app.world_mut().spawn(chain).id(), t, "foot"));
    }
    for (hand, at, palm) in [
        ("LeftHand", Vec3::new(0.32, 1.05, 0.42), Vec3::new(0.08, 0.0, 0.0)),
        ("RightHand", Vec3::new(-0.36, 0.8, 0.45), Vec3::new(-0.08, 0.0, 0.0)),
    ] {
        let t = target(app, Transform::from_translation(at), IkTarget::POSITION);
        let chain = IkChain::new(bones["Spine"], bones[hand], t).with_effector_offset(palm);
        chains.push((app.world_mut().spawn(chain).id(), t, "hand"));
    }
    let t = target(app, Transform::from_xyz(-0.6, 1.3, 1.4), IkTarget::POSITION);
    let chain = IkChain::new(bones["Neck"], bones["Head"], t).with_look_at(Vec3::Z);
    chains.push((app.world_mut().spawn(chain).id(), t, "look"));
    chains
}

/// The `full_body`-like scene: every goal is met every frame while the targets move, and a
/// warm frame takes few iterations (measured: a median of 1, at most 100, in frames 6-14 of a
/// start-up the rounding decides; at most 10 before the root kept its scale bit for bit; at
/// most 5 with the chains solved in the opposite order, the look-at's goal first; 2 and 8
/// before a lower level stopped locking angles at a limit that a higher one needs).
#[test]
fn the_full_body_scene_holds_every_goal() {
    let mut app = test_app();
    let chains = full_body_scene(&mut app);
    let mut warm_iterations = Vec::new();
    for frame in 0..60 {
        // The hand and look targets drift a little each frame.
        for &(_, t, kind) in &chains {
            if kind != "foot" {
                let mut tr = app.world_mut().get_mut::<Transform>(t).expect("target");
                tr.translation += Vec3::new(0.002, -0.001, 0.001) * (frame as f32 * 0.3).sin();
            }
        }
        app.update();
        for &(chain, _, kind) in &chains {
            let s = status(&app, chain);
            assert!(s.problem.is_none(), "frame {frame}: {kind}: {:?}", s.problem);
            assert!(s.reached, "frame {frame}: {kind} not reached: {s:?}");
            if frame > 5 {
                warm_iterations.push(s.iterations);
            }
        }
    }
    warm_iterations.sort_unstable();
    let median = warm_iterations[warm_iterations.len() / 2];
    println!(
        "plugin: full-body scene, warm frames: median {median} iterations, max {:?}",
        warm_iterations.last()
    );
    assert!(median <= 10, "warm frames take {median} iterations");
    assert!(bones_within_limits(app.world_mut()), "limits hold");
}

/// The `full_body` scene with still targets: once every goal is met and the pulls (rest pose,
/// poles, root return) have settled, a frame takes 0 iterations and writes no transform
/// (measured: 54, 76, 100, 86 and 32 iterations in frames 0-4, then 0; the path depends on
/// rounding: with the chains in the opposite order 54, 52, 32 and 25, with the look target
/// moved by 1 µm 54, 100, 72, 27 and 7; 100, 58, 32, 20 and 8 before a lower
/// level stopped locking angles at a limit that a higher one needs; before the bound, 1
/// iteration and 19 bones changed every frame through frame 59).
#[test]
fn a_still_full_body_scene_settles_and_stops_touching_transforms() {
    let mut app = test_app();
    let chains = full_body_scene(&mut app);
    track_changed_bones(&mut app);
    let mut settling = Vec::new();
    for frame in 0..30 {
        app.update();
        if frame < 10 {
            settling.push(chains.iter().map(|&(c, _, _)| status(&app, c).iterations).max().unwrap_or(0));
            if frame == 9 {
                println!("plugin: still full-body scene, iterations in frames 0-9: {settling:?}");
            }
            continue;
        }
        for &(chain, _, kind) in &chains {
            let s = status(&app, chain);
            assert!(s.reached && s.iterations == 0, "frame {frame}: {kind}: {s:?}");
        }
        let changed = changed_bones(&app);
        assert_eq!(changed, 0, "frame {frame}: a settled scene must not mark bones changed");
    }
}

/// A chain solved in a full-body problem records its own error history (the panel plots it),
/// also when it is not the problem's first chain (whose settings the problem takes). Before,
/// both hands got the problem's worst goal error, and only if the first chain (a foot) recorded.
#[test]
fn a_full_body_chain_records_its_own_errors() {
    let mut app = test_app();
    let chains = full_body_scene(&mut app);
    let hands = [chains[2].0, chains[3].0];
    for hand in hands {
        app.world_mut().get_mut::<IkChain>(hand).expect("chain").record_errors = true;
    }
    app.update();
    let [left, right] = hands.map(|hand| status(&app, hand));
    println!("left hand: {:?}\nright hand: {:?}", left.errors, right.errors);
    for hand in [&left, &right] {
        assert!(hand.reached, "{hand:?}");
        assert_eq!(
            hand.errors.len(),
            hand.iterations as usize + 1,
            "before each iteration and after the last"
        );
        assert_eq!(
            *hand.errors.last().expect("recorded"),
            hand.error,
            "the history ends at the chain's error"
        );
    }
    assert_ne!(left.errors, right.errors, "each hand has its own history");
    let foot = status(&app, chains[0].0);
    assert!(
        foot.iterations > 0 && foot.errors.is_empty(),
        "a chain that does not ask records nothing: {foot:?}"
    );
}

/// A skeleton root that is itself a limited bone, and that IK re-places (here by root motion;
/// pins and pinned chains write the root the same way): the turn IK gives the whole skeleton
/// is the root's placement, not its bone's angles. Before, each frame read that turn back into
/// the bone's angles and cut it at the limits, so the solve rebuilt it every frame and the
/// root's `Transform` was written every frame, and a blend (weight below 1) left the bone's
/// angles beyond their limits.
#[test]
fn a_limited_bone_on_a_re_placed_root_keeps_the_turn_ik_gave_the_skeleton() {
    for (case, weight) in [("root motion", 1.0), ("root motion, weight 0.5", 0.5)] {
        let mut app = test_app();
        let limit = 0.2;
        let root = app
            .world_mut()
            .spawn((
                Transform::default(),
                Bone::new(Dof::Y).with_limits(Vec3::splat(-limit), Vec3::splat(limit)),
            ))
            .id();
        let arm = app.world_mut().spawn((Transform::from_xyz(1.0, 0.0, 0.0), ChildOf(root))).id();
        let hand = app.world_mut().spawn((Transform::from_xyz(0.0, 0.0, 0.5), ChildOf(arm))).id();
        app.world_mut().entity_mut(root).insert(IkRootMotion::default().with_return_weight(0.0));
        // The end must turn 1 rad about Y: the root's bone gives 0.2 at most, the placement
        // the rest.
        let turn = Quat::from_rotation_y(1.0);
        let goal = Transform::from_translation(turn * Vec3::new(1.0, 0.0, 0.5)).with_rotation(turn);
        let t = target(&mut app, goal, IkTarget::WITH_ROTATION);
        let chain = app.world_mut().spawn(IkChain::new(root, hand, t).with_weight(weight)).id();
        track_changed_bones(&mut app);
        let mut iterations = Vec::new();
        let mut changed = Vec::new();
        for frame in 0..10 {
            app.update();
            let s = status(&app, chain);
            iterations.push(s.iterations);
            changed.push(changed_bones(&app));
            let bone = app.world().get::<Bone>(root).expect("root bone");
            assert!(
                bone.angles.y.abs() <= limit,
                "{case}, frame {frame}: the root's bone within its limits: {}",
                bone.angles
            );
            if weight == 1.0 {
                assert!(s.reached && s.problem.is_none(), "{case}, frame {frame}: {s:?}");
                let r = global(&app, hand).rotation();
                assert!(r.angle_between(turn) < 1e-2, "{case}, frame {frame}: the hand turned {r}");
            }
        }
        println!("plugin: {case}: iterations per frame {iterations:?}, changed {changed:?}");
        if weight == 1.0 {
            assert!(iterations[2..].iter().all(|&n| n == 0), "{case}: settles: {iterations:?}");
            assert!(
                changed[2..].iter().all(|&n| n == 0),
                "{case}: a settled root is not written: {changed:?}"
            );
            // The bone's settings edited (a panel slider): its angles are read again from its
            // own part of the transform, and the turn stays the placement.
            app.world_mut().get_mut::<Bone>(root).expect("root bone").stiffness = Vec3::splat(2.0);
            app.update();
            let s = status(&app, chain);
            let bone = app.world().get::<Bone>(root).expect("root bone");
            assert!(s.reached && s.iterations == 0, "{case}: after an edit of the bone: {s:?}");
            assert!(bone.angles.y.abs() <= limit, "{case}: after an edit, within limits: {}", bone.angles);
        }
    }
}

/// A root bone IK re-placed that then stops being the skeleton's root (its root motion removed
/// and the character parented under another entity) is read as its whole `Transform` again:
/// the pose the solver sees is the one on screen, so a hand on its target stays there with no
/// iteration (read as the bone's own part only, the placement would be lost and the hand jump).
#[test]
fn a_re_placed_root_bone_that_is_no_longer_the_root_is_read_whole() {
    let mut app = test_app();
    let motion = IkRootMotion::default().with_return_weight(0.0);
    let root = app.world_mut().spawn((Transform::default(), Bone::new(Dof::Y), motion)).id();
    let arm = app.world_mut().spawn((Transform::from_xyz(1.0, 0.0, 0.0), ChildOf(root))).id();
    let hand = app.world_mut().spawn((Transform::from_xyz(0.0, 0.0, 0.5), ChildOf(arm))).id();
    let turn = Quat::from_rotation_y(1.0);
    let goal = Transform::from_translation(turn * Vec3::new(1.0, 0.0, 0.5)).with_rotation(turn);
    let t = target(&mut app, goal, IkTarget::WITH_ROTATION);
    let chain = app.world_mut().spawn(IkChain::new(root, hand, t)).id();
    for _ in 0..3 {
        app.update();
    }
    let s = status(&app, chain);
    assert!(s.reached && s.iterations == 0, "settled: {s:?}");
    let bone = app.world().get::<Bone>(root).expect("root bone").angles.y;
    assert!((bone - 1.0).abs() > 0.05, "the test needs a turn shared with the placement (bone {bone})");
    let before = global(&app, hand);
    let level = app.world_mut().spawn(Transform::default()).id();
    app.world_mut().entity_mut(root).remove::<(IkRootMotion, IkRoot)>().insert(ChildOf(level));
    app.update();
    let s = status(&app, chain);
    assert!(s.reached && s.iterations == 0, "read as it is on screen: {s:?}");
    let after = global(&app, hand);
    assert!(after.translation().distance(before.translation()) < 1e-4, "the hand stays: {after:?}");
}

/// Two hands from the spine, the right one's target far beyond its reach, in a scene that
/// stands still: the full-body set never meets that goal, and each frame solved again from its
/// own result spends iterations on it (stall detection). Once a solve leaves the skeleton as it
/// was, bit for bit, nothing the next one depends on has changed, so it is not run: the status
/// repeats it with 0 iterations (`IkStatus::repeated`) and no bone is written, until a target
/// moves.
#[test]
fn a_still_full_body_set_that_cannot_meet_a_goal_stops_solving_once_it_repeats() {
    // Two hands from the spine, the right one's target out of reach: the chains and the left
    // target.
    let set = |app: &mut App| {
        let (_, bones) = spawn_humanoid(app.world_mut(), Vec3::ZERO);
        let left = target(app, Transform::from_xyz(0.35, 1.2, 0.35), IkTarget::POSITION);
        let right = target(app, Transform::from_xyz(-3.5, 1.2, 0.5), IkTarget::POSITION);
        let chains = [
            app.world_mut().spawn(IkChain::new(bones["Spine"], bones["LeftHand"], left)).id(),
            app.world_mut().spawn(IkChain::new(bones["Spine"], bones["RightHand"], right)).id(),
        ];
        (chains, left)
    };
    let mut app = test_app();
    let (chains, left) = set(&mut app);
    track_changed_bones(&mut app);
    let mut frames = Vec::new();
    for frame in 0..12 {
        if frame == 8 {
            app.world_mut().get_mut::<Transform>(left).expect("target").translation.y += 0.01;
        }
        app.update();
        frames.push((chains.map(|c| status(&app, c)), changed_bones(&app)));
    }
    let per_frame: Vec<_> =
        frames.iter().map(|(s, changed)| (s[0].iterations, s[0].repeated, *changed)).collect();
    println!(
        "plugin: a still full-body set with a goal beyond reach, per frame (iterations, repeated, bones changed): {per_frame:?}"
    );
    let first_repeat = frames.iter().position(|(s, _)| s[0].repeated).expect("the set repeats");
    assert!(first_repeat < 8, "repeats before the target moves: {per_frame:?}");
    // Solved until then (stall detection ends the later solves), and again once a target moved.
    let stall = bevy_jacobian_ik::solver::SolveSettings::DEFAULT_STALL_ITERATIONS;
    for (frame, (s, _)) in frames.iter().enumerate().filter(|&(f, _)| f < first_repeat || f >= 8) {
        assert!(!s[0].repeated && !s[1].repeated && s[0].iterations > 0, "frame {frame}: {s:?}");
        if frame > 0 {
            assert!(s[0].iterations <= stall + 2, "frame {frame}: {s:?}");
        }
    }
    for (frame, (s, changed)) in frames.iter().enumerate() {
        assert!(s[0].full_body && s[1].full_body && s[0].reached && !s[1].reached, "frame {frame}: {s:?}");
        if (first_repeat..8).contains(&frame) {
            let (last, _) = &frames[frame - 1];
            for (now, then) in s.iter().zip(last) {
                assert!(now.repeated && now.iterations == 0, "frame {frame}: {now:?}");
                assert_eq!(
                    (now.error.to_bits(), now.stop),
                    (then.error.to_bits(), then.stop),
                    "frame {frame}"
                );
            }
            assert_eq!(*changed, 0, "frame {frame}: no bone written");
        }
        if frame == 8 {
            assert!(!s[0].repeated && !s[1].repeated, "the target moved: solved again: {s:?}");
        }
    }
    // Once it repeats, a blend weight changed on either chain of the set is another input
    // (on the chain that holds the set's memory, which is made again with the change, and on
    // the other, whose weight the memory compares).
    for k in 0..2 {
        let mut app = test_app();
        let (chains, _) = set(&mut app);
        for _ in 0..8 {
            app.update();
        }
        assert!(status(&app, chains[0]).repeated, "{:?}", status(&app, chains[0]));
        app.world_mut().get_mut::<IkChain>(chains[k]).expect("chain").weight = 0.5;
        app.update();
        assert!(
            !status(&app, chains[0]).repeated && !status(&app, chains[1]).repeated,
            "chain {k}: solved with the new weight"
        );
    }
}

/// Chains solved together take their set's first chain's settings, and each one's status names
/// that chain (the lowest `order`, then the first spawned: `Entity`'s own order is the reverse);
/// a chain solved alone names none.
#[test]
fn a_full_body_status_names_the_chain_whose_settings_it_took() {
    let mut app = test_app();
    let (hips, left, right) = body(app.world_mut());
    let left_target = target(&mut app, Transform::from_xyz(-0.45, 1.35, 0.3), IkTarget::default());
    let right_target = target(&mut app, Transform::from_xyz(0.45, 1.35, 0.3), IkTarget::default());
    let a = app.world_mut().spawn(IkChain::new(hips, left, left_target)).id();
    let b = app.world_mut().spawn(IkChain::new(hips, right, right_target).with_max_iterations(1)).id();
    // Alone on a skeleton of its own.
    let (lone_hips, _, lone_right) = body(app.world_mut());
    app.world_mut().entity_mut(lone_hips).insert(Transform::from_xyz(3.0, 1.0, 0.0));
    let lone_target = target(&mut app, Transform::from_xyz(3.45, 1.35, 0.3), IkTarget::default());
    let lone = app.world_mut().spawn(IkChain::new(lone_hips, lone_right, lone_target)).id();
    app.update();
    for chain in [a, b] {
        let s = status(&app, chain);
        assert!(s.full_body && s.reached, "{s:?}");
        assert_eq!(s.settings_from, Some(a), "the first spawned chain gives the settings");
    }
    assert!(status(&app, b).iterations > 1, "b's own max_iterations (1) does not apply");
    let s = status(&app, lone);
    assert!(!s.full_body && s.settings_from.is_none(), "{s:?}");
    // A lower order makes the other chain the first: its settings (one iteration) now apply.
    app.world_mut().get_mut::<IkChain>(b).expect("chain").order = -1;
    app.world_mut().get_mut::<Transform>(left_target).expect("target").translation.z += 0.1;
    app.update();
    for chain in [a, b] {
        let s = status(&app, chain);
        assert_eq!(s.settings_from, Some(b), "{s:?}");
        assert_eq!(s.iterations, 1, "b's max_iterations rule the set");
    }
    // At weight 0 a chain is only measured: no chain's settings drive it.
    app.world_mut().get_mut::<IkChain>(a).expect("chain").weight = 0.0;
    app.update();
    assert_eq!(status(&app, a).settings_from, None, "{:?}", status(&app, a));
}
