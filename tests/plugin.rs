//! Headless App tests of `IkPlugin`: reaching, same-frame results, pinned chains, bad input,
//! change detection and scheduling.

mod common;

use bevy::ecs::schedule::{LogLevel, ScheduleBuildSettings};
use bevy::prelude::*;
use bevy_jacobian_ik::prelude::*;
use common::*;

#[test]
fn reaches_random_hierarchies() {
    let mut app = test_app();
    let mut rng = Rng(7);
    let mut cases = Vec::new();
    for k in 0..200 {
        let n = 3 + (rng.unit() * 28.0) as usize % 28;
        // A grid 50 m apart, within 1 km of the origin: f32 world positions there are finer
        // than a tenth of epsilon (10 km away they would be a millimetre apart, as coarse as
        // the GlobalTransform the check below reads).
        let origin = Vec3::new((k % 20) as f32 * 50.0, 0.0, (k / 20) as f32 * 50.0);
        let (_, bones, target, reach) = spawn_random_chain(app.world_mut(), &mut rng, n, origin);
        let epsilon = 1e-3 * reach;
        let t = app.world_mut().spawn((Transform::from_translation(target), IkTarget::default())).id();
        let chain = app
            .world_mut()
            .spawn(IkChain::new(bones[0], *bones.last().expect("n >= 3"), t).with_epsilon(epsilon))
            .id();
        cases.push((chain, *bones.last().expect("n >= 3"), target, epsilon));
    }
    app.update();
    let mut reached = 0;
    for &(chain, end, target, epsilon) in &cases {
        let status = app.world().get::<IkStatus>(chain).expect("IkStatus is required by IkChain");
        assert!(status.problem.is_none(), "unexpected problem {:?}", status.problem);
        let end_pos =
            app.world().get::<GlobalTransform>(end).expect("bones have a GlobalTransform").translation();
        if status.reached {
            reached += 1;
            assert!(
                end_pos.distance(target) <= epsilon * 1.01,
                "reported reached but GlobalTransform is {} from the target (epsilon {epsilon})",
                end_pos.distance(target)
            );
        }
    }
    println!("reached {reached}/{}", cases.len());
    assert!(reached * 100 >= cases.len() * 99, "only {reached}/{} reached", cases.len());
    assert!(bones_within_limits(app.world_mut()), "limits exceeded");
    assert!(all_transforms_finite(app.world_mut()), "non-finite transform");
}

/// A target beyond reach: the status says why the solve stopped (the end as near as any pose can
/// bring it), on a chain of ball joints and on random limited ones; a reachable target says
/// `Reached`.
#[test]
fn the_status_says_why_the_solve_stopped() {
    let mut app = test_app();
    // Two separate lines of four ball joints 0.3 m apart (reach 0.9 m).
    let mut line = |origin: Vec3| {
        let mut parent = app.world_mut().spawn(Transform::from_translation(origin)).id();
        let mut bones = Vec::new();
        for i in 0..4 {
            let at = if i == 0 { Vec3::ZERO } else { Vec3::Y * 0.3 };
            let bone = app
                .world_mut()
                .spawn((Transform::from_translation(at), Bone::new(Dof::XYZ), ChildOf(parent)))
                .id();
            bones.push(bone);
            parent = bone;
        }
        bones
    };
    let (far_line, near_line) = (line(Vec3::ZERO), line(Vec3::new(-5.0, 0.0, 0.0)));
    // The far target 3 m out, off the chain's line.
    let far = spawn_target(&mut app, Vec3::new(2.0, 1.5, 1.6));
    let chain = app.world_mut().spawn(IkChain::new(far_line[0], far_line[3], far)).id();
    let near = spawn_target(&mut app, Vec3::new(-4.7, 0.5, 0.2));
    let reached = app.world_mut().spawn(IkChain::new(near_line[0], near_line[3], near)).id();
    let mut rng = Rng(11);
    let mut limited = Vec::new();
    for k in 0..20 {
        let origin = Vec3::new(10.0 + 5.0 * k as f32, 0.0, 0.0);
        let (_, bones, _, reach) = spawn_random_chain(app.world_mut(), &mut rng, 6, origin);
        let t = spawn_target(&mut app, origin + Vec3::new(0.6, 0.8, 0.0) * (3.0 * reach));
        limited.push(app.world_mut().spawn(IkChain::new(bones[0], bones[5], t)).id());
    }
    app.update();
    let status = |chain: Entity| app.world().get::<IkStatus>(chain).expect("status").clone();
    let far_status = status(chain);
    assert_eq!(far_status.stop, Some(IkStopReason::OutOfReach), "{far_status:?}");
    assert!(!far_status.reached && far_status.problem.is_none(), "{far_status:?}");
    assert_eq!(status(reached).stop, Some(IkStopReason::Reached), "{:?}", status(reached));
    for chain in limited {
        let s = status(chain);
        // Limits may hold the end short of the floor: then it stalls; never "reached".
        assert!(
            matches!(
                s.stop,
                Some(IkStopReason::OutOfReach | IkStopReason::Stalled | IkStopReason::MaxIterations)
            ),
            "{s:?}"
        );
        assert!(!s.reached, "{s:?}");
    }
}

/// Moves a target and the character root in `Update`.
#[derive(Resource)]
struct Moving {
    root: Entity,
    target: Entity,
    frame: u32,
}

#[test]
fn same_frame_as_the_movement() {
    let mut app = test_app();
    let root = app.world_mut().spawn(Transform::default()).id();
    let shoulder =
        app.world_mut().spawn((Transform::from_xyz(0.0, 1.5, 0.0), Bone::new(Dof::XYZ), ChildOf(root))).id();
    let elbow = app
        .world_mut()
        .spawn((Transform::from_xyz(0.3, 0.0, 0.0), Bone::new(Dof::Z), ChildOf(shoulder)))
        .id();
    let hand = app.world_mut().spawn((Transform::from_xyz(0.3, 0.0, 0.0), ChildOf(elbow))).id();
    let target = spawn_target(&mut app, Vec3::new(0.3, 1.7, 0.2));
    app.world_mut().spawn(IkChain::new(shoulder, hand, target).with_epsilon(1e-4));
    app.insert_resource(Moving { root, target, frame: 0 });
    app.add_systems(Update, |mut moving: ResMut<Moving>, mut transforms: Query<&mut Transform>| {
        moving.frame += 1;
        let t = moving.frame as f32 * 0.1;
        if let Ok(mut root) = transforms.get_mut(moving.root) {
            root.translation = Vec3::new(t.sin(), 0.0, t * 0.5);
        }
        if let Ok(mut target) = transforms.get_mut(moving.target) {
            target.translation = Vec3::new(t.sin() + 0.3 * t.cos(), 1.6 + 0.1 * t.sin(), t * 0.5 + 0.2);
        }
    });
    for frame in 0..30 {
        app.update();
        let goal = app.world().get::<Transform>(target).expect("target").translation;
        let end = app.world().get::<GlobalTransform>(hand).expect("hand").translation();
        assert!(
            end.distance(goal) <= 1e-4 * 1.01,
            "frame {frame}: hand {} from this frame's target",
            end.distance(goal)
        );
    }
}

#[test]
fn pinned_start_keeps_its_world_pose() {
    let mut app = test_app();
    let (_, left, right) = body(app.world_mut());
    app.update();
    let before = *app.world().get::<GlobalTransform>(left).expect("left hand");
    let target = spawn_target(&mut app, Vec3::new(0.25, 1.1, 0.35));
    let chain = app.world_mut().spawn(IkChain::new(left, right, target).with_epsilon(1e-4)).id();
    for _ in 0..3 {
        app.update();
        let status = app.world().get::<IkStatus>(chain).expect("status").clone();
        assert!(status.reached, "pinned chain reaches: {status:?}");
        let after = app.world().get::<GlobalTransform>(left).expect("left hand");
        assert!(after.translation().distance(before.translation()) < 1e-4, "left hand moved");
        let axes_moved = (0..3)
            .map(|c| (after.affine().matrix3.col(c) - before.affine().matrix3.col(c)).length())
            .fold(0.0, f32::max);
        assert!(axes_moved < 1e-4, "left hand turned: axes moved by {axes_moved}");
        let end = app.world().get::<GlobalTransform>(right).expect("right hand").translation();
        assert!(end.distance(Vec3::new(0.25, 1.1, 0.35)) <= 1.01e-4, "right hand at the target");
    }
}

/// A pinned chain whose target stands still: once reached, its skeleton is left as it is, and
/// the root keeps its scale bit for bit (before, the root was re-placed every frame from the
/// start's pose with rounding, written every frame, and its scale crept).
#[test]
fn a_still_pinned_chain_stops_writing_its_root() {
    let mut app = test_app();
    let (hips, left, right) = body(app.world_mut());
    track_changed_bones(&mut app);
    let target = spawn_target(&mut app, Vec3::new(0.25, 1.1, 0.35));
    let chain = app.world_mut().spawn(IkChain::new(left, right, target).with_epsilon(1e-4)).id();
    let mut written = Vec::new();
    for _ in 0..8 {
        app.update();
        assert!(app.world().get::<IkStatus>(chain).expect("status").reached);
        written.push(changed_bones(&app));
    }
    println!("pinned chain, still target: bones and root written per frame {written:?}");
    assert!(written[0] > 0 && written[2..].iter().all(|&n| n == 0), "{written:?}");
    assert_eq!(app.world().get::<Transform>(hips).expect("hips").scale, Vec3::ONE, "the root's scale");
}

/// A pinned chain with a bone scaled unevenly (1.2, 1, 0.8) above its start, on each bone from
/// the elbow up to the hips (the root): the chain solver could only keep the start's whole world
/// matrix by shearing the root, so such a chain goes to the full-body solver, which moves the
/// root rigidly. The pinned hand stays where it was, and the root's scale is what it was (before:
/// the hand moved by 3-10 cm and the hips took a scale of up to (0.93, 1.04, 1.08)).
#[test]
fn a_pinned_chain_across_an_uneven_scale_moves_the_root_rigidly() {
    for up in 1..=5 {
        let mut app = test_app();
        let (hips, left, right) = body(app.world_mut());
        // 1: the elbow, 2 the shoulder, 3 the chest (the common ancestor), 4 the spine, 5 the hips.
        let scaled = (0..up).fold(left, |e, _| app.world().get::<ChildOf>(e).expect("a parent").parent());
        app.world_mut().get_mut::<Transform>(scaled).expect("bone").scale = Vec3::new(1.2, 1.0, 0.8);
        app.update();
        let before = app.world().get::<GlobalTransform>(left).expect("left hand").translation();
        let hips_scale = app.world().get::<Transform>(hips).expect("hips").scale;
        let goal = Vec3::new(0.25, 1.1, 0.35);
        let target = spawn_target(&mut app, goal);
        let chain = app.world_mut().spawn(IkChain::new(left, right, target).with_epsilon(1e-4)).id();
        for _ in 0..3 {
            app.update();
        }
        let status = app.world().get::<IkStatus>(chain).expect("status").clone();
        let moved =
            app.world().get::<GlobalTransform>(left).expect("left hand").translation().distance(before);
        let end = app.world().get::<GlobalTransform>(right).expect("right hand").translation();
        println!(
            "uneven scale {up} bones above the pinned hand: it moved {moved:.2e} m, the end is {:.2e} m off",
            end.distance(goal)
        );
        assert!(status.reached && status.full_body, "{status:?}");
        assert!(moved < 1e-4, "the pinned hand moved by {moved} m");
        assert!(end.distance(goal) < 2e-4, "the end at the target");
        assert_eq!(app.world().get::<Transform>(hips).expect("hips").scale, hips_scale, "the root's scale");
    }
}

/// A hand held by a pinned chain (the chain solver) and one held by an `IkPin` (the full-body
/// solver) while the other hand follows a moving target for 5,000 frames: neither walks away,
/// and the root keeps its scale bit for bit. A pin holds the pose its bone has when IK runs,
/// which is where IK left it; re-taken from there every frame, the rounding of the chain
/// solver's re-placement and the primary tolerance of the full-body solve added up (measured
/// before, over 20,000 frames: the chain's hand 0.24 mm with the root scaled by up to 1.00089,
/// the pinned hand 13.8 mm and 0.66°). Moved by something else, the hold follows.
/// The left hand of `body` held while the right one reaches `target`: by an `IkPin` (the chain
/// from the hips) or by a pinned chain from hand to hand. Returns the chain.
fn hold_left_hand(
    app: &mut App,
    (hips, left, right): (Entity, Entity, Entity),
    target: Entity,
    pin: bool,
) -> Entity {
    if pin {
        app.world_mut().spawn((IkPin, Transform::default(), ChildOf(left)));
        app.world_mut().spawn(IkChain::new(hips, right, target)).id()
    } else {
        app.world_mut().spawn(IkChain::new(left, right, target)).id()
    }
}

#[test]
fn pinned_hands_hold_their_pose_while_the_other_hand_moves() {
    for pin in [false, true] {
        let mut app = test_app();
        let (hips, left, right) = body(app.world_mut());
        let target = spawn_target(&mut app, Vec3::new(0.35, 1.2, 0.35));
        let chain = hold_left_hand(&mut app, (hips, left, right), target, pin);
        app.update();
        let held = |app: &App| *app.world().get::<GlobalTransform>(left).expect("left hand");
        let before = held(&app);
        for frame in 0..5000 {
            let t = frame as f32 / 60.0;
            app.world_mut().get_mut::<Transform>(target).expect("target").translation =
                Vec3::new(0.35 + 0.1 * t.cos(), 1.2 + 0.1 * t.sin(), 0.35);
            app.update();
            assert!(app.world().get::<IkStatus>(chain).expect("status").reached, "frame {frame}");
        }
        let after = held(&app);
        let moved = after.translation().distance(before.translation());
        let turned = before.rotation().angle_between(after.rotation());
        println!(
            "{}: the held hand moved {moved:.2e} m and turned {turned:.2e} rad in 5,000 frames",
            if pin { "IkPin" } else { "pinned chain" }
        );
        assert!(moved < 1e-5 && turned < 1e-4, "moved {moved} m, turned {turned} rad");
        assert_eq!(app.world().get::<Transform>(hips).expect("hips").scale, Vec3::ONE, "the root's scale");
        // The root moved by hand: the hand goes with it and is held there.
        app.world_mut().get_mut::<Transform>(hips).expect("hips").translation.x += 0.05;
        app.update();
        app.update();
        let shifted = held(&app).translation() - after.translation();
        assert!(shifted.distance(Vec3::X * 0.05) < 1e-4, "the hold follows the root: {shifted}");
    }
}

#[test]
fn a_hold_is_kept_when_its_skeleton_changes_slot() {
    // Two characters; one holds its left hand with an `IkPin` while its right hand follows a
    // moving target. Every other frame the other character's chain is despawned or spawned
    // again (and the held character's chain re-inserted after it), so the grouping is made
    // again and the held skeleton changes slot each time. Its hold goes with it: taken afresh at
    // each change, it walked.
    let mut app = test_app();
    let (hips, left, right) = body(app.world_mut());
    let (other_hips, _, other_right) = body(app.world_mut());
    app.world_mut().get_mut::<Transform>(other_hips).expect("hips").translation.x = 3.0;
    let target = spawn_target(&mut app, Vec3::new(0.35, 1.2, 0.35));
    let other_target = spawn_target(&mut app, Vec3::new(3.35, 1.2, 0.35));
    let other = || IkChain::new(other_hips, other_right, other_target);
    let mut other_chain = Some(app.world_mut().spawn(other()).id());
    let chain = hold_left_hand(&mut app, (hips, left, right), target, true);
    app.update();
    let held = |app: &App| app.world().get::<GlobalTransform>(left).expect("left hand").translation();
    let before = held(&app);
    for frame in 0..2000 {
        let t = frame as f32 / 60.0;
        app.world_mut().get_mut::<Transform>(target).expect("target").translation =
            Vec3::new(0.35 + 0.1 * t.cos(), 1.2 + 0.1 * t.sin(), 0.35);
        match other_chain.take() {
            Some(entity) => {
                app.world_mut().despawn(entity);
            }
            None => {
                other_chain = Some(app.world_mut().spawn(other()).id());
                let held_chain = app.world_mut().entity_mut(chain).take::<IkChain>().expect("chain");
                app.world_mut().entity_mut(chain).insert(held_chain);
            }
        }
        app.update();
        assert!(app.world().get::<IkStatus>(chain).expect("status").reached, "frame {frame}");
    }
    let moved = held(&app).distance(before);
    println!("the held hand moved {moved:.2e} m in 2,000 frames, its skeleton changing slot 2,000 times");
    assert!(moved < 1e-5, "the hand moved {moved} m");
}

#[test]
fn slow_outside_motion_carries_a_pinned_hold_with_it() {
    // A character on a platform 1 km from the origin, held by a pinned hand (an `IkPin`, and a
    // chain from hand to hand) while the other hand reaches a target on the platform. The
    // platform moves 0.2 mm a frame, then the game moves the character on it 0.2 mm a frame:
    // each under the 1 mm that the hold's pose tolerance allows there. The held hand goes with
    // them; a tolerance alone held it still in the world and the character slid along the
    // platform (by the whole 4 cm). Then the hips (a bone) are moved so: the hand goes too.
    for pin in [false, true] {
        let mut app = test_app();
        let platform = app.world_mut().spawn(Transform::from_xyz(1000.0, 0.0, 0.0)).id();
        let (hips, left, right) = body(app.world_mut());
        let root = app.world_mut().spawn((Transform::default(), IkRoot, ChildOf(platform))).id();
        app.world_mut().entity_mut(hips).insert(ChildOf(root));
        let target = app
            .world_mut()
            .spawn((Transform::from_xyz(0.35, 1.2, 0.35), IkTarget::default(), ChildOf(platform)))
            .id();
        let chain = hold_left_hand(&mut app, (hips, left, right), target, pin);
        app.update();
        app.update();
        // Where an entity is on the platform.
        let on_platform = |app: &App, e: Entity| {
            let platform = app.world().get::<GlobalTransform>(platform).expect("platform").affine();
            let at = app.world().get::<GlobalTransform>(e).expect("global").translation();
            platform.inverse().transform_point3(at)
        };
        let kind = if pin { "IkPin" } else { "pinned chain" };
        let before = on_platform(&app, left);
        for frame in 0..200 {
            app.world_mut().get_mut::<Transform>(platform).expect("platform").translation.x += 2e-4;
            app.update();
            assert!(app.world().get::<IkStatus>(chain).expect("status").reached, "{kind}: frame {frame}");
        }
        let slid = on_platform(&app, left).distance(before);
        // Each frame the hand is where the game's move took it, and held there.
        let hand = on_platform(&app, left);
        for frame in 0..200 {
            app.world_mut().get_mut::<Transform>(root).expect("root").translation.z += 2e-4;
            app.update();
            assert!(app.world().get::<IkStatus>(chain).expect("status").reached, "{kind}: frame {frame}");
        }
        let carried = on_platform(&app, left) - hand;
        let off = carried.distance(Vec3::Z * 0.04);
        // The same with a bone's translation (the hips, below the root): no rotation changes.
        // The hips move along the root's x axis, which IK may have turned.
        let (hand, mut moved) = (on_platform(&app, left), Vec3::ZERO);
        for frame in 0..200 {
            moved += app.world().get::<Transform>(root).expect("root").rotation * Vec3::X * 2e-4;
            app.world_mut().get_mut::<Transform>(hips).expect("hips").translation.x += 2e-4;
            app.update();
            assert!(app.world().get::<IkStatus>(chain).expect("status").reached, "{kind}: frame {frame}");
        }
        let shifted = on_platform(&app, left) - hand;
        let hips_off = shifted.distance(moved);
        println!(
            "{kind}: with the platform moved 4 cm the held hand slid {slid:.2e} m on it; with the \
             character moved 4 cm on it the hand went {carried} ({off:.2e} m off); with the hips \
             moved 4 cm, {shifted} ({hips_off:.2e} m off)"
        );
        assert!(slid < 2e-3, "{kind}: the hand slid {slid} m on the platform");
        assert!(off < 2e-3, "{kind}: the hand went {carried} with the character moved 4 cm along z");
        assert!(hips_off < 5e-3, "{kind}: the hand went {shifted} with the hips moved {moved}");
    }
}

#[test]
fn characters_under_a_level_are_skeletons_of_their_own_with_ik_root() {
    // Two characters under a moved and turned level entity, each root marked `IkRoot`: a pinned
    // chain on one moves that character (never the level), the other reaches in world space, and
    // they are two skeletons.
    let mut app = test_app();
    let level_at = Transform::from_xyz(3.0, 0.5, -2.0).with_rotation(Quat::from_rotation_y(0.7));
    let level = app.world_mut().spawn(level_at).id();
    let mut parts = Vec::new();
    for x in [-1.0f32, 1.0] {
        let (hips, left, right) = body(app.world_mut());
        let root = app.world_mut().spawn((Transform::from_xyz(x, 0.0, 0.0), IkRoot, ChildOf(level))).id();
        app.world_mut().entity_mut(hips).insert(ChildOf(root));
        parts.push((root, hips, left, right));
    }
    app.update();
    let world_of = |app: &App, e: Entity| *app.world().get::<GlobalTransform>(e).expect("global");
    let (_, _, left_a, right_a) = parts[0];
    let (root_b, hips_b, _, right_b) = parts[1];
    let pinned_before = world_of(&app, left_a);
    // A target near each character, in world space.
    let near = |app: &App, e: Entity, d: Vec3| world_of(app, e).translation() + d;
    let goal_a = near(&app, left_a, Vec3::new(0.3, -0.2, 0.3));
    let goal_b = near(&app, right_b, Vec3::new(-0.15, 0.15, 0.25));
    let target_a = app.world_mut().spawn((Transform::from_translation(goal_a), IkTarget::default())).id();
    let target_b = app.world_mut().spawn((Transform::from_translation(goal_b), IkTarget::default())).id();
    let pinned = app.world_mut().spawn(IkChain::new(left_a, right_a, target_a).with_epsilon(1e-4)).id();
    let plain = app.world_mut().spawn(IkChain::new(hips_b, right_b, target_b).with_epsilon(1e-4)).id();
    for _ in 0..3 {
        app.update();
    }
    for (chain, end, goal) in [(pinned, right_a, goal_a), (plain, right_b, goal_b)] {
        let status = app.world().get::<IkStatus>(chain).expect("status");
        assert!(status.reached && status.problem.is_none(), "{status:?}");
        let at = world_of(&app, end).translation();
        assert!(at.distance(goal) <= 1.01e-4, "the end in world space: {at} vs {goal}");
    }
    assert_eq!(*app.world().get::<Transform>(level).expect("level"), level_at, "the level never moves");
    let pinned_after = world_of(&app, left_a);
    assert!(pinned_after.translation().distance(pinned_before.translation()) < 1e-4, "the pinned hand stays");
    assert_eq!(
        *app.world().get::<Transform>(root_b).expect("root"),
        Transform::from_xyz(1.0, 0.0, 0.0),
        "a plain chain does not move its character's root"
    );
    let _ = hips_b;
}

#[test]
fn root_motion_under_a_level_moves_the_character_not_the_level() {
    // `IkRootMotion` (which implies `IkRoot`) on a character under a turned level: the hips may
    // move to bring a far target in reach; the root's new local Transform keeps it under the
    // level.
    let mut app = test_app();
    let level_at = Transform::from_xyz(-2.0, 0.3, 1.0).with_rotation(Quat::from_rotation_y(-1.1));
    let level = app.world_mut().spawn(level_at).id();
    let (hips, _, right) = body(app.world_mut());
    let home = Transform::from_xyz(0.5, 0.0, 0.0);
    let root = app.world_mut().spawn((home, IkRootMotion::default(), ChildOf(level))).id();
    app.world_mut().entity_mut(hips).insert(ChildOf(root));
    app.update();
    let hand = app.world().get::<GlobalTransform>(right).expect("hand").translation();
    // Beyond the arm's and spine's reach from where the character stands: the root must move.
    let goal = hand + level_at.rotation * Vec3::new(0.9, 0.0, 0.0);
    let target = app.world_mut().spawn((Transform::from_translation(goal), IkTarget::default())).id();
    let chain = app.world_mut().spawn(IkChain::new(hips, right, target).with_epsilon(1e-4)).id();
    for _ in 0..5 {
        app.update();
    }
    let status = app.world().get::<IkStatus>(chain).expect("status");
    assert!(status.reached && status.problem.is_none(), "{status:?}");
    let at = app.world().get::<GlobalTransform>(right).expect("hand").translation();
    assert!(at.distance(goal) <= 1.01e-4, "the hand at the target: {at} vs {goal}");
    assert_eq!(*app.world().get::<Transform>(level).expect("level"), level_at, "the level never moves");
    let moved = app.world().get::<Transform>(root).expect("root").translation;
    assert!(moved.distance(home.translation) > 0.1, "the character's root moved: {moved}");
    assert_eq!(app.world().get::<ChildOf>(root).map(ChildOf::parent), Some(level), "still under the level");
}

#[test]
fn a_chain_at_its_target_does_not_touch_transforms() {
    let mut app = test_app();
    let (hips, _, right) = body(app.world_mut());
    let target = spawn_target(&mut app, Vec3::new(0.5, 1.5, 0.3));
    let chain = app.world_mut().spawn(IkChain::new(hips, right, target)).id();
    app.update();
    app.update();
    let status = app.world().get::<IkStatus>(chain).expect("status");
    assert!(
        status.reached && status.problem.is_none() && status.iterations == 0,
        "at its target: {status:?}"
    );
    // Clear change ticks by running a frame with a system that records them.
    track_changed_bones(&mut app);
    app.update();
    app.update();
    assert_eq!(changed_bones(&app), 0, "a reached chain must not mark bones changed");
}

#[test]
fn a_reached_chain_with_a_rest_pull_settles_and_stops_touching_transforms() {
    // The rest-pose pull moves a reached arm within epsilon until it settles: from then on a
    // frame solves in 0 iterations and writes nothing (measured: 9 iterations in the first
    // frame, then 0; 50 before the pull's gain doubled within epsilon; before the trust region let the pull work within epsilon, 33, 21, 16, ...
    // and 5 every frame from the ninth on, each undoing the pull's step four times).
    let mut app = test_app();
    let (hips, _, right) = body(app.world_mut());
    let target = spawn_target(&mut app, Vec3::new(0.5, 1.5, 0.3));
    let chain = app.world_mut().spawn(IkChain::new(hips, right, target).with_rest_weight(0.05)).id();
    let mut iterations = Vec::new();
    for _ in 0..30 {
        app.update();
        let status = app.world().get::<IkStatus>(chain).expect("status");
        assert!(status.reached, "reached every frame: {status:?}");
        iterations.push(status.iterations);
    }
    println!("plugin: reached arm with a rest pull, iterations per frame {iterations:?}");
    assert!(iterations[10..].iter().all(|&n| n == 0), "settled: iterations per frame {iterations:?}");
    track_changed_bones(&mut app);
    app.update();
    app.update();
    assert_eq!(changed_bones(&app), 0, "a settled chain must not mark bones changed");
}

#[test]
fn no_schedule_ambiguities() {
    let mut app = test_app();
    app.edit_schedule(PostUpdate, |schedule| {
        schedule.set_build_settings(ScheduleBuildSettings {
            ambiguity_detection: LogLevel::Error,
            ..Default::default()
        });
    });
    let (hips, _, right) = body(app.world_mut());
    let target = spawn_target(&mut app, Vec3::new(0.5, 1.5, 0.3));
    app.world_mut().spawn(IkChain::new(hips, right, target));
    // Building the schedule with ambiguity detection set to error panics on any ambiguity.
    app.update();
}

/// A good chain that must keep solving while another chain has a problem.
fn good_chain(app: &mut App) -> (Entity, Entity) {
    let (hips, _, right) = body(app.world_mut());
    let target = spawn_target(app, Vec3::new(0.4, 1.4, 0.3));
    (app.world_mut().spawn(IkChain::new(hips, right, target)).id(), target)
}

/// Runs a few frames and checks: the bad chain reports `expected`, exactly one problem message
/// was sent for it, every Transform stays finite, and the good chain keeps solving.
fn expect_problem(
    mut app: App,
    bad: Entity,
    good: Entity,
    good_target: Entity,
    made_bad: &[Entity],
    expected: impl Fn(&IkProblem) -> bool,
) {
    let mut reports = 0;
    // The bad chain keeps its last pose: the bones above its end (the ones the good chain does
    // not move) never change.
    let line = |app: &App, chain: Entity| -> Vec<Entity> {
        let Some(c) = app.world().get::<IkChain>(chain) else { return Vec::new() };
        let mut line = vec![c.end];
        let mut e = c.end;
        while let Some(parent) = app.world().get::<ChildOf>(e).map(ChildOf::parent) {
            line.push(parent);
            e = parent;
        }
        line
    };
    let good_line = line(&app, good);
    let kept: Vec<(Entity, Transform)> = line(&app, bad)
        .into_iter()
        .filter(|e| !good_line.contains(e) && !made_bad.contains(e))
        .filter_map(|e| app.world().get::<Transform>(e).map(|t| (e, *t)))
        .collect();
    for frame in 0..4 {
        // Move the good target so the good chain must solve every frame.
        app.world_mut().get_mut::<Transform>(good_target).expect("target").translation.x =
            0.3 + 0.05 * frame as f32;
        app.update();
        for (e, t) in &kept {
            assert_eq!(app.world().get::<Transform>(*e), Some(t), "frame {frame}: the bad chain moved {e}");
        }
        reports += take_reports(&mut app, bad);
        let status = app.world().get::<IkStatus>(bad).expect("status");
        let problem = status.problem.expect("the bad chain reports a problem");
        assert!(expected(&problem), "unexpected problem {problem:?}");
        assert_eq!(status.stop, None, "nothing was solved");
        assert!(!problem.to_string().is_empty(), "problems explain themselves");
        let good_status = app.world().get::<IkStatus>(good).expect("status");
        assert!(
            good_status.reached && good_status.problem.is_none(),
            "the good chain must keep solving: {good_status:?}"
        );
        assert!(
            all_transforms_finite_except(app.world_mut(), made_bad),
            "a non-finite value reached a Transform"
        );
    }
    assert_eq!(reports, 1, "one report when the chain enters the problem state, not one per frame");
}

/// The parent of `entity`.
fn parent(app: &App, entity: Entity) -> Entity {
    app.world().get::<ChildOf>(entity).expect("a child").parent()
}

/// Both hands of [`body`] from the hips (sharing the hips: one full-body set): the right chain to
/// a target it reaches, the left one made by `left` from its plain chain, spawned before the
/// right one with `left_first`. Returns (right chain, its target, left chain).
fn hands_from_hips(
    app: &mut App,
    (hips, left, right): (Entity, Entity, Entity),
    left_first: bool,
    left_chain: impl FnOnce(IkChain) -> IkChain,
) -> (Entity, Entity, Entity) {
    let good_target = spawn_target(app, Vec3::new(0.4, 1.4, 0.3));
    let bad_target = spawn_target(app, Vec3::new(-0.4, 1.4, 0.3));
    let (bad_chain, good_chain) =
        (left_chain(IkChain::new(hips, left, bad_target)), IkChain::new(hips, right, good_target));
    let mut spawn = |chain: IkChain| app.world_mut().spawn(chain).id();
    let (good, bad) = if left_first {
        let bad = spawn(bad_chain);
        (spawn(good_chain), bad)
    } else {
        let good = spawn(good_chain);
        (good, spawn(bad_chain))
    };
    (good, good_target, bad)
}

#[test]
fn a_bad_bone_on_one_chain_of_a_full_body_set_leaves_the_others_solving() {
    // Both hands from the hips share the spine: one full-body problem. `min > max` on the left
    // elbow is the left chain's problem alone: the set is solved again without it, and the
    // right chain keeps solving (it used to report the left elbow too, and stop).
    let mut app = test_app();
    let bones = body(app.world_mut());
    let elbow = parent(&app, bones.1);
    app.world_mut()
        .entity_mut(elbow)
        .insert(Bone::new(Dof::Y).with_limits(Vec3::splat(1.0), Vec3::splat(-1.0)));
    let (good, good_target, bad) = hands_from_hips(&mut app, bones, false, |c| c);
    expect_problem(app, bad, good, good_target, &[elbow], |p| *p == IkProblem::InvalidLimits { bone: elbow });
    // A zero scale on the left elbow (checked by the full-body solve on the joints it reads):
    // the left chain's too, and the set without it no longer reads the elbow.
    let mut app = test_app();
    let bones = body(app.world_mut());
    let elbow = parent(&app, bones.1);
    app.world_mut().get_mut::<Transform>(elbow).expect("elbow").scale = Vec3::ZERO;
    let (good, good_target, bad) = hands_from_hips(&mut app, bones, false, |c| c);
    expect_problem(app, bad, good, good_target, &[elbow, bones.1], |p| {
        *p == IkProblem::NonFiniteTransform { entity: elbow }
    });
}

#[test]
fn a_zero_length_bone_on_one_chain_of_a_full_body_set_is_its_problem() {
    // The left chain ends on a tip that sits on the left hand (a zero-length bone): as a chain
    // solved alone, that is `ZeroLengthBone` for the hand; in a full-body set too (it used to
    // go unreported there, the hand's columns zero), and the right chain keeps solving.
    let mut app = test_app();
    let bones = body(app.world_mut());
    let tip = app.world_mut().spawn((Transform::default(), ChildOf(bones.1))).id();
    let (good, good_target, bad) = hands_from_hips(&mut app, bones, false, |mut c| {
        c.end = tip;
        c
    });
    let hand = bones.1;
    expect_problem(app, bad, good, good_target, &[], |p| *p == IkProblem::ZeroLengthBone { bone: hand });

    // A short tip (half a millimetre) is not a zero-length bone, also ten kilometres from the
    // origin, where world positions are a millimetre apart (lengths come from the bones'
    // translations, not from differences of world positions).
    let mut app = test_app();
    let far = Vec3::new(1e4, 0.0, 0.0);
    let level = app.world_mut().spawn(Transform::from_translation(far)).id();
    let (hips, left, right) = body(app.world_mut());
    app.world_mut().entity_mut(hips).insert(ChildOf(level));
    let tip = app.world_mut().spawn((Transform::from_xyz(-5e-4, 0.0, 0.0), ChildOf(left))).id();
    let left_target = spawn_target(&mut app, far + Vec3::new(-0.4, 1.4, 0.3));
    let right_target = spawn_target(&mut app, far + Vec3::new(0.4, 1.4, 0.3));
    let tip_chain = app.world_mut().spawn(IkChain::new(hips, tip, left_target).with_epsilon(0.01)).id();
    let other = app.world_mut().spawn(IkChain::new(hips, right, right_target).with_epsilon(0.01)).id();
    for _ in 0..3 {
        app.update();
    }
    for chain in [tip_chain, other] {
        let status = app.world().get::<IkStatus>(chain).expect("status");
        assert!(status.problem.is_none() && status.full_body && status.reached, "{status:?}");
    }
}

#[test]
fn a_pin_over_a_bad_bone_is_left_out() {
    // A pin on the left hand makes the left arm movable; `min > max` on the left elbow, which no
    // chain uses, used to fail every chain of the skeleton (no chain's own problem). The pin is
    // left out (with one warning) and the chain solves.
    let mut app = test_app();
    let (_, left, right) = body(app.world_mut());
    let chest = parent(&app, parent(&app, parent(&app, right)));
    let elbow = parent(&app, left);
    app.world_mut()
        .entity_mut(elbow)
        .insert(Bone::new(Dof::Y).with_limits(Vec3::splat(1.0), Vec3::splat(-1.0)));
    app.world_mut().spawn((IkPin, Transform::default(), ChildOf(left)));
    let target = spawn_target(&mut app, Vec3::new(0.5, 1.5, 0.3));
    let chain = app.world_mut().spawn(IkChain::new(chest, right, target)).id();
    for frame in 0..3 {
        app.update();
        let status = app.world().get::<IkStatus>(chain).expect("status");
        assert!(status.problem.is_none() && status.reached, "frame {frame}: {status:?}");
    }
    assert!(all_transforms_finite(app.world_mut()));
}

#[test]
fn a_target_on_the_body_of_a_set_with_a_pinned_chain_is_a_problem() {
    // A pinned chain (left hand to right hand) and a chain from the spine to the chest, solved
    // together (the spine chain turns the chest above the pinned chain's start): the set's root
    // floats, so a target on the hips, which the spine chain alone would leave in place, moves
    // with the solve chasing it.
    let mut app = test_app();
    let (hips, left, right) = body(app.world_mut());
    let chest = parent(&app, parent(&app, parent(&app, right)));
    let spine = parent(&app, chest);
    let good_target = spawn_target(&mut app, Vec3::new(0.4, 1.4, 0.3));
    let good = app.world_mut().spawn(IkChain::new(left, right, good_target)).id();
    let on_hips =
        app.world_mut().spawn((Transform::from_xyz(0.1, 0.6, 0.2), IkTarget::default(), ChildOf(hips))).id();
    let bad = app.world_mut().spawn(IkChain::new(spine, chest, on_hips)).id();
    expect_problem(app, bad, good, good_target, &[], |p| *p == IkProblem::TargetMovesWithChain);
}

#[test]
fn a_chain_that_moves_the_start_of_another_is_solved_with_it() {
    // The left arm's chain (shoulder to hand) and a chain from the hips to the right hand,
    // which turns the hips, the spine and the chest above the left shoulder: solved one after
    // the other, the hips chain solved second carried the left hand off its target while its
    // status said it had reached. Solved together (in either order), both hands are on their
    // targets.
    for hips_chain_first in [false, true] {
        let mut app = test_app();
        let (hips, left, right) = body(app.world_mut());
        let shoulder = parent(&app, parent(&app, left));
        let (left_at, right_at) = (Vec3::new(-0.6, 1.45, 0.25), Vec3::new(0.55, 1.2, 0.45));
        let left_target =
            app.world_mut().spawn((Transform::from_translation(left_at), IkTarget::default())).id();
        let right_target =
            app.world_mut().spawn((Transform::from_translation(right_at), IkTarget::default())).id();
        let arm = IkChain::new(shoulder, left, left_target).with_epsilon(1e-4);
        let from_hips = IkChain::new(hips, right, right_target).with_epsilon(1e-4);
        let (left_chain, right_chain) = if hips_chain_first {
            let right_chain = app.world_mut().spawn(from_hips).id();
            (app.world_mut().spawn(arm).id(), right_chain)
        } else {
            let left_chain = app.world_mut().spawn(arm).id();
            (left_chain, app.world_mut().spawn(from_hips).id())
        };
        for frame in 0..3 {
            app.update();
            for (chain, hand, at) in [(left_chain, left, left_at), (right_chain, right, right_at)] {
                let status = app.world().get::<IkStatus>(chain).expect("status").clone();
                assert!(status.problem.is_none() && status.reached, "frame {frame}: {status:?}");
                assert!(status.full_body, "solved together");
                let reached = app.world().get::<GlobalTransform>(hand).expect("hand").translation();
                assert!(
                    reached.distance(at) <= 1.01e-4,
                    "hips chain first: {hips_chain_first}, frame {frame}: hand {} from its target",
                    reached.distance(at)
                );
            }
        }
    }
}

#[test]
fn a_target_held_by_a_hand_that_an_earlier_chain_moves_is_followed() {
    // The right arm's chain moves the right hand, which holds a rifle; the left hand reaches
    // for the rifle's grip, a target hanging from it. Chains solve in order and the targets are
    // read before the first: the left chain used to reach for where the grip was before the
    // right arm moved (in the first frame out of the left arm's reach: 0.098 m short), now for
    // where it is. From the chest too, whose chain turns the chest above the left shoulder: the
    // two are then still solved one after the other (together, the grip would stay where it
    // was read).
    for from_chest in [false, true] {
        let mut app = test_app();
        let (_, left, right) = body(app.world_mut());
        let (left_shoulder, mut right_shoulder) =
            (parent(&app, parent(&app, left)), parent(&app, parent(&app, right)));
        if from_chest {
            right_shoulder = parent(&app, right_shoulder);
        }
        let rifle = app.world_mut().spawn((Transform::from_xyz(-0.1, 0.0, 0.15), ChildOf(right))).id();
        let grip = app
            .world_mut()
            .spawn((Transform::from_xyz(-0.25, 0.0, 0.1), IkTarget::default(), ChildOf(rifle)))
            .id();
        let aim = spawn_target(&mut app, Vec3::new(0.45, 1.45, 0.35));
        let right_chain =
            app.world_mut().spawn(IkChain::new(right_shoulder, right, aim).with_epsilon(1e-4)).id();
        let left_chain = app
            .world_mut()
            .spawn(IkChain::new(left_shoulder, left, grip).with_epsilon(1e-4).with_order(1))
            .id();
        for (frame, at) in [Vec3::new(0.45, 1.45, 0.35), Vec3::new(0.4, 1.35, 0.45), Vec3::new(0.5, 1.5, 0.3)]
            .into_iter()
            .enumerate()
        {
            app.world_mut().get_mut::<Transform>(aim).expect("aim").translation = at;
            app.update();
            for chain in [right_chain, left_chain] {
                let status = app.world().get::<IkStatus>(chain).expect("status").clone();
                assert!(
                    status.problem.is_none() && status.reached && !status.full_body,
                    "frame {frame}: {status:?}"
                );
            }
            let hand = app.world().get::<GlobalTransform>(left).expect("hand").translation();
            let grip_at = app.world().get::<GlobalTransform>(grip).expect("grip").translation();
            assert!(
                hand.distance(grip_at) <= 1.01e-4,
                "frame {frame}: the left hand {} from the grip",
                hand.distance(grip_at)
            );
        }
    }
}

#[test]
fn bad_settings_are_reported_on_their_own_chain() {
    // A zero step on one of two chains solved together: reported on that chain whichever comes
    // first (the set used to be solved with the first chain's settings: all chains reported it,
    // or, the bad chain second, it was solved with the other's).
    for bad_first in [true, false] {
        let mut app = test_app();
        let bones = body(app.world_mut());
        let (good, good_target, bad) = hands_from_hips(&mut app, bones, bad_first, |c| c.with_step(0.0));
        expect_problem(app, bad, good, good_target, &[], |p| matches!(p, IkProblem::InvalidSettings(_)));
    }
}

#[test]
fn a_target_on_a_skeleton_whose_root_moves_is_a_problem() {
    // With `IkRootMotion` the solve may move the whole skeleton: a target hanging from the
    // hips would move with every step that chases it (the character slid away, unreported),
    // though the chest-to-hand chain does not move the hips itself.
    let mut app = test_app();
    let (good, good_target) = good_chain(&mut app);
    let (hips, _, right) = body(app.world_mut());
    let chest = parent(&app, parent(&app, parent(&app, right)));
    app.world_mut().entity_mut(hips).insert(IkRootMotion::default());
    let target =
        app.world_mut().spawn((Transform::from_xyz(0.9, 0.4, 0.3), IkTarget::default(), ChildOf(hips))).id();
    let bad = app.world_mut().spawn(IkChain::new(chest, right, target)).id();
    expect_problem(app, bad, good, good_target, &[], |p| *p == IkProblem::TargetMovesWithChain);
}

#[test]
fn with_a_pin_only_a_target_below_the_pin_stays_put() {
    // A pin on the left hand: the body pivots about it, so a target on the hips moves with the
    // solve, and one held by the pin (below it: it keeps its world pose) does not.
    let mut app = test_app();
    let (good, good_target) = good_chain(&mut app);
    let (hips, left, right) = body(app.world_mut());
    let chest = parent(&app, parent(&app, parent(&app, right)));
    app.world_mut().spawn((IkPin, Transform::default(), ChildOf(left)));
    let on_hips =
        app.world_mut().spawn((Transform::from_xyz(0.5, 0.5, 0.3), IkTarget::default(), ChildOf(hips))).id();
    let bad = app.world_mut().spawn(IkChain::new(chest, right, on_hips)).id();
    expect_problem(app, bad, good, good_target, &[], |p| *p == IkProblem::TargetMovesWithChain);

    // A pin that cannot be read (a NaN) is left out: nothing pivots, and a target on the hips
    // is fine again.
    let mut app = test_app();
    let (hips, left, right) = body(app.world_mut());
    let chest = parent(&app, parent(&app, parent(&app, right)));
    app.world_mut().spawn((IkPin, Transform::from_xyz(f32::NAN, 0.0, 0.0), ChildOf(left)));
    let on_hips =
        app.world_mut().spawn((Transform::from_xyz(0.5, 0.5, 0.3), IkTarget::default(), ChildOf(hips))).id();
    let chain = app.world_mut().spawn(IkChain::new(chest, right, on_hips)).id();
    app.update();
    let status = app.world().get::<IkStatus>(chain).expect("status");
    assert!(status.problem.is_none() && status.reached, "with the pin left out: {status:?}");

    let mut app = test_app();
    let (_, left, right) = body(app.world_mut());
    let chest = parent(&app, parent(&app, parent(&app, right)));
    let pin = app.world_mut().spawn((IkPin, Transform::default(), ChildOf(left))).id();
    // (On the pin itself: the left hand's own bone can still turn about the pin.)
    let in_hand =
        app.world_mut().spawn((Transform::from_xyz(0.45, 0.0, 0.3), IkTarget::default(), ChildOf(pin))).id();
    let chain = app.world_mut().spawn(IkChain::new(chest, right, in_hand).with_epsilon(1e-4)).id();
    for frame in 0..3 {
        app.update();
        let status = app.world().get::<IkStatus>(chain).expect("status").clone();
        assert!(status.problem.is_none() && status.reached, "frame {frame}: {status:?}");
        let (hand, at) = (
            app.world().get::<GlobalTransform>(right).expect("hand").translation(),
            app.world().get::<GlobalTransform>(in_hand).expect("target").translation(),
        );
        assert!(
            hand.distance(at) <= 1.01e-4,
            "frame {frame}: the hand {} from the target",
            hand.distance(at)
        );
    }
}

#[test]
fn missing_or_despawned_target() {
    let mut app = test_app();
    let (good, good_target) = good_chain(&mut app);
    let (hips, _, right) = body(app.world_mut());
    let target = spawn_target(&mut app, Vec3::new(0.4, 1.4, 0.3));
    let bad = app.world_mut().spawn(IkChain::new(hips, right, target)).id();
    app.update();
    app.world_mut().despawn(target);
    expect_problem(app, bad, good, good_target, &[], |p| {
        matches!(p, IkProblem::MissingEntity { role: ChainRole::Target, .. })
    });
}

#[test]
fn non_finite_target() {
    for bad_value in [f32::NAN, f32::INFINITY] {
        let mut app = test_app();
        let (good, good_target) = good_chain(&mut app);
        let (hips, _, right) = body(app.world_mut());
        let target = spawn_target(&mut app, Vec3::new(bad_value, 1.4, 0.3));
        let bad = app.world_mut().spawn(IkChain::new(hips, right, target)).id();
        expect_problem(app, bad, good, good_target, &[target], |p| *p == IkProblem::NonFiniteTarget);
    }
}

#[test]
fn start_and_end_in_different_hierarchies() {
    let mut app = test_app();
    let (good, good_target) = good_chain(&mut app);
    let (a, _, _) = body(app.world_mut());
    let (_, _, b) = body(app.world_mut());
    let target = spawn_target(&mut app, Vec3::new(0.4, 1.4, 0.3));
    let bad = app.world_mut().spawn(IkChain::new(a, b, target)).id();
    expect_problem(app, bad, good, good_target, &[], |p| *p == IkProblem::Disconnected);
}

/// A chain that starts above a character's `IkRoot` and ends below it spans two skeletons: the
/// problem is `Disconnected`, and its message says that an `IkRoot` may be the cause.
#[test]
fn a_chain_across_an_ik_root_is_disconnected() {
    let mut app = test_app();
    let (good, good_target) = good_chain(&mut app);
    let (hips, _, right) = body(app.world_mut());
    let top = app.world_mut().spawn(Transform::default()).id();
    app.world_mut().entity_mut(hips).insert((ChildOf(top), IkRoot));
    let target = spawn_target(&mut app, Vec3::new(0.4, 1.4, 0.3));
    let bad = app.world_mut().spawn(IkChain::new(top, right, target)).id();
    assert!(IkProblem::Disconnected.to_string().contains("IkRoot"), "the message names the cause");
    expect_problem(app, bad, good, good_target, &[], |p| *p == IkProblem::Disconnected);
}

/// A bone added without a rest rotation takes the `Transform` it was given, not the pose an
/// animation puts it in that frame (before, the rest was captured after animation: a clip
/// starting bent by 0.7 rad shifted the bone's limits by that much).
#[test]
fn a_bone_rest_is_captured_before_animation() {
    let mut app = test_app();
    let given = Quat::from_rotation_x(0.2);
    let bone = app.world_mut().spawn((Transform::from_rotation(given), Bone::new(Dof::X))).id();
    app.add_systems(
        PostUpdate,
        (move |mut transforms: Query<&mut Transform>| {
            if let Ok(mut t) = transforms.get_mut(bone) {
                t.rotation = Quat::from_rotation_x(0.9);
            }
        })
        .in_set(bevy::app::AnimationSystems),
    );
    app.update();
    let rest = app.world().get::<Bone>(bone).expect("bone").rest;
    assert_eq!(rest, Some(given), "the rest is the pose the bone was given");
}

#[test]
fn start_equals_end() {
    let mut app = test_app();
    let (good, good_target) = good_chain(&mut app);
    let (_, _, right) = body(app.world_mut());
    let target = spawn_target(&mut app, Vec3::new(0.4, 1.4, 0.3));
    let bad = app.world_mut().spawn(IkChain::new(right, right, target)).id();
    expect_problem(app, bad, good, good_target, &[], |p| *p == IkProblem::StartIsEnd);
}

#[test]
fn no_movable_joint_on_the_path() {
    let mut app = test_app();
    let (good, good_target) = good_chain(&mut app);
    let a = app.world_mut().spawn(Transform::default()).id();
    let b = app.world_mut().spawn((Transform::from_xyz(0.0, 1.0, 0.0), ChildOf(a))).id();
    let c = app.world_mut().spawn((Transform::from_xyz(0.0, 1.0, 0.0), ChildOf(b))).id();
    let target = spawn_target(&mut app, Vec3::new(0.4, 1.4, 0.3));
    let bad = app.world_mut().spawn(IkChain::new(a, c, target)).id();
    expect_problem(app, bad, good, good_target, &[], |p| *p == IkProblem::NoMovableJoint);
}

#[test]
fn zero_length_bone() {
    let mut app = test_app();
    let (good, good_target) = good_chain(&mut app);
    let a = app.world_mut().spawn((Transform::default(), Bone::new(Dof::XYZ))).id();
    let b = app.world_mut().spawn((Transform::from_xyz(0.0, 1.0, 0.0), Bone::new(Dof::XYZ), ChildOf(a))).id();
    // The end sits exactly on its parent.
    let c = app.world_mut().spawn((Transform::default(), ChildOf(b))).id();
    let target = spawn_target(&mut app, Vec3::new(0.4, 1.4, 0.3));
    let bad = app.world_mut().spawn(IkChain::new(a, c, target)).id();
    expect_problem(
        app,
        bad,
        good,
        good_target,
        &[],
        |p| matches!(p, IkProblem::ZeroLengthBone { bone } if *bone == b),
    );
}

#[test]
fn bad_limits() {
    for (min, max) in [
        (Vec3::splat(1.0), Vec3::splat(-1.0)),
        (Vec3::splat(f32::NAN), Vec3::ONE),
        (Vec3::splat(f32::INFINITY), Vec3::splat(f32::INFINITY)),
    ] {
        let mut app = test_app();
        let (good, good_target) = good_chain(&mut app);
        let a = app.world_mut().spawn((Transform::default(), Bone::new(Dof::XYZ).with_limits(min, max))).id();
        let b = app.world_mut().spawn((Transform::from_xyz(0.0, 1.0, 0.0), ChildOf(a))).id();
        let target = spawn_target(&mut app, Vec3::new(0.4, 1.4, 0.3));
        let bad = app.world_mut().spawn(IkChain::new(a, b, target)).id();
        expect_problem(app, bad, good, good_target, &[], |p| matches!(p, IkProblem::InvalidLimits { .. }));
    }
}

#[test]
fn a_target_that_moves_with_its_own_chain() {
    // A target on the end bone, on a bone the chain turns, or (pinned) anywhere on the body but
    // the start's own subtree would run away from every step that chases it.
    for case in 0..3 {
        let mut app = test_app();
        let (good, good_target) = good_chain(&mut app);
        let (hips, left, right) = body(app.world_mut());
        let parent_of = |app: &App, e: Entity| app.world().get::<ChildOf>(e).expect("a parent").parent();
        let chest = parent_of(&app, parent_of(&app, parent_of(&app, right)));
        let (start, on) = [(hips, right), (hips, chest), (left, hips)][case];
        let target = app
            .world_mut()
            .spawn((Transform::from_xyz(0.1, 0.2, 0.1), IkTarget::default(), ChildOf(on)))
            .id();
        let bad = app.world_mut().spawn(IkChain::new(start, right, target)).id();
        expect_problem(app, bad, good, good_target, &[], |p| *p == IkProblem::TargetMovesWithChain);
    }
}

#[test]
fn a_target_on_the_body_above_the_chain_is_fine() {
    // Shoulder to hand with the target on the hips: the arm does not move the hips.
    let mut app = test_app();
    let (hips, _, right) = body(app.world_mut());
    let elbow = app.world().get::<ChildOf>(right).expect("hand").parent();
    let shoulder = app.world().get::<ChildOf>(elbow).expect("elbow").parent();
    let target =
        app.world_mut().spawn((Transform::from_xyz(0.5, 0.6, 0.3), IkTarget::default(), ChildOf(hips))).id();
    let chain = app.world_mut().spawn(IkChain::new(shoulder, right, target).with_epsilon(1e-4)).id();
    app.update();
    let status = app.world().get::<IkStatus>(chain).expect("status");
    assert!(status.reached && status.problem.is_none(), "{status:?}");
    let hand = app.world().get::<GlobalTransform>(right).expect("hand").translation();
    assert!(hand.distance(Vec3::new(0.5, 1.6, 0.3)) < 1e-4, "the hand at the target: {hand}");
}

#[test]
fn chain_settings_the_solver_does_not_see() {
    let cases: [fn(IkChain) -> IkChain; 3] = [
        |c| c.with_weight(f32::NAN),
        |c| c.with_effector_offset(Vec3::new(0.0, f32::INFINITY, 0.0)),
        |c| c.with_look_at(Vec3::ZERO),
    ];
    for configure in cases {
        let mut app = test_app();
        let (good, good_target) = good_chain(&mut app);
        let (hips, _, right) = body(app.world_mut());
        let target = spawn_target(&mut app, Vec3::new(0.4, 1.4, 0.3));
        let bad = app.world_mut().spawn(configure(IkChain::new(hips, right, target))).id();
        expect_problem(app, bad, good, good_target, &[], |p| matches!(p, IkProblem::InvalidSettings(_)));
    }
}

#[test]
fn bone_rotations_are_normalised_and_zero_ones_reported() {
    // A rest and a frame given at twice unit length are used as the rotations they stand for:
    // the written rotation is a unit quaternion and the hand reaches.
    let mut app = test_app();
    let (_, shoulder, hand) = spawn_arm(app.world_mut(), Vec3::ZERO);
    let turn = Quat::from_rotation_z(0.3);
    app.world_mut()
        .entity_mut(shoulder)
        .insert(Bone::new(Dof::XYZ).with_rest(turn * 2.0).with_frame(Quat::from_rotation_x(0.5) * 2.0));
    let target = spawn_target(&mut app, Vec3::new(0.3, 1.7, 0.2));
    let chain = app.world_mut().spawn(IkChain::new(shoulder, hand, target).with_epsilon(1e-4)).id();
    app.update();
    let status = app.world().get::<IkStatus>(chain).expect("status");
    assert!(status.reached && status.problem.is_none(), "{status:?}");
    let rotation = app.world().get::<Transform>(shoulder).expect("shoulder").rotation;
    assert!((rotation.length() - 1.0).abs() < 1e-5, "a unit rotation is written: {rotation}");
    let at = app.world().get::<GlobalTransform>(hand).expect("hand").translation();
    assert!(at.distance(Vec3::new(0.3, 1.7, 0.2)) < 1e-4, "the hand at the target: {at}");
    // A zero frame is no rotation at all.
    expect_bad_shoulder(Bone::new(Dof::XYZ).with_frame(Quat::from_xyzw(0.0, 0.0, 0.0, 0.0)));
}

#[test]
fn rigid_joint_rotations_are_normalised() {
    // A joint without `Bone` on the path (say a twist helper) whose rotation has drifted from
    // unit length, as blended animation leaves it: the solver is given the rotation it stands
    // for (it refuses non-unit rotations) and the chain solves, without a problem.
    let mut app = test_app();
    let (_, shoulder, hand) = spawn_arm(app.world_mut(), Vec3::ZERO);
    let elbow = app.world().get::<ChildOf>(hand).expect("hand").parent();
    let drifted = Quat::from_rotation_y(0.4) * 1.001;
    let helper = app
        .world_mut()
        .spawn((Transform::from_xyz(0.15, 0.0, 0.0).with_rotation(drifted), ChildOf(elbow)))
        .id();
    app.world_mut().entity_mut(hand).insert((Transform::from_xyz(0.15, 0.0, 0.0), ChildOf(helper)));
    let at = Vec3::new(0.3, 1.7, 0.2);
    let target = app.world_mut().spawn((Transform::from_translation(at), IkTarget::default())).id();
    let chain = app.world_mut().spawn(IkChain::new(shoulder, hand, target).with_epsilon(1e-4)).id();
    for frame in 0..3 {
        app.update();
        let status = app.world().get::<IkStatus>(chain).expect("status");
        assert!(status.reached && status.problem.is_none(), "frame {frame}: {status:?}");
        assert_eq!(app.world().get::<Transform>(helper).expect("helper").rotation, drifted, "left as it is");
        // Bevy turns the hand by the drifted rotation as it is (0.2% longer), so the hand lands
        // off by the drift (about 3e-4, beyond the epsilon the solver met: documented).
        let reached = app.world().get::<GlobalTransform>(hand).expect("hand").translation();
        assert!(
            reached.distance(at) < 4e-4,
            "frame {frame}: the hand {} from the target",
            reached.distance(at)
        );
    }
}

/// An arm whose shoulder gets `bone` (a zero rest or frame) next to a good chain: the arm's
/// chain reports the shoulder's rotation, as [`expect_problem`] checks.
fn expect_bad_shoulder(bone: Bone) {
    let mut app = test_app();
    let (good, good_target) = good_chain(&mut app);
    let (_, shoulder, hand) = spawn_arm(app.world_mut(), Vec3::new(5.0, 0.0, 0.0));
    app.world_mut().entity_mut(shoulder).insert(bone);
    let target = spawn_target(&mut app, Vec3::new(5.3, 1.7, 0.2));
    let bad = app.world_mut().spawn(IkChain::new(shoulder, hand, target)).id();
    expect_problem(app, bad, good, good_target, &[], |p| *p == IkProblem::InvalidRotation { bone: shoulder });
}

/// A bone first seen with a bad rotation has no rest yet: once its `Transform` is good, the
/// rest is captured and the chain solves (it reported the rotation until then, and did not keep
/// a NaN rest for good). Angles set to NaN from outside are read afresh from the rotation.
#[test]
fn bad_rotations_and_angles_recover_once_fixed() {
    let mut app = test_app();
    let (_, shoulder, hand) = spawn_arm(app.world_mut(), Vec3::ZERO);
    app.world_mut().get_mut::<Transform>(shoulder).expect("shoulder").rotation =
        Quat::from_xyzw(f32::NAN, 0.0, 0.0, 1.0);
    let goal = Vec3::new(0.3, 1.7, 0.2);
    let target = app.world_mut().spawn((Transform::from_translation(goal), IkTarget::default())).id();
    let chain = app.world_mut().spawn(IkChain::new(shoulder, hand, target).with_epsilon(1e-4)).id();
    app.update();
    let status = app.world().get::<IkStatus>(chain).expect("status").clone();
    assert!(status.problem.is_some(), "a NaN rotation is reported: {status:?}");
    assert_eq!(app.world().get::<Bone>(shoulder).expect("bone").rest, None, "no NaN rest kept");
    let fixed = Quat::from_rotation_z(0.3);
    app.world_mut().get_mut::<Transform>(shoulder).expect("shoulder").rotation = fixed;
    reaches_for_frames(&mut app, chain, hand, goal, "rotation fixed");
    assert_eq!(
        app.world().get::<Bone>(shoulder).expect("bone").rest,
        Some(fixed),
        "the good rotation is the rest"
    );
    // NaN angles (an inspector's edit): the angles come from the rotation again.
    app.world_mut().get_mut::<Bone>(shoulder).expect("bone").angles = Vec3::NAN;
    app.world_mut().get_mut::<Transform>(target).expect("target").translation =
        goal + Vec3::new(0.0, -0.1, 0.05);
    reaches_for_frames(&mut app, chain, hand, goal + Vec3::new(0.0, -0.1, 0.05), "after NaN angles");
    assert!(app.world().get::<Bone>(shoulder).expect("bone").angles.is_finite());
}

#[test]
fn nan_in_a_bone_transform() {
    let mut app = test_app();
    let (good, _) = good_chain(&mut app);
    let a = app.world_mut().spawn((Transform::default(), Bone::new(Dof::XYZ))).id();
    let b = app
        .world_mut()
        .spawn((Transform::from_xyz(0.0, f32::NAN, 0.0), Bone::new(Dof::XYZ), ChildOf(a)))
        .id();
    let c = app.world_mut().spawn((Transform::from_xyz(0.0, 1.0, 0.0), ChildOf(b))).id();
    let target = spawn_target(&mut app, Vec3::new(0.4, 1.4, 0.3));
    let bad = app.world_mut().spawn(IkChain::new(a, c, target)).id();
    // The NaN is the user's own; IK must not spread it, nor write any other non-finite value.
    let mut reports = 0;
    for _ in 0..3 {
        app.update();
        reports += take_reports(&mut app, bad);
        let problem = app.world().get::<IkStatus>(bad).expect("status").problem;
        assert_eq!(problem, Some(IkProblem::NonFiniteTransform { entity: b }), "names the bad bone");
        assert!(app.world().get::<IkStatus>(good).expect("status").reached, "the good chain keeps solving");
        let a_rot = app.world().get::<Transform>(a).expect("a").rotation;
        assert!(a_rot.is_finite(), "IK wrote a non-finite rotation");
    }
    assert_eq!(reports, 1, "reported once");
}

#[test]
fn a_zero_scale_above_the_skeleton_is_blamed_on_its_entity() {
    // A level with a zero scale, a platform on it and an arm (its root an `IkRoot`) on that:
    // the skeleton is collapsed, and the problem names the level, not the skeleton's root (a
    // chain with a look-at, solved by the full-body solver, used to name the root), for the
    // chain solver and the full-body solver alike; also a zero on one axis of a turned level
    // with a turned platform on it. Once the scale is mended both reach.
    let turned = Transform::from_xyz(0.0, 0.2, 0.0).with_rotation(Quat::from_rotation_z(0.5));
    for (look_at, scale, platform) in [
        (false, Vec3::ZERO, Transform::from_xyz(0.0, 0.2, 0.0)),
        (true, Vec3::ZERO, Transform::from_xyz(0.0, 0.2, 0.0)),
        (false, Vec3::new(1.0, 0.0, 1.0), turned),
        (true, Vec3::new(1.0, 0.0, 1.0), turned),
    ] {
        let mut app = test_app();
        let tilt = Quat::from_rotation_x(if scale == Vec3::ZERO { 0.0 } else { 0.3 });
        let level = app.world_mut().spawn(Transform::from_scale(scale).with_rotation(tilt)).id();
        let platform = app.world_mut().spawn((platform, ChildOf(level))).id();
        let (root, shoulder, hand) = spawn_arm(app.world_mut(), Vec3::ZERO);
        app.world_mut().entity_mut(root).insert((IkRoot, ChildOf(platform)));
        let goal = Vec3::new(0.3, 1.9, 0.2);
        let target = spawn_target(&mut app, goal);
        let settings = IkChain::new(shoulder, hand, target);
        let chain =
            app.world_mut().spawn(if look_at { settings.with_look_at(Vec3::X) } else { settings }).id();
        let rest = *app.world().get::<Transform>(shoulder).expect("shoulder");
        let mut reports = 0;
        for frame in 0..3 {
            app.update();
            reports += take_reports(&mut app, chain);
            let problem = app.world().get::<IkStatus>(chain).expect("status").problem;
            assert_eq!(
                problem,
                Some(IkProblem::NonFiniteTransform { entity: level }),
                "look-at {look_at}, scale {scale}, frame {frame}"
            );
            assert_eq!(*app.world().get::<Transform>(shoulder).expect("shoulder"), rest, "pose kept");
            assert!(all_transforms_finite_except(app.world_mut(), &[]), "look-at {look_at}");
        }
        assert_eq!(reports, 1, "look-at {look_at}: reported once");
        app.world_mut().get_mut::<Transform>(level).expect("level").scale = Vec3::ONE;
        app.update();
        // Within reach of the shoulder wherever the platform turned it.
        let shoulder_at = app.world().get::<GlobalTransform>(shoulder).expect("shoulder").translation();
        app.world_mut().get_mut::<Transform>(target).expect("target").translation =
            shoulder_at + Vec3::new(0.3, 0.3, 0.2);
        for _ in 0..3 {
            app.update();
        }
        let status = app.world().get::<IkStatus>(chain).expect("status").clone();
        assert!(status.problem.is_none() && status.reached, "look-at {look_at}, mended: {status:?}");
    }
}

#[test]
fn chain_or_bones_despawned() {
    let mut app = test_app();
    let (good, good_target) = good_chain(&mut app);
    let (hips, _, right) = body(app.world_mut());
    let target = spawn_target(&mut app, Vec3::new(0.4, 1.4, 0.3));
    let bad = app.world_mut().spawn(IkChain::new(hips, right, target)).id();
    let doomed = app.world_mut().spawn(IkChain::new(hips, right, target)).id();
    app.update();
    // A whole chain entity goes away: nothing to report, nothing breaks.
    app.world_mut().despawn(doomed);
    // The end bone goes away.
    app.world_mut().despawn(right);
    expect_problem(app, bad, good, good_target, &[], |p| {
        matches!(p, IkProblem::MissingEntity { role: ChainRole::End, .. })
    });
}

#[test]
fn weight_blends_with_the_incoming_pose() {
    let mut app = test_app();
    let (hips, _, right) = body(app.world_mut());
    let target = spawn_target(&mut app, Vec3::new(0.3, 1.6, 0.4));
    let chain = app.world_mut().spawn(IkChain::new(hips, right, target).with_weight(0.0)).id();
    app.update();
    let rest_hand = app.world().get::<GlobalTransform>(right).expect("hand").translation();
    assert_eq!(rest_hand, Vec3::new(0.78, 1.6, 0.0), "weight 0 leaves the pose as it was");
    app.world_mut().get_mut::<IkChain>(chain).expect("chain").weight = 0.5;
    app.update();
    let half = app.world().get::<GlobalTransform>(right).expect("hand").translation();
    let goal = Vec3::new(0.3, 1.6, 0.4);
    assert!(half.distance(goal) < rest_hand.distance(goal) * 0.9, "weight 0.5 moves towards the target");
    assert!(half.distance(goal) > 1e-3, "weight 0.5 does not reach all the way");
}

/// `IkStatus` describes the pose applied: under a weight below 1 the hand is not on the target,
/// and `reached` must not say it is (a game that starts a grab on `reached` while fading IK in).
/// At weight 0 it takes no iteration.
#[test]
fn status_describes_the_blended_pose() {
    let goal = Vec3::new(0.3, 1.6, 0.4);
    let other = Vec3::new(-0.3, 1.6, 0.4);
    // One chain alone, then two sharing the spine (solved as one full-body problem).
    for both in [false, true] {
        let mut app = test_app();
        let (hips, left, right) = body(app.world_mut());
        let target = app.world_mut().spawn((Transform::from_translation(goal), IkTarget::default())).id();
        let mut chains = vec![(app.world_mut().spawn(IkChain::new(hips, right, target)).id(), right, goal)];
        if both {
            let t = app.world_mut().spawn((Transform::from_translation(other), IkTarget::default())).id();
            chains.push((app.world_mut().spawn(IkChain::new(hips, left, t)).id(), left, other));
        }
        for weight in [0.0, 0.5, 1.0] {
            for &(chain, _, _) in &chains {
                app.world_mut().get_mut::<IkChain>(chain).expect("chain").weight = weight;
            }
            app.update();
            for &(chain, hand, at) in &chains {
                let status = app.world().get::<IkStatus>(chain).expect("status").clone();
                let hand_at = app.world().get::<GlobalTransform>(hand).expect("hand").translation();
                let distance = hand_at.distance(at);
                let what =
                    format!("both {both}, weight {weight}: {status:?}, hand {distance} from its target");
                assert!((status.error - distance).abs() < 1e-4, "{what}");
                assert_eq!(status.reached, weight == 1.0, "{what}");
                // At weight 0 the chain is measured where it stands, not solved; at 0.5 its solve
                // reaches the target though the blended pose does not.
                assert!(weight > 0.0 || status.iterations == 0, "{what}");
                assert_eq!(status.stop, (weight > 0.0).then_some(IkStopReason::Reached), "{what}");
            }
        }
    }
}

/// A chain at weight 0 is measured on the pose applied, also when a chain after it in order
/// moves the bones it hangs from (the spine bending under the faded arm): it is measured after
/// the chains that move something.
#[test]
fn a_faded_chain_is_measured_after_the_chains_that_move() {
    let mut app = test_app();
    let (hips, _, right) = body(app.world_mut());
    let chest = parent(&app, parent(&app, parent(&app, right)));
    let shoulder = parent(&app, parent(&app, right));
    let goal = Vec3::new(0.3, 1.6, 0.4);
    let faded_target = app.world_mut().spawn((Transform::from_translation(goal), IkTarget::default())).id();
    let faded = app
        .world_mut()
        .spawn(IkChain::new(shoulder, right, faded_target).with_weight(0.0).with_order(0))
        .id();
    let bend = spawn_target(&mut app, Vec3::new(0.15, 1.45, 0.1));
    let spine = app.world_mut().spawn(IkChain::new(hips, chest, bend).with_order(1)).id();
    for frame in 0..3 {
        app.update();
        assert!(app.world().get::<IkStatus>(spine).expect("status").reached, "frame {frame}");
        let status = app.world().get::<IkStatus>(faded).expect("status").clone();
        let hand = app.world().get::<GlobalTransform>(right).expect("hand").translation();
        assert!(status.iterations == 0 && status.problem.is_none(), "frame {frame}: {status:?}");
        assert!(
            (status.error - hand.distance(goal)).abs() < 1e-4,
            "frame {frame}: measured {} where the hand is {} away",
            status.error,
            hand.distance(goal)
        );
    }
}

/// A Mixamo-style character: the armature node is scaled ×0.01 and the bones are in
/// centimetres; and the opposite (×100 over bones in hundredths). Default settings reach on both.
#[test]
fn scaled_armatures_solve_with_defaults() {
    for (armature_scale, unit) in [(0.01f32, 100.0f32), (100.0, 0.01), (1.0, 1.0)] {
        let mut app = test_app();
        let world = app.world_mut();
        let character = world.spawn(Transform::from_xyz(2.0, 0.0, -1.0)).id();
        let armature =
            world.spawn((Transform::from_scale(Vec3::splat(armature_scale)), ChildOf(character))).id();
        let hips = world.spawn((Transform::from_xyz(0.0, 1.0 * unit, 0.0), ChildOf(armature))).id();
        let shoulder = world
            .spawn((Transform::from_xyz(0.2 * unit, 0.45 * unit, 0.0), Bone::new(Dof::XYZ), ChildOf(hips)))
            .id();
        let elbow = world
            .spawn((
                Transform::from_xyz(0.3 * unit, 0.0, 0.0),
                Bone::new(Dof::Y).with_limits(Vec3::splat(-2.6), Vec3::ZERO),
                ChildOf(shoulder),
            ))
            .id();
        let hand = world.spawn((Transform::from_xyz(0.27 * unit, 0.0, 0.0), ChildOf(elbow))).id();
        // World position, in metres, whatever the armature's scale.
        let goal = Vec3::new(2.45, 1.55, -0.75);
        let target = world.spawn((Transform::from_translation(goal), IkTarget::default())).id();
        let chain = world.spawn(IkChain::new(shoulder, hand, target)).id();
        app.update();
        let status = app.world().get::<IkStatus>(chain).expect("status").clone();
        assert!(status.reached, "×{armature_scale} armature: {status:?}");
        let end = app.world().get::<GlobalTransform>(hand).expect("hand").translation();
        assert!(
            end.distance(goal) < 1e-3,
            "×{armature_scale}: hand {} m from the target",
            end.distance(goal)
        );
        assert!(bones_within_limits(app.world_mut()), "limits hold at ×{armature_scale}");
    }
}

/// Spawns the random limb of seed `seed` under a root at `origin` turned by `turn` about Y, with
/// its target: forward kinematics of random in-limit angles, turned and moved with the root.
/// Returns (root, end bone, target entity, target position, reach).
fn spawn_limb(world: &mut World, seed: u64, origin: Vec3, turn: f32) -> (Entity, Entity, Entity, Vec3, f32) {
    let mut rng = Rng(seed);
    let (root, bones, target, reach) = spawn_random_chain(world, &mut rng, 7, origin);
    let rotation = Quat::from_rotation_y(turn);
    world.get_mut::<Transform>(root).expect("root").rotation = rotation;
    let target = origin + rotation * (target - origin);
    let t = world.spawn((Transform::from_translation(target), IkTarget::default())).id();
    world.spawn(IkChain::new(bones[0], *bones.last().expect("7 bones"), t));
    (root, *bones.last().expect("7 bones"), t, target, reach)
}

#[test]
fn a_crowd_of_one_rig_solves_like_one_character() {
    // 60 characters of one rig, turned and moved: the plugin solves the chains of such a crowd
    // together, four at a time in SIMD lanes (`Solver::solve_batch`). Each must end where the
    // same character alone ends (up to rounding), and a bad target among them must stay its own
    // problem.
    let mut alone = test_app();
    let (root, end, _, _, reach) = spawn_limb(alone.world_mut(), 11, Vec3::ZERO, 0.0);
    alone.update();
    let lone_status = alone.world_mut().query::<&IkStatus>().single(alone.world()).expect("one chain");
    assert!(
        lone_status.reached && lone_status.problem.is_none(),
        "the lone character reaches: {lone_status:?}"
    );
    assert!(!lone_status.full_body, "a lone limb is a single-chain solve");
    let lone = alone.world().get::<GlobalTransform>(end).expect("end").translation()
        - alone.world().get::<GlobalTransform>(root).expect("root").translation();

    let mut app = test_app();
    let mut crowd = Vec::new();
    for k in 0..60 {
        let origin = Vec3::new((k % 10) as f32 * 20.0, 0.0, (k / 10) as f32 * 20.0);
        let turn = k as f32 * 0.37;
        crowd.push((spawn_limb(app.world_mut(), 11, origin, turn), origin, turn));
    }
    let ((_, _, bad_target, _, _), _, _) = crowd[17];
    app.world_mut().get_mut::<Transform>(bad_target).expect("target").translation.x = f32::NAN;
    app.update();
    let statuses: Vec<IkStatus> = {
        let mut q = app.world_mut().query::<&IkStatus>();
        q.iter(app.world()).cloned().collect()
    };
    assert_eq!(statuses.iter().filter(|s| s.problem == Some(IkProblem::NonFiniteTarget)).count(), 1);
    assert_eq!(statuses.iter().filter(|s| s.reached).count(), 59, "every other character reaches");
    let mut worst = 0.0f32;
    for (k, ((_, end, _, target, _), origin, turn)) in crowd.iter().enumerate() {
        if k == 17 {
            continue;
        }
        let at = app.world().get::<GlobalTransform>(*end).expect("end").translation();
        assert!(at.distance(*target) <= 1e-3 * reach * 1.01, "character {k} reaches its target");
        let local = Quat::from_rotation_y(*turn).inverse() * (at - *origin);
        worst = worst.max(local.distance(lone));
    }
    // Each member's target is the lone one's turned and moved, so only the rounding of the
    // turned frames (up to 100 m from the origin) tells them apart: far below the tolerance.
    println!("crowd: furthest from the lone character's end {worst:.2e} (reach {reach:.2})");
    assert!(worst <= 1e-4 * reach, "a member ends {worst} from where the lone one does");
    assert!(bones_within_limits(app.world_mut()), "limits kept");
    assert!(all_transforms_finite_except(app.world_mut(), &[bad_target]), "no NaN spread");
}

/// A root with a two-bone arm at `at`; returns (root, shoulder, hand).
fn spawn_arm(world: &mut World, at: Vec3) -> (Entity, Entity, Entity) {
    let root = world.spawn(Transform::from_translation(at)).id();
    let shoulder = world.spawn((Transform::from_xyz(0.0, 1.5, 0.0), Bone::new(Dof::XYZ), ChildOf(root))).id();
    let elbow =
        world.spawn((Transform::from_xyz(0.3, 0.0, 0.0), Bone::new(Dof::XYZ), ChildOf(shoulder))).id();
    let hand = world.spawn((Transform::from_xyz(0.3, 0.0, 0.0), ChildOf(elbow))).id();
    (root, shoulder, hand)
}

/// Runs three frames (the grouping is kept from the second on) and checks that `chain` reaches
/// `target` with its end `hand`.
fn reaches_for_frames(app: &mut App, chain: Entity, hand: Entity, target: Vec3, what: &str) {
    for frame in 0..3 {
        app.update();
        let status = app.world().get::<IkStatus>(chain).expect("status").clone();
        assert!(status.problem.is_none() && status.reached, "{what}, frame {frame}: {status:?}");
        let at = app.world().get::<GlobalTransform>(hand).expect("hand").translation();
        assert!(
            at.distance(target) <= 1.01e-4,
            "{what}, frame {frame}: hand {} from the target",
            at.distance(target)
        );
    }
}

#[test]
fn grouping_follows_hierarchy_chain_and_pin_changes() {
    let mut app = test_app();
    let (root_a, shoulder, hand) = spawn_arm(app.world_mut(), Vec3::ZERO);
    let (root_b, _, _) = spawn_arm(app.world_mut(), Vec3::new(5.0, 0.0, 0.0));
    let first = Vec3::new(0.3, 1.7, 0.2);
    let target = app.world_mut().spawn((Transform::from_translation(first), IkTarget::default())).id();
    let chain = app.world_mut().spawn(IkChain::new(shoulder, hand, target).with_epsilon(1e-4)).id();
    reaches_for_frames(&mut app, chain, hand, first, "at the start");

    // The arm moves to the other skeleton: its root is B's now (a kept grouping would put it
    // in A's group and find it disconnected).
    app.world_mut().entity_mut(shoulder).insert(ChildOf(root_b));
    let second = Vec3::new(5.3, 1.6, 0.25);
    app.world_mut().get_mut::<Transform>(target).expect("target").translation = second;
    reaches_for_frames(&mut app, chain, hand, second, "reparented to another skeleton");

    // B's root gets a parent: the skeleton's root changes.
    let top = app.world_mut().spawn(Transform::from_xyz(0.0, 0.0, 0.0)).id();
    app.world_mut().entity_mut(root_b).insert(ChildOf(top));
    reaches_for_frames(&mut app, chain, hand, second, "under a new root");

    // A parent of the root that had no Transform gains one: only the root check sees it.
    let bare = app.world_mut().spawn_empty().id();
    app.world_mut().entity_mut(top).insert(ChildOf(bare));
    reaches_for_frames(&mut app, chain, hand, second, "under a parent without Transform");
    app.world_mut().entity_mut(bare).insert(Transform::from_xyz(0.0, 0.0, 0.0));
    reaches_for_frames(&mut app, chain, hand, second, "after the parent gained a Transform");
    // That parent disabled, and enabled again: the root changes each time.
    app.world_mut().entity_mut(bare).insert(bevy::ecs::entity_disabling::Disabled);
    reaches_for_frames(&mut app, chain, hand, second, "under a disabled parent");
    app.world_mut().entity_mut(bare).remove::<bevy::ecs::entity_disabling::Disabled>();
    reaches_for_frames(&mut app, chain, hand, second, "the parent enabled again");

    // The chain is pointed at another target.
    let third = Vec3::new(5.25, 1.75, -0.2);
    let other = app.world_mut().spawn((Transform::from_translation(third), IkTarget::default())).id();
    app.world_mut().get_mut::<IkChain>(chain).expect("chain").target = other;
    reaches_for_frames(&mut app, chain, hand, third, "with a new target");

    // A pin on the hand's skeleton: the chain is then solved with it (the hand still reaches,
    // and the pinned bone keeps its world pose).
    let pinned = spawn_arm(app.world_mut(), Vec3::ZERO).1;
    app.world_mut().entity_mut(pinned).insert(ChildOf(root_b));
    app.update();
    let before = app.world().get::<GlobalTransform>(pinned).expect("pinned").translation();
    app.world_mut().entity_mut(pinned).insert(IkPin);
    reaches_for_frames(&mut app, chain, hand, third, "with a pin");
    let after = app.world().get::<GlobalTransform>(pinned).expect("pinned").translation();
    assert!(after.distance(before) < 1e-4, "the pinned bone moved by {}", after.distance(before));

    // A chain disabled is not solved (its hand stays while the target moves); enabled again,
    // it is.
    let moved = Vec3::new(5.2, 1.8, -0.1);
    app.world_mut().get_mut::<Transform>(other).expect("target").translation = moved;
    app.world_mut().entity_mut(chain).insert(bevy::ecs::entity_disabling::Disabled);
    let held = app.world().get::<GlobalTransform>(hand).expect("hand").translation();
    for _ in 0..3 {
        app.update();
    }
    let now = app.world().get::<GlobalTransform>(hand).expect("hand").translation();
    assert!(now.distance(held) < 1e-6, "a disabled chain moved its hand by {}", now.distance(held));
    app.world_mut().entity_mut(chain).remove::<bevy::ecs::entity_disabling::Disabled>();
    reaches_for_frames(&mut app, chain, hand, moved, "enabled again");
    app.world_mut().get_mut::<Transform>(other).expect("target").translation = third;
    reaches_for_frames(&mut app, chain, hand, third, "back at the third target");

    // Old skeleton A is gone; a second chain on a new arm joins.
    app.world_mut().entity_mut(root_a).despawn();
    let (_, shoulder_c, hand_c) = spawn_arm(app.world_mut(), Vec3::new(-5.0, 0.0, 0.0));
    let fourth = Vec3::new(-4.7, 1.65, 0.2);
    let target_c = app.world_mut().spawn((Transform::from_translation(fourth), IkTarget::default())).id();
    let chain_c = app.world_mut().spawn(IkChain::new(shoulder_c, hand_c, target_c).with_epsilon(1e-4)).id();
    reaches_for_frames(&mut app, chain_c, hand_c, fourth, "a chain added later");
    reaches_for_frames(&mut app, chain, hand, third, "the first chain beside it");
    // And the first chain removed: the other goes on.
    app.world_mut().entity_mut(chain).despawn();
    reaches_for_frames(&mut app, chain_c, hand_c, fourth, "after the first chain was despawned");
}

/// While an entity elsewhere in the world is spawned under a prop and despawned every frame (a
/// projectile: before, that made the grouping again each frame), and another is disabled and
/// enabled in turn (a pool), edits to a chain apply in the
/// next frame: weight 0 (measured, not solved, the hand left where it is), weight 1 with an
/// effector offset and a new epsilon, and a new start and end on another skeleton (which needs
/// the grouping made again).
#[test]
fn chain_edits_apply_while_unrelated_entities_come_and_go() {
    let mut app = test_app();
    let prop = app.world_mut().spawn(Transform::default()).id();
    let pooled = app.world_mut().spawn((Transform::default(), ChildOf(prop))).id();
    app.add_systems(
        Update,
        move |mut commands: Commands, mut last: Local<Option<Entity>>, mut frame: Local<u32>| {
            if let Some(e) = last.take() {
                commands.entity(e).despawn();
            }
            *last = Some(commands.spawn((Transform::default(), ChildOf(prop))).id());
            // And a pooled entity disabled and enabled in turn.
            *frame += 1;
            if frame.is_multiple_of(2) {
                commands.entity(pooled).insert(bevy::ecs::entity_disabling::Disabled);
            } else {
                commands.entity(pooled).remove::<bevy::ecs::entity_disabling::Disabled>();
            }
        },
    );
    let (_, shoulder, hand) = spawn_arm(app.world_mut(), Vec3::ZERO);
    let (_, shoulder_b, hand_b) = spawn_arm(app.world_mut(), Vec3::new(5.0, 0.0, 0.0));
    let first = Vec3::new(0.3, 1.7, 0.2);
    let target = app.world_mut().spawn((Transform::from_translation(first), IkTarget::default())).id();
    let chain = app.world_mut().spawn(IkChain::new(shoulder, hand, target).with_epsilon(1e-4)).id();
    reaches_for_frames(&mut app, chain, hand, first, "at the start");
    let hand_at = |app: &App, hand: Entity| *app.world().get::<GlobalTransform>(hand).expect("hand");
    let edit = |app: &mut App, f: &dyn Fn(&mut IkChain)| {
        f(&mut app.world_mut().get_mut::<IkChain>(chain).expect("chain"));
    };
    // Weight 0: the hand stays while the target moves.
    let held = hand_at(&app, hand).translation();
    edit(&mut app, &|c| c.weight = 0.0);
    let second = Vec3::new(0.25, 1.6, 0.3);
    app.world_mut().get_mut::<Transform>(target).expect("target").translation = second;
    for frame in 0..3 {
        app.update();
        let status = app.world().get::<IkStatus>(chain).expect("status").clone();
        assert!(status.problem.is_none() && status.iterations == 0, "weight 0, frame {frame}: {status:?}");
        let now = hand_at(&app, hand).translation();
        assert!((status.error - now.distance(second)).abs() < 1e-5, "measured where the hand is: {status:?}");
        assert_eq!(now, held, "weight 0, frame {frame}: the hand stays");
    }
    // Weight 1, a point 5 cm along the hand, and a looser epsilon.
    let offset = Vec3::new(0.05, 0.0, 0.0);
    edit(&mut app, &|c| {
        c.weight = 1.0;
        c.effector_offset = offset;
        c.epsilon = Some(2e-4);
    });
    for frame in 0..3 {
        app.update();
        let status = app.world().get::<IkStatus>(chain).expect("status").clone();
        let point = hand_at(&app, hand).transform_point(offset);
        assert!(status.reached, "offset, frame {frame}: {status:?}");
        assert!(point.distance(second) <= 2.01e-4, "offset, frame {frame}: {}", point.distance(second));
    }
    // A new start and end, on the other arm.
    let third = Vec3::new(5.3, 1.6, 0.25);
    app.world_mut().get_mut::<Transform>(target).expect("target").translation = third;
    edit(&mut app, &|c| {
        c.start = shoulder_b;
        c.end = hand_b;
        c.effector_offset = Vec3::ZERO;
        c.epsilon = Some(1e-4);
    });
    reaches_for_frames(&mut app, chain, hand_b, third, "on the other arm");
}

#[test]
fn unlimited_angles_do_not_wind_up() {
    // A target circling the shoulder three times: the shoulder's unlimited angles follow it
    // continuously within a frame, but are brought back within ±π (whole turns off) when read.
    let mut app = test_app();
    let (_, shoulder, hand) = spawn_arm(app.world_mut(), Vec3::ZERO);
    let target = app.world_mut().spawn((Transform::default(), IkTarget::default())).id();
    let chain = app.world_mut().spawn(IkChain::new(shoulder, hand, target).with_epsilon(1e-4)).id();
    let mut largest = 0.0f32;
    for frame in 0..95 {
        let t = frame as f32 * 0.2;
        let at = Vec3::new(0.0, 1.5, 0.0) + 0.45 * Vec3::new(t.cos(), t.sin(), 0.3);
        app.world_mut().get_mut::<Transform>(target).expect("target").translation = at;
        app.update();
        assert!(app.world().get::<IkStatus>(chain).expect("status").reached, "frame {frame}");
        let angles = app.world().get::<Bone>(shoulder).expect("bone").angles;
        largest = largest.max(angles.abs().max_element());
    }
    println!("largest shoulder angle over three turns: {largest:.3} rad");
    assert!(largest < core::f32::consts::PI + 0.5, "the shoulder's angles wound up to {largest} rad");
}

#[test]
fn rest_rotation_is_captured_again_when_cleared() {
    let mut app = test_app();
    let (_, shoulder, hand) = spawn_arm(app.world_mut(), Vec3::ZERO);
    let target = spawn_target(&mut app, Vec3::new(0.3, 1.7, 0.2));
    app.world_mut().spawn(IkChain::new(shoulder, hand, target).with_epsilon(1e-4));
    app.update();
    let rest = app.world().get::<Bone>(shoulder).expect("bone").rest;
    assert_eq!(rest, Some(Quat::IDENTITY), "captured at the first frame");
    app.update();
    // IK has turned the shoulder; clearing the rest captures the current rotation.
    let turned = app.world().get::<Transform>(shoulder).expect("shoulder").rotation;
    assert!(turned.angle_between(Quat::IDENTITY) > 1e-3, "IK turned the shoulder");
    app.world_mut().get_mut::<Bone>(shoulder).expect("bone").rest = None;
    app.update();
    let rest = app.world().get::<Bone>(shoulder).expect("bone").rest.expect("captured again");
    assert!(rest.abs_diff_eq(turned, 1e-6), "captured from the Transform: {rest} vs {turned}");
    // The angles are read again against the new rest (about zero), not kept from before: the
    // chain is still at its target and the shoulder does not move.
    let angles = app.world().get::<Bone>(shoulder).expect("bone").angles;
    assert!(angles.length() < 1e-4, "angles against the new rest: {angles}");
    let now = app.world().get::<Transform>(shoulder).expect("shoulder").rotation;
    assert!(now.abs_diff_eq(turned, 1e-5), "the shoulder jumped: {now} vs {turned}");
    // A bone whose Transform comes a frame after it: captured when the Transform comes.
    let late = app.world_mut().spawn(Bone::new(Dof::XYZ)).id();
    app.update();
    let rotation = Quat::from_rotation_y(0.4);
    app.world_mut().entity_mut(late).insert(Transform::from_rotation(rotation));
    app.update();
    assert_eq!(app.world().get::<Bone>(late).expect("bone").rest, Some(rotation), "captured late");
    // And one that was disabled when it came.
    let hidden = app.world_mut().spawn((Bone::new(Dof::XYZ), Transform::from_rotation(rotation))).id();
    app.world_mut().entity_mut(hidden).insert(bevy::ecs::entity_disabling::Disabled);
    app.update();
    app.world_mut().entity_mut(hidden).remove::<bevy::ecs::entity_disabling::Disabled>();
    app.update();
    assert_eq!(app.world().get::<Bone>(hidden).expect("bone").rest, Some(rotation), "captured when enabled");
}

#[test]
fn a_pin_without_transform_takes_hold_when_it_gets_one() {
    // Not in the hierarchy the solver sees at first, the pin finds no skeleton; once it has a
    // Transform it holds the left hand while the hips-to-right-hand chain turns the body.
    let mut app = test_app();
    let (hips, left, right) = body(app.world_mut());
    let pin = app.world_mut().spawn((IkPin, ChildOf(left))).id();
    let target = spawn_target(&mut app, Vec3::new(0.7, 1.5, 0.2));
    let chain = app.world_mut().spawn(IkChain::new(hips, right, target).with_epsilon(1e-4)).id();
    for _ in 0..3 {
        app.update();
    }
    app.world_mut().entity_mut(pin).insert(Transform::from_xyz(0.05, 0.0, 0.0));
    app.update();
    let before = app.world().get::<GlobalTransform>(pin).expect("pin").translation();
    for (frame, at) in [Vec3::new(0.6, 1.4, 0.3), Vec3::new(0.55, 1.35, 0.35), Vec3::new(0.6, 1.3, 0.3)]
        .into_iter()
        .enumerate()
    {
        app.world_mut().get_mut::<Transform>(target).expect("target").translation = at;
        app.update();
        let status = app.world().get::<IkStatus>(chain).expect("status").clone();
        assert!(status.problem.is_none() && status.reached, "frame {frame}: {status:?}");
        let now = app.world().get::<GlobalTransform>(pin).expect("pin").translation();
        assert!(now.distance(before) < 1e-4, "frame {frame}: the pin moved by {}", now.distance(before));
    }
}

#[test]
fn root_motion_below_a_controller_that_moves_by_increments_returns_home() {
    // A character controller moves its entity by increments (`translation += v·dt`) every frame;
    // the model's root below it has `IkRootMotion`. IK's offset lives in the model root's local
    // Transform, which the controller never touches: the controller's moves never absorb it, and
    // once the target is easy to reach again the root goes back to its home under the controller.
    let mut app = test_app();
    let controller = app.world_mut().spawn(Transform::default()).id();
    let (hips, _, right) = body(app.world_mut());
    let root =
        app.world_mut().spawn((Transform::default(), IkRootMotion::default(), ChildOf(controller))).id();
    app.world_mut().entity_mut(hips).insert(ChildOf(root));
    app.update();
    let hand = app.world().get::<GlobalTransform>(right).expect("hand").translation();
    // Under the controller, so it walks along; beyond the arm's and spine's reach.
    let target = app
        .world_mut()
        .spawn((
            Transform::from_translation(hand + Vec3::new(0.9, 0.0, 0.0)),
            IkTarget::default(),
            ChildOf(controller),
        ))
        .id();
    let chain = app.world_mut().spawn(IkChain::new(hips, right, target).with_epsilon(1e-4)).id();
    let step = Vec3::new(0.0, 0.0, 0.02);
    // Where the controller's own moves alone put it (summed like the controller sums them).
    let mut walked = Vec3::ZERO;
    let mut walk = |app: &mut App, frames: usize| {
        for _ in 0..frames {
            app.world_mut().get_mut::<Transform>(controller).expect("controller").translation += step;
            walked += step;
            app.update();
        }
        walked
    };
    let walked_far = walk(&mut app, 20);
    let status = app.world().get::<IkStatus>(chain).expect("status").clone();
    assert!(status.reached && status.problem.is_none(), "far target reached while walking: {status:?}");
    let offset = app.world().get::<Transform>(root).expect("root").translation;
    assert!(offset.length() > 0.1, "the model root moved under the controller: {offset}");
    assert_eq!(
        app.world().get::<Transform>(controller).expect("controller").translation,
        walked_far,
        "IK never writes the controller"
    );
    // The target comes back to where the hand hangs: nothing needs the root away from home.
    app.world_mut().get_mut::<Transform>(target).expect("target").translation = hand;
    let walked_all = walk(&mut app, 40);
    let status = app.world().get::<IkStatus>(chain).expect("status").clone();
    assert!(status.reached, "{status:?}");
    let back = app.world().get::<Transform>(root).expect("root").translation;
    println!(
        "model root offset under the controller: {offset} while reaching far, {back} after 40 frames near"
    );
    // Measured 12 mm (from 0.41 m): what is left when the way home stops keeping solves going.
    assert!(back.length() < 2e-2, "the model root went back home under the controller: {back}");
    assert_eq!(
        app.world().get::<Transform>(controller).expect("controller").translation,
        walked_all,
        "the controller's own moves are all that moved it"
    );
}

#[test]
fn chains_map_their_entities_when_copied() {
    // A cloned prefab or a spawned scene maps entity fields marked `#[entities]`: a copied
    // chain must drive the copy's bones, not the original's.
    use bevy::ecs::entity::EntityHashMap;
    let mut world = World::new();
    let [a, b, c, d, e] = core::array::from_fn(|_| world.spawn_empty().id());
    let [a2, b2, c2, d2, e2] = core::array::from_fn(|_| world.spawn_empty().id());
    let mut map = EntityHashMap::default();
    for (from, to) in [(a, a2), (b, b2), (c, c2), (d, d2), (e, e2)] {
        map.insert(from, to);
    }
    let mut chain = IkChain::new(a, b, c).with_pole(d);
    Component::map_entities(&mut chain, &mut map);
    assert_eq!((chain.start, chain.end, chain.target, chain.pole), (a2, b2, c2, Some(d2)));
    let mut by_name = IkChainByName::new(e, "Hips", "Hand", c).with_chain(|chain| chain.with_pole(d));
    Component::map_entities(&mut by_name, &mut map);
    assert_eq!((by_name.character, by_name.target, by_name.chain.pole), (e2, c2, Some(d2)));
}

#[test]
fn the_plugin_runs_without_time() {
    // No `TimePlugin` (a server or a tool solving IK alone): the plugin's systems still run
    // (motion playback, which needs time, does nothing).
    let mut app = App::new();
    app.add_plugins((TaskPoolPlugin::default(), TransformPlugin, IkPlugin::default()));
    app.finish();
    app.cleanup();
    let (hips, _, right) = body(app.world_mut());
    let target = spawn_target(&mut app, Vec3::new(0.5, 1.5, 0.3));
    let chain = app.world_mut().spawn(IkChain::new(hips, right, target)).id();
    app.update();
    let status = app.world().get::<IkStatus>(chain).expect("status");
    assert!(status.reached && status.problem.is_none(), "{status:?}");
}

#[test]
fn a_chain_by_name_finds_bones_spawned_later() {
    // Bones that come a frame or more after the chain (spawned by game code, or a scene with no
    // load tracking): reported once as unknown, then found when the hierarchy changes.
    let mut app = test_app();
    let character = app.world_mut().spawn(Transform::default()).id();
    let target = spawn_target(&mut app, Vec3::new(0.5, 1.5, 0.3));
    let chain = app.world_mut().spawn(IkChainByName::new(character, "Hips", "RightHand", target)).id();
    let mut reports = 0;
    for _ in 0..3 {
        app.update();
        reports += take_reports(&mut app, chain);
    }
    let status = app.world().get::<IkStatus>(chain).expect("status").clone();
    assert!(matches!(status.problem, Some(IkProblem::UnknownBoneName { .. })), "{status:?}");
    assert_eq!(reports, 1, "reported once while waiting");
    let (hips, _, right) = body(app.world_mut());
    app.world_mut().entity_mut(hips).insert((Name::new("mixamorig:Hips"), ChildOf(character)));
    app.world_mut().entity_mut(right).insert(Name::new("RightHand"));
    app.update();
    app.update();
    let made = app.world().get::<IkChain>(chain).expect("the chain was made once the bones came");
    assert_eq!((made.start, made.end), (hips, right), "found by name (the first after a namespace prefix)");
    let status = app.world().get::<IkStatus>(chain).expect("status");
    assert!(status.problem.is_none() && status.reached, "{status:?}");
}

/// [`body`] with its hips and hands named `Hips`, `LeftHand` and `RightHand`, a target at `at`
/// and a chain by name from the hips to the right hand. Returns (chain, target, bones).
fn named_body_chain(app: &mut App, at: Vec3) -> (Entity, Entity, (Entity, Entity, Entity)) {
    let (hips, left, right) = body(app.world_mut());
    for (bone, name) in [(hips, "Hips"), (left, "LeftHand"), (right, "RightHand")] {
        app.world_mut().entity_mut(bone).insert(Name::new(name));
    }
    let target = spawn_target(app, at);
    let chain = app.world_mut().spawn(IkChainByName::new(hips, "Hips", "RightHand", target)).id();
    (chain, target, (hips, left, right))
}

#[test]
fn a_chain_by_name_edited_every_frame_reports_its_problem_once() {
    // A game fading a by-name chain's weight in through its template every frame, while the
    // target is NaN: the chain is looked up again each time, but it is the same chain, so the
    // problem is reported once (it used to be cleared by each lookup and reported again).
    let mut app = test_app();
    let (chain, target, _) = named_body_chain(&mut app, Vec3::new(f32::NAN, 1.4, 0.3));
    let mut reports = 0;
    for frame in 0..6 {
        // Every other frame the same value again: the template is changed, the chain it makes
        // is the one there already.
        let weight = if frame % 2 == 0 { 0.5 + 0.1 * frame as f32 } else { 0.5 + 0.1 * (frame - 1) as f32 };
        app.world_mut().get_mut::<IkChainByName>(chain).expect("by name").chain.weight = weight;
        app.update();
        reports += take_reports(&mut app, chain);
        let status = app.world().get::<IkStatus>(chain).expect("status");
        assert_eq!(status.problem, Some(IkProblem::NonFiniteTarget), "frame {frame}");
    }
    assert_eq!(reports, 1, "reported once");
    // Fixed, it solves.
    app.world_mut().get_mut::<Transform>(target).expect("target").translation.x = 0.4;
    app.update();
    app.update();
    let status = app.world().get::<IkStatus>(chain).expect("status");
    assert!(status.problem.is_none(), "{status:?}");
}

#[test]
fn a_chain_by_name_whose_bone_goes_reports_it_once() {
    // The end bone despawned: looked up by name before the chain is solved without it, so one
    // problem is reported (the missing bone used to be reported by the solve, then the unknown
    // name by the lookup a frame later).
    let mut app = test_app();
    let (chain, target, (_, _, right)) = named_body_chain(&mut app, Vec3::new(0.4, 1.4, 0.3));
    app.update();
    app.update();
    assert_eq!(take_reports(&mut app, chain), 0);
    let elbow = parent(&app, right);
    app.world_mut().entity_mut(right).despawn();
    let mut reports = 0;
    for _ in 0..3 {
        app.update();
        reports += take_reports(&mut app, chain);
    }
    let status = app.world().get::<IkStatus>(chain).expect("status");
    assert_eq!(status.problem, Some(IkProblem::UnknownBoneName { role: ChainRole::End }), "{status:?}");
    assert_eq!(reports, 1, "one problem, reported once");
    // A bone named later (no hierarchy change: the name is all that comes) is found.
    let hand = app
        .world_mut()
        .spawn((Transform::from_xyz(0.28, 0.0, 0.0), Bone::new(Dof::XYZ), ChildOf(elbow)))
        .id();
    app.update();
    app.update();
    assert!(app.world().get::<IkChain>(chain).is_none(), "no bone of that name yet");
    app.world_mut().entity_mut(hand).insert(Name::new("RightHand"));
    app.update();
    app.update();
    let made = app.world().get::<IkChain>(chain).expect("made once the name came");
    assert_eq!(made.end, hand);
    let status = app.world().get::<IkStatus>(chain).expect("status");
    assert!(status.problem.is_none() && status.reached, "{status:?}");
    // Replaced in one frame by a bone of the same name: solved in that frame, nothing reported.
    let elbow = parent(&app, hand);
    app.world_mut().entity_mut(hand).despawn();
    let again = app
        .world_mut()
        .spawn((
            Transform::from_xyz(0.28, 0.0, 0.0),
            Bone::new(Dof::XYZ),
            ChildOf(elbow),
            Name::new("RightHand"),
        ))
        .id();
    app.world_mut().get_mut::<Transform>(target).expect("target").translation.y = 1.3;
    app.update();
    assert_eq!(take_reports(&mut app, chain), 0, "a replacement is no problem");
    assert_eq!(app.world().get::<IkChain>(chain).expect("made").end, again);
    let status = app.world().get::<IkStatus>(chain).expect("status");
    assert!(status.problem.is_none() && status.reached, "solved in the same frame: {status:?}");
}

#[test]
fn a_chain_by_name_keeps_its_target_problem_when_its_bones_change() {
    // The template's end edited to another bone while the target is NaN: the target's problem
    // is the same, so it is not reported again.
    let mut app = test_app();
    let (chain, _, (_, left, _)) = named_body_chain(&mut app, Vec3::new(f32::NAN, 1.4, 0.3));
    app.update();
    app.update();
    assert_eq!(take_reports(&mut app, chain), 1);
    app.world_mut().get_mut::<IkChainByName>(chain).expect("by name").end = "LeftHand".into();
    app.update();
    app.update();
    assert_eq!(app.world().get::<IkChain>(chain).expect("made").end, left, "the new end is taken");
    let status = app.world().get::<IkStatus>(chain).expect("status");
    assert_eq!(status.problem, Some(IkProblem::NonFiniteTarget));
    assert_eq!(take_reports(&mut app, chain), 0, "the same problem, not reported again");
}

#[test]
fn a_chain_by_name_on_a_cyclic_hierarchy_does_not_hang() {
    // Bevy does not rule out a cycle of `ChildOf`s; the name lookup visits each entity once.
    // (Bevy's own transform systems stop on it only with its `multi_threaded` feature, which
    // the dev-dependencies turn on: without it this app would hang in `mark_dirty_trees`.)
    let mut app = test_app();
    let a = app.world_mut().spawn((Transform::default(), Name::new("A"))).id();
    let b = app.world_mut().spawn((Transform::default(), Name::new("B"), ChildOf(a))).id();
    app.world_mut().entity_mut(a).insert(ChildOf(b));
    let target = spawn_target(&mut app, Vec3::ONE);
    let chain = app.world_mut().spawn(IkChainByName::new(a, "A", "Hand", target)).id();
    app.update();
    app.update();
    let status = app.world().get::<IkStatus>(chain).expect("status");
    assert_eq!(status.problem, Some(IkProblem::UnknownBoneName { role: ChainRole::End }), "{status:?}");
}

#[test]
fn a_chain_by_name_follows_its_templates_error_recording() {
    // Turned on in the template, the chain records; turned off again, it stops (a recording
    // the chain itself turned on, as the panel does, is what a rebuild keeps).
    let mut app = test_app();
    let (chain, _, _) = named_body_chain(&mut app, Vec3::new(0.4, 1.4, 0.3));
    app.update();
    let recording = |app: &App| app.world().get::<IkChain>(chain).expect("made").record_errors;
    assert!(!recording(&app), "off by default");
    app.world_mut().get_mut::<IkChainByName>(chain).expect("by name").chain.record_errors = true;
    app.update();
    assert!(recording(&app), "turned on in the template");
    app.world_mut().get_mut::<IkChainByName>(chain).expect("by name").chain.record_errors = false;
    app.update();
    assert!(!recording(&app), "turned off in the template");
    // Turned on on the chain itself, it stays on through a rebuild from an edited template.
    app.world_mut().get_mut::<IkChain>(chain).expect("made").record_errors = true;
    app.world_mut().get_mut::<IkChainByName>(chain).expect("by name").chain.step = 0.9;
    app.update();
    assert!(recording(&app), "the chain's own recording is kept");
    assert_eq!(app.world().get::<IkChain>(chain).expect("made").step, 0.9, "the edit is taken");
}

#[test]
fn reflection_keeps_every_chain_setting() {
    // Inspectors, reflection-based cloning and scene round-trips see the whole chain (the
    // priority was left out of reflection before: a copied planted foot became secondary).
    use bevy::reflect::{FromReflect, PartialReflect};
    let mut world = World::new();
    let [a, b, c] = core::array::from_fn(|_| world.spawn_empty().id());
    let chain = IkChain::new(a, b, c)
        .with_priority(IkPriority::Primary)
        .with_solver(IkSolver::DampedLeastSquares { lambda: 0.2 })
        .with_weight(0.5);
    let copy = IkChain::from_reflect(chain.as_partial_reflect()).expect("a full IkChain");
    assert_eq!(copy, chain);
    assert!(chain.reflect_partial_eq(copy.as_partial_reflect()) == Some(true));
}

#[test]
fn a_scene_saved_before_a_setting_existed_loads_with_its_default() {
    // A scene, prefab or save game written before a chain setting existed (here `restarts`, on
    // an `IkChain` and inside an `IkChainByName`'s template) loads with that setting's default
    // and solves. Without `Default` on the chain types reflection had no way to make one from
    // the fields the file has, and loading the scene panicked.
    let mut app = test_app();
    let (chain, target) = good_chain(&mut app);
    app.world_mut().entity_mut(chain).get_mut::<IkChain>().expect("chain").restarts = 7;
    // A chain reporting a problem is saved too (its status with the rest).
    let (hips, _, right) = body(app.world_mut());
    let bad = app.world_mut().spawn(IkChain::new(hips, right, target).with_weight(f32::NAN)).id();
    app.update();
    let nan_weight = Some(IkProblem::InvalidSettings("weight is NaN"));
    assert_eq!(app.world().get::<IkStatus>(bad).expect("status").problem, nan_weight);
    let by_name = app
        .world_mut()
        .spawn(IkChainByName::new(target, "Hips", "RightHand", target).with_chain(|c| c.with_restarts(5)))
        .id();
    // Chains not filled in yet (an inspector's "add component"): their placeholders stay
    // placeholders through the round trip (a mapper would make up entities for them).
    let unset = app.world_mut().spawn(IkChain::default()).id();
    let unset_by_name = app.world_mut().spawn(IkChainByName::default()).id();
    let saved = save_scene(&app);
    // Written before `restarts` existed: without the two chains' lines (what `IkStatus` reports
    // is another field of that name).
    let setting = |line: &&str| ["restarts: 7,", "restarts: 5,"].contains(&line.trim());
    assert_eq!(saved.lines().filter(setting).count(), 2, "{saved}");
    let old = saved.lines().filter(|line| !setting(line)).collect::<Vec<_>>().join("\n");

    let mut loaded = test_app();
    let map = load_scene(&mut loaded, &old);
    // Every bone comes back as it was saved (its DOF mask written as letters, "XYZ", "Y").
    let mut bones = 0;
    for (&from, &to) in &map {
        let (Some(saved), loaded) = (app.world().get::<Bone>(from), loaded.world().get::<Bone>(to)) else {
            continue;
        };
        assert_eq!(Some(saved), loaded);
        bones += 1;
    }
    assert_eq!(bones, 18, "the two bodies' bones");
    let (chain, by_name) = (map[&chain], map[&by_name]);
    let default = bevy_jacobian_ik::solver::SolveSettings::DEFAULT_RESTARTS;
    let made = loaded.world().get::<IkChain>(chain).expect("the chain is loaded");
    assert_eq!(made.restarts, default, "a setting the file lacks takes its default");
    assert_eq!(made.target, map[&target], "its entities are mapped");
    let template = &loaded.world().get::<IkChainByName>(by_name).expect("the chain by name is loaded").chain;
    assert_eq!(template.restarts, default);
    assert_eq!(loaded.world().get::<IkChain>(map[&unset]), Some(&IkChain::default()));
    assert_eq!(loaded.world().get::<IkChainByName>(map[&unset_by_name]), Some(&IkChainByName::default()));
    for _ in 0..3 {
        loaded.update();
    }
    let status = loaded.world().get::<IkStatus>(chain).expect("status");
    assert!(status.reached && status.problem.is_none(), "the loaded chain solves: {status:?}");
    assert_eq!(loaded.world().get::<IkStatus>(map[&bad]).expect("status").problem, nan_weight);

    // A malformed DOF mask is an error that says what one is, not a panic.
    assert_eq!(old.matches(r#"dof: "Y","#).count(), 4, "the elbows");
    let bad = old.replacen(r#"dof: "Y","#, r#"dof: "YY","#, 1);
    let Err(error) = read_scene(&loaded, &bad) else { panic!("a DOF mask with an axis twice is read") };
    assert!(error.to_string().contains(r#"the letters of the free angles, each at most once"#), "{error}");
}

#[test]
fn a_chain_made_by_default_is_reported_until_its_entities_are_set() {
    // What an inspector's "add component" inserts: placeholders, reported once, then solved
    // once the game (or the inspector) fills them in.
    let mut app = test_app();
    let (good, good_target) = good_chain(&mut app);
    let bad = app.world_mut().spawn(IkChain::default()).id();
    let by_name = app.world_mut().spawn(IkChainByName::default()).id();
    let mut reports = [0, 0];
    for _ in 0..4 {
        app.update();
        let messages = app.world().resource::<Messages<IkProblemReported>>();
        for m in messages.get_cursor().read(messages) {
            reports[0] += usize::from(m.chain == bad);
            reports[1] += usize::from(m.chain == by_name);
        }
        app.world_mut().resource_mut::<Messages<IkProblemReported>>().clear();
        for (entity, role) in [(bad, ChainRole::Start), (by_name, ChainRole::Character)] {
            let status = app.world().get::<IkStatus>(entity).expect("status");
            assert_eq!(status.problem, Some(IkProblem::MissingEntity { entity: Entity::PLACEHOLDER, role }));
        }
        assert!(app.world().get::<IkStatus>(good).expect("status").reached);
    }
    assert_eq!(reports, [1, 1], "one report each, not one per frame");
    // The warning says what is wrong: not an entity that is gone, one never set.
    let problem = app.world().get::<IkStatus>(bad).expect("status").problem.expect("reported");
    assert_eq!(problem.to_string(), "the chain's start entity is not set (it is Entity::PLACEHOLDER)");
    let (hips, _, right) = body(app.world_mut());
    let target = spawn_target(&mut app, Vec3::new(0.4, 1.4, 0.3));
    let _ = good_target;
    *app.world_mut().get_mut::<IkChain>(bad).expect("chain") =
        IkChain { start: hips, end: right, target, ..default() };
    app.update();
    app.update();
    let status = app.world().get::<IkStatus>(bad).expect("status");
    assert!(status.reached && status.problem.is_none(), "{status:?}");
}

#[test]
fn components_can_be_written_as_struct_literals() {
    // Every field of the public components is public configuration (the plugin's bookkeeping
    // lives in private components they require), so the usual Bevy idiom compiles and works.
    let mut app = test_app();
    let root = app.world_mut().spawn((Transform::default(), IkRootMotion { return_weight: 0.2 })).id();
    let shoulder = app
        .world_mut()
        .spawn((
            Transform::from_xyz(0.0, 1.5, 0.0),
            Bone { dof: Dof::XYZ, stiffness: Vec3::splat(2.0), ..default() },
            ChildOf(root),
        ))
        .id();
    let elbow = app
        .world_mut()
        .spawn((
            Transform::from_xyz(0.3, 0.0, 0.0),
            Bone { dof: Dof::Y, min: Vec3::splat(-2.5), max: Vec3::splat(0.0), ..default() },
            Name::new("Elbow"),
            ChildOf(shoulder),
        ))
        .id();
    let hand =
        app.world_mut().spawn((Transform::from_xyz(0.3, 0.0, 0.0), Name::new("Hand"), ChildOf(elbow))).id();
    let target = spawn_target(&mut app, Vec3::new(0.35, 1.7, 0.2));
    let chain = app
        .world_mut()
        .spawn(IkChainByName {
            character: root,
            start: "Elbow".into(),
            end: "Hand".into(),
            target,
            chain: IkChain { start: shoulder, end: hand, target, ..IkChain::new(shoulder, hand, target) },
        })
        .id();
    for _ in 0..3 {
        app.update();
    }
    let made = app.world().get::<IkChain>(chain).expect("made from the names");
    assert_eq!((made.start, made.end), (elbow, hand));
    let status = app.world().get::<IkStatus>(chain).expect("status");
    assert!(status.problem.is_none(), "{status:?}");
    assert!(bones_within_limits(app.world_mut()), "limits");
}

#[test]
fn more_bad_input_is_reported_once() {
    // A start that does not exist (despawned), a zero rest rotation, and a NaN look-at axis:
    // each reported on the chain with one report, the other chain solving on.
    let mut app = test_app();
    let (good, good_target) = good_chain(&mut app);
    let (hips, _, right) = body(app.world_mut());
    let target = spawn_target(&mut app, Vec3::new(0.4, 1.4, 0.3));
    let gone = app.world_mut().spawn(Transform::default()).id();
    app.world_mut().despawn(gone);
    let bad = app.world_mut().spawn(IkChain::new(gone, right, target)).id();
    let _ = hips;
    expect_problem(app, bad, good, good_target, &[], |p| {
        matches!(p, IkProblem::MissingEntity { role: ChainRole::Start, .. })
    });

    expect_bad_shoulder(Bone::new(Dof::XYZ).with_rest(Quat::from_xyzw(0.0, 0.0, 0.0, 0.0)));

    let mut app = test_app();
    let (good, good_target) = good_chain(&mut app);
    let (hips, _, right) = body(app.world_mut());
    let target = spawn_target(&mut app, Vec3::new(0.4, 1.4, 0.3));
    let bad = app
        .world_mut()
        .spawn(IkChain::new(hips, right, target).with_look_at(Vec3::new(f32::NAN, 0.0, 1.0)))
        .id();
    expect_problem(app, bad, good, good_target, &[], |p| matches!(p, IkProblem::InvalidSettings(_)));
}

#[test]
fn a_chain_by_name_follows_its_character_going_and_coming_back() {
    // The `IkChainByName` on an entity of its own outlives its character. Disabled or
    // despawned, the character is reported missing once (the chain made for it is removed, so
    // its missing bones are not reported too, frame after frame, while some hierarchy keeps
    // changing); enabled again, the chain is made again.
    let mut app = test_app();
    let character = app.world_mut().spawn(Transform::default()).id();
    let (hips, _, right) = body(app.world_mut());
    app.world_mut().entity_mut(hips).insert((Name::new("Hips"), ChildOf(character)));
    app.world_mut().entity_mut(right).insert(Name::new("RightHand"));
    let target = spawn_target(&mut app, Vec3::new(0.4, 1.4, 0.3));
    let chain = app.world_mut().spawn(IkChainByName::new(character, "Hips", "RightHand", target)).id();
    let elsewhere = app.world_mut().spawn(Transform::default()).id();
    let made = |app: &App| app.world().get::<IkChain>(chain).map(|c| (c.start, c.end));
    app.update();
    app.update();
    assert_eq!(made(&app), Some((hips, right)));
    assert!(app.world().get::<IkStatus>(chain).expect("status").problem.is_none());
    assert_eq!(take_reports(&mut app, chain), 0);

    for leave in ["disabled", "despawned"] {
        if leave == "disabled" {
            app.world_mut().entity_mut(character).insert(bevy::ecs::entity_disabling::Disabled);
        } else {
            app.world_mut().entity_mut(character).despawn();
        }
        let mut reports = 0;
        for frame in 0..5 {
            // Some other hierarchy changes every frame (a lookup is made on each change).
            app.world_mut().spawn((Transform::default(), ChildOf(elsewhere)));
            app.update();
            reports += take_reports(&mut app, chain);
            let status = app.world().get::<IkStatus>(chain).expect("status");
            assert_eq!(
                status.problem,
                Some(IkProblem::MissingEntity { entity: character, role: ChainRole::Character }),
                "{leave}, frame {frame}"
            );
            assert_eq!(made(&app), None, "{leave}: the chain made for the character is removed");
            assert!(
                !status.reached && status.iterations == 0 && status.errors.is_empty(),
                "{leave}: {status:?}"
            );
            assert!(all_transforms_finite(app.world_mut()));
        }
        assert_eq!(reports, 1, "{leave}: one report, not one per frame");
        if leave == "disabled" {
            app.world_mut().entity_mut(character).remove::<bevy::ecs::entity_disabling::Disabled>();
            app.update();
            app.update();
            assert_eq!(made(&app), Some((hips, right)), "made again once the character is enabled");
            let status = app.world().get::<IkStatus>(chain).expect("status");
            assert!(status.problem.is_none() && status.reached, "{status:?}");
            assert_eq!(take_reports(&mut app, chain), 0);
        }
    }
}

/// A hips-to-right-hand chain, next to a good chain, whose target or hips `spoil` gives a bad
/// setting: reported as an invalid setting that names `what`.
fn expect_invalid_setting(what: &str, spoil: impl FnOnce(&mut World, Entity, Entity)) {
    let mut app = test_app();
    let (good, good_target) = good_chain(&mut app);
    let (hips, _, right) = body(app.world_mut());
    let target = spawn_target(&mut app, Vec3::new(0.4, 1.4, 0.3));
    spoil(app.world_mut(), hips, target);
    let bad = app.world_mut().spawn(IkChain::new(hips, right, target)).id();
    expect_problem(
        app,
        bad,
        good,
        good_target,
        &[],
        |p| matches!(p, IkProblem::InvalidSettings(said) if said.contains(what)),
    );
}

#[test]
fn bad_orientation_and_return_weights_are_reported() {
    // A NaN or negative `IkTarget::rotation_weight`, or `IkRootMotion::return_weight`, is an
    // invalid setting, not a silent 0 (a position-only solve, a root that never goes home).
    for weight in [f32::NAN, -1.0, f32::INFINITY] {
        expect_invalid_setting("rotation_weight", |world, _, target| {
            world.entity_mut(target).insert(IkTarget::POSITION.with_rotation_weight(weight));
        });
        expect_invalid_setting("return_weight", |world, hips, _| {
            world.entity_mut(hips).insert(IkRootMotion::default().with_return_weight(weight));
        });
    }
}

/// The solver tests' limited arm (shoulder 3, elbow 1, wrist 3, human-like limits) with its
/// shoulder at `origin`: its shoulder, elbow and wrist.
fn spawn_limited_arm(world: &mut World, origin: Vec3) -> [Entity; 3] {
    let d = f32::to_radians;
    let shoulder = world
        .spawn((
            Transform::from_translation(origin),
            Bone::new(Dof::XYZ)
                .with_limits(Vec3::new(d(-90.0), d(-60.0), d(-30.0)), Vec3::new(d(90.0), d(60.0), d(120.0))),
        ))
        .id();
    let elbow = world
        .spawn((
            Transform::from_xyz(0.3, 0.0, 0.0),
            Bone::new(Dof::Y).with_limits(Vec3::new(0.0, d(-150.0), 0.0), Vec3::ZERO),
            ChildOf(shoulder),
        ))
        .id();
    let wrist = world
        .spawn((
            Transform::from_xyz(0.25, 0.0, 0.0),
            Bone::new(Dof::XYZ).with_limits(Vec3::splat(d(-40.0)), Vec3::splat(d(40.0))),
            ChildOf(elbow),
        ))
        .id();
    [shoulder, elbow, wrist]
}

#[test]
fn a_blocked_chain_in_a_still_scene_stops_solving_once_its_pose_repeats() {
    // A limited arm (shoulder 3, elbow 1, wrist 3, as in the solver's tests) and a target within
    // its reach that its limits keep it from. With restarts every solve spends `max_iterations`
    // (100) on them. In a scene that stands still a solve that leaves the pose as it found it
    // would do so again next frame (the solver is deterministic): from then on the chain is not
    // solved, and its status repeats that solve's with 0 iterations, until something changes
    // (here the target, moved 1 cm at frame 5). `IkChain::restarts` 0 is the other arm.
    let mut app = test_app();
    let mut arm = |origin: Vec3, restarts: Option<u32>| {
        let world = app.world_mut();
        let [shoulder, elbow, wrist] = spawn_limited_arm(world, origin);
        let target = world
            .spawn((Transform::from_translation(origin + Vec3::new(0.1, -0.3, -0.3)), IkTarget::default()))
            .id();
        let chain = IkChain::new(shoulder, wrist, target).with_effector_offset(Vec3::X * 0.08);
        let chain = match restarts {
            Some(n) => chain.with_restarts(n),
            None => chain,
        };
        (world.spawn(chain).id(), target, [shoulder, elbow, wrist])
    };
    let ((with, target, bones), (without, _, _)) =
        (arm(Vec3::ZERO, None), arm(Vec3::new(3.0, 0.0, 0.0), Some(0)));
    track_changed_bones(&mut app);
    let mut frames = Vec::new();
    for frame in 0..9 {
        if frame == 5 {
            app.world_mut().get_mut::<Transform>(target).expect("target").translation.x += 0.01;
        }
        app.update();
        let status = |chain: Entity| app.world().get::<IkStatus>(chain).expect("status").clone();
        let pose = bones.map(|b| app.world().get::<Transform>(b).expect("bone").rotation);
        frames.push((status(with), status(without), pose, changed_bones(&app)));
    }
    let per_frame: Vec<_> =
        frames.iter().map(|(a, b, _, changed)| (a.iterations, a.restarts, b.iterations, *changed)).collect();
    println!(
        "a blocked arm standing still, per frame (iterations, restarts; iterations without restarts; bones changed): {per_frame:?}"
    );
    let max = bevy_jacobian_ik::solver::SolveSettings::DEFAULT_MAX_ITERATIONS;
    let stall = bevy_jacobian_ik::solver::SolveSettings::DEFAULT_STALL_ITERATIONS;
    for (frame, (a, b, pose, changed)) in frames.iter().enumerate() {
        assert!(!a.reached && !b.reached && a.problem.is_none(), "{a:?} {b:?}");
        assert!(b.iterations <= 2 * stall && b.restarts == 0, "no restarts: {b:?}");
        let (last_a, last_b, last_pose, _) = if frame > 0 { &frames[frame - 1] } else { &frames[0] };
        match frame {
            // A new problem (the first frame, the target moved): the restarts, and the next
            // frames from that result again until one leaves it as it is.
            0..=2 | 5 | 6 => {
                assert!(a.iterations == max && a.restarts > 0 && !a.repeated, "frame {frame}: solved: {a:?}");
            }
            // Then nothing to do: the same status and pose, bit for bit.
            _ => {
                assert!(a.iterations == 0 && a.restarts == 0 && a.repeated, "frame {frame}: {a:?}");
                assert_eq!(
                    (a.error.to_bits(), a.stop),
                    (last_a.error.to_bits(), last_a.stop),
                    "frame {frame}"
                );
                assert_eq!(pose, last_pose, "frame {frame}");
            }
        }
        // The arm without restarts settles too (a dozen iterations a frame until then), and
        // once both repeat no bone is written.
        if frame >= 4 {
            assert!(b.iterations == 0 && b.error.to_bits() == last_b.error.to_bits(), "frame {frame}: {b:?}");
        }
        if matches!(frame, 4 | 7 | 8) {
            assert_eq!(*changed, 0, "frame {frame}: no bone written");
        }
    }
    // The restarts are for nothing here: the same error as without, within 0.1 mm (epsilon
    // 0.63 mm).
    let (a, b, _, _) = &frames[4];
    assert!((a.error - b.error).abs() < 1e-4, "{a:?} {b:?}");
}

#[test]
fn an_animated_arm_its_limits_keep_from_its_target_holds_its_pose() {
    // The limited arm of the test above under an animation that sets every bone back to its
    // rest pose each frame, following a target along a circle its limits keep it from most of
    // the way. Each frame starts from the animated pose; the chain's first restart starts from
    // last frame's result (`Chain::previous`, from `Bone::angles`), so a frame that misses keeps
    // the pose the last one had instead of jumping to another that misses by as much: 6 jumps
    // of over 0.1 rad and 177 frames missed, where without the previous pose it was 13 and 212
    // (without restarts 3 and 313).
    // Four such arms side by side (moved, not turned), which the plugin solves together in the
    // SIMD lanes of a batch: each follows its own target the same way.
    let run = |restarts: u32| -> (u32, u32) {
        let mut app = test_app();
        let world = app.world_mut();
        let arms: Vec<_> = (0..4)
            .map(|k| {
                let origin = Vec3::new(3.0 * k as f32, 0.0, 0.0);
                let bones = spawn_limited_arm(world, origin);
                let target = world.spawn((Transform::default(), IkTarget::default())).id();
                let chain = world
                    .spawn(
                        IkChain::new(bones[0], bones[2], target)
                            .with_effector_offset(Vec3::X * 0.08)
                            .with_restarts(restarts),
                    )
                    .id();
                (origin, bones, target, chain)
            })
            .collect();
        // The animation: every bone at its rest rotation, every frame, before IK.
        app.add_systems(Update, |mut bones: Query<&mut Transform, With<Bone>>| {
            for mut transform in &mut bones {
                transform.rotation = Quat::IDENTITY;
            }
        });
        let mut counts = [(0, 0); 4];
        let mut before: [Option<(Vec<Vec3>, bool)>; 4] = Default::default();
        let frames = 600;
        for f in 0..frames {
            let t = f as f32 / frames as f32 * core::f32::consts::TAU;
            for &(origin, _, target, _) in &arms {
                app.world_mut().get_mut::<Transform>(target).expect("target").translation =
                    origin + Vec3::new(0.15 * (3.0 * t).sin(), 0.45 * t.cos(), 0.45 * t.sin());
            }
            app.update();
            for (k, (_, bones, _, chain)) in arms.iter().enumerate() {
                let reached = app.world().get::<IkStatus>(*chain).expect("status").reached;
                let angles: Vec<Vec3> =
                    bones.iter().map(|&b| app.world().get::<Bone>(b).expect("bone").angles).collect();
                let (missed, pops) = &mut counts[k];
                if let Some((last, last_reached)) = &before[k] {
                    let jump = angles
                        .iter()
                        .zip(last)
                        .map(|(a, b)| (*a - *b).abs().max_element())
                        .fold(0.0, f32::max);
                    *pops += u32::from(jump > 0.1 && !reached && !last_reached);
                }
                *missed += u32::from(!reached);
                before[k] = Some((angles, reached));
            }
        }
        assert!(counts.iter().all(|&c| c == counts[0]), "every arm alike: {counts:?}");
        counts[0]
    };
    let (missed, pops) = run(bevy_jacobian_ik::solver::SolveSettings::DEFAULT_RESTARTS);
    let (missed_alone, pops_alone) = run(0);
    println!(
        "an animated blocked arm: missed {missed} of 600 frames, pops {pops} (without restarts {missed_alone}, {pops_alone})"
    );
    assert!(missed + 40 < missed_alone, "restarts help: {missed} vs {missed_alone}");
    // (Without the previous pose: 13 pops, 212 frames missed.)
    assert!(pops <= 9 && missed <= 195, "{pops} pops, {missed} frames missed");
}

/// Before its first solve a chain's status is the default (not reached, an infinite error, no
/// stop, no problem). A chain turned off (weight 0) leaves its bones where IK put them;
/// `Bone::reset_to_rest` takes them back, and they stay there.
#[test]
fn a_chain_turned_off_keeps_its_pose_until_its_bones_are_reset_to_rest() {
    use bevy::ecs::system::RunSystemOnce;
    let mut app = test_app();
    let (hips, _, right) = body(app.world_mut());
    let target = spawn_target(&mut app, Vec3::new(0.45, 1.25, 0.3));
    let chain = app.world_mut().spawn(IkChain::new(hips, right, target)).id();
    let status = app.world().get::<IkStatus>(chain).expect("required").clone();
    assert!(!status.reached && status.error == f32::INFINITY, "{status:?}");
    assert!(status.stop.is_none() && status.problem.is_none(), "{status:?}");
    // The rest is captured by the plugin's first frame: before it there is nothing to go back to.
    let reset_all = |app: &mut App| {
        app.world_mut()
            .run_system_once(|mut bones: Query<(&mut Bone, &mut Transform)>| {
                bones
                    .iter_mut()
                    .map(|(mut bone, mut transform)| bone.reset_to_rest(&mut transform))
                    .collect::<Vec<bool>>()
            })
            .expect("runs")
    };
    let reset: Vec<bool> = reset_all(&mut app);
    assert!(!reset.is_empty() && reset.iter().all(|r| !r), "no rest captured yet: {reset:?}");
    app.update();
    assert!(app.world().get::<IkStatus>(chain).expect("required").reached);
    let poses = |app: &mut App| {
        let mut q = app.world_mut().query::<(Entity, &Bone, &Transform)>();
        let mut poses: Vec<(Entity, Quat, Quat)> =
            q.iter(app.world()).map(|(e, b, t)| (e, b.rest.expect("captured"), t.rotation)).collect();
        poses.sort_by_key(|p| p.0);
        poses
    };
    let solved = poses(&mut app);
    assert!(solved.iter().any(|(_, rest, now)| rest.angle_between(*now) > 0.05), "IK moved the bones");
    app.world_mut().get_mut::<IkChain>(chain).expect("spawned").weight = 0.0;
    app.update();
    app.update();
    assert_eq!(poses(&mut app), solved, "turned off, the chain leaves its pose");
    let reset: Vec<bool> = reset_all(&mut app);
    assert!(reset.iter().all(|&r| r), "{reset:?}");
    app.update();
    app.update();
    for (e, rest, now) in poses(&mut app) {
        assert_eq!(now, rest.normalize(), "bone {e} back at its rest");
    }
    let status = app.world().get::<IkStatus>(chain).expect("required");
    assert!(!status.reached && status.error > 0.1, "measured at rest: {status:?}");
}

/// A chain by name finds its bones in other naming conventions by body part and side when no
/// bone has the name itself: the bundled humanoid's `"RightUpperArm"` and `"RightHand"` on a Mixamo,
/// a VRM and a Blender skeleton; a part that two bones could be is not guessed.
#[test]
fn a_chain_by_name_finds_the_same_body_part_in_other_naming_conventions() {
    let mut app = test_app();
    let mut cases = Vec::new();
    let conventions = [
        [
            "mixamorig:Hips",
            "mixamorig:RightShoulder",
            "mixamorig:RightArm",
            "mixamorig:RightForeArm",
            "mixamorig:RightHand",
        ],
        ["hips", "rightShoulder", "rightUpperArm", "rightLowerArm", "rightHand"],
        ["pelvis", "shoulder.R", "upper_arm.R", "forearm.R", "hand.R"],
        // Two bones that are the right hand (as CMU's rwrist and rhand): not guessed.
        ["root", "rclavicle", "rhumerus", "rwrist", "rhand"],
    ];
    for (k, names) in conventions.iter().enumerate() {
        let origin = Vec3::new(3.0 * k as f32, 0.0, 0.0);
        let mut parent =
            app.world_mut().spawn((Transform::from_translation(origin), Name::new(names[0]))).id();
        let character = parent;
        let mut bones = vec![parent];
        for (i, name) in names.iter().enumerate().skip(1) {
            let at = [
                Vec3::ZERO,
                Vec3::new(-0.15, 1.4, 0.0),
                Vec3::new(-0.05, 0.0, 0.0),
                Vec3::new(-0.3, 0.0, 0.0),
                Vec3::new(-0.28, 0.0, 0.0),
            ][i];
            parent = app
                .world_mut()
                .spawn((
                    Transform::from_translation(at),
                    Bone::new(Dof::XYZ),
                    Name::new(*name),
                    ChildOf(parent),
                ))
                .id();
            bones.push(parent);
        }
        if k == 2 {
            // A socket named like the hand, without a `Bone`: the bone is the one found.
            app.world_mut().spawn((Transform::default(), Name::new("hand.R.socket"), ChildOf(parent)));
        }
        let target = spawn_target(&mut app, origin + Vec3::new(-0.45, 1.55, 0.25));
        let chain =
            app.world_mut().spawn(IkChainByName::new(character, "RightUpperArm", "RightHand", target)).id();
        cases.push((chain, bones));
    }
    app.update();
    app.update();
    for (k, (chain, bones)) in cases.iter().enumerate().take(3) {
        let made = app.world().get::<IkChain>(*chain).expect("made");
        assert_eq!((made.start, made.end), (bones[2], bones[4]), "convention {k}");
        let status = app.world().get::<IkStatus>(*chain).expect("status");
        assert!(status.problem.is_none() && status.reached, "convention {k}: {status:?}");
    }
    let (ambiguous, _) = &cases[3];
    assert!(app.world().get::<IkChain>(*ambiguous).is_none(), "no chain made for an ambiguous part");
    let status = app.world().get::<IkStatus>(*ambiguous).expect("status");
    assert_eq!(status.problem, Some(IkProblem::UnknownBoneName { role: ChainRole::End }));
}
