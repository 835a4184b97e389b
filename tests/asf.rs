//! Acclaim ASF/AMC: parsing, error messages, spawning with the file's limits, forward
//! kinematics against an independent computation, IK within the file's limits, AMC playback
//! under IK, and fuzzing of the parsers with mutated real files.
//!
//! The repo's own sample pair (`assets/mocap/`) is always used; the CMU backflip files in
//! `../shared/assets/cmu-asf-amc` are used when present.

mod common;

#[path = "../examples/support/mocap_sample.rs"]
mod mocap_sample;

use std::sync::Arc;

use bevy::math::Mat3;
use bevy::prelude::*;
use bevy_jacobian_ik::asf::{
    AmcMotion, AmcPlayback, AsfError, AsfJoint, AsfSkeleton, AsfSkeletonRoot, AsfSpawnSettings,
    spawn_asf_skeleton,
};
use bevy_jacobian_ik::prelude::*;
use common::{Rng, all_transforms_finite, load_scene, reaches_fk_targets, save_scene, test_app};
use proptest::prelude::*;

fn repo_file(name: &str) -> String {
    let path = common::repo_dir::repo_dir().join("assets/mocap").join(name);
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The CMU backflip pair, if `../shared/assets` is present.
fn cmu_files() -> Option<(String, String)> {
    let dir = common::repo_dir::repo_dir().join("../shared/assets/cmu-asf-amc");
    match (
        std::fs::read_to_string(dir.join("backflip.asf")),
        std::fs::read_to_string(dir.join("backflip.amc")),
    ) {
        (Ok(asf), Ok(amc)) => Some((asf, amc)),
        _ => {
            println!(
                "skipped: ../shared/assets/cmu-asf-amc/backflip.asf not found (the CMU files are optional)"
            );
            None
        }
    }
}

fn sample() -> (AsfSkeleton, AmcMotion) {
    let skeleton = AsfSkeleton::parse(&repo_file("sample.asf")).expect("the sample skeleton parses");
    let motion = AmcMotion::parse(&repo_file("wave.amc"), &skeleton).expect("the sample motion parses");
    (skeleton, motion)
}

#[test]
fn committed_sample_files_are_what_the_generator_writes() {
    assert!(
        repo_file("sample.asf") == mocap_sample::asf(),
        "assets/mocap/sample.asf is stale: run `cargo run --example generate_mocap`"
    );
    assert!(
        repo_file("wave.amc") == mocap_sample::amc(),
        "assets/mocap/wave.amc is stale: run `cargo run --example generate_mocap`"
    );
}

#[test]
fn sample_skeleton_has_every_field() {
    let (skeleton, motion) = sample();
    assert_eq!(skeleton.version.as_deref(), Some("1.10"));
    assert_eq!(skeleton.name.as_deref(), Some("bevy_jacobian_ik_sample"));
    assert!((skeleton.units.length - 0.45).abs() < 1e-6);
    assert!(skeleton.documentation.contains("A small humanoid"));
    let expected = mocap_sample::bones();
    assert_eq!(skeleton.bones().len(), expected.len());
    for (bone, want) in skeleton.bones().iter().zip(&expected) {
        assert_eq!(bone.name, want.name);
        let parent = bone.parent.map_or("root", |p| skeleton.bones()[p].name.as_str());
        assert_eq!(parent, want.parent, "parent of {}", bone.name);
        assert!(bone.direction.distance(Vec3::from(want.direction).normalize()) < 1e-5, "{}", bone.name);
        assert!((bone.length * skeleton.meters_per_unit() - want.length).abs() < 1e-5, "{}", bone.name);
        assert_eq!(bone.dof.len(), want.dof.len(), "{}", bone.name);
        for (k, (_, lo, hi)) in want.dof.iter().enumerate() {
            assert!(
                (bone.limits[k].0 - lo.to_radians()).abs() < 1e-6
                    && (bone.limits[k].1 - hi.to_radians()).abs() < 1e-6
            );
        }
    }
    assert_eq!(motion.frames().len(), 240);
    assert!(motion.fully_specified);
    assert_eq!(motion.frames()[0].number, 1);
    assert_eq!(motion.frames()[0].root.len(), 6);
}

#[test]
fn cmu_backflip_parses() {
    let Some((asf, amc)) = cmu_files() else { return };
    let skeleton = AsfSkeleton::parse(&asf).expect("backflip.asf parses");
    assert_eq!(skeleton.bones().len(), 30, "the CMU skeleton has 30 bones");
    let lfemur = skeleton.bone("lfemur").expect("lfemur");
    assert_eq!(lfemur.limits.len(), 3);
    assert!((lfemur.limits[0].0 - (-160f32).to_radians()).abs() < 1e-6);
    let motion = AmcMotion::parse(&amc, &skeleton).expect("backflip.amc parses");
    assert!(motion.frames().len() > 100, "{} frames", motion.frames().len());
    // Every bone with channels has values in every frame of a fully specified file.
    for frame in motion.frames() {
        for (i, bone) in skeleton.bones().iter().enumerate() {
            assert_eq!(frame.bone(i).len(), bone.dof.len(), "frame {} bone {}", frame.number, bone.name);
        }
    }
}

/// An ASF with a body that a test fills in: one bone `b` with 3 rotation channels.
fn asf_with(bonedata: &str, hierarchy: &str) -> String {
    format!(
        ":version 1.10\n:units\n  length 1\n  angle deg\n:root\n  order TX TY TZ RX RY RZ\n  axis XYZ\n  position 0 0 0\n  orientation 0 0 0\n:bonedata\n{bonedata}:hierarchy\n  begin\n{hierarchy}  end\n"
    )
}

const BONE_B: &str = "  begin\n    id 1\n    name b\n    direction 1 0 0\n    length 2\n    axis 0 0 0 XYZ\n    dof rx ry rz\n    limits (-10 10)\n           (-20 20)\n           (-30 30)\n  end\n";

#[test]
fn documentation_may_start_on_its_keyword_line() {
    // `:documentation Example skeleton` is documentation text, not an unknown section.
    let text = asf_with(BONE_B, "    root b\n")
        .replace(":units", ":documentation Example skeleton\n  from a test\n:units");
    let parsed = AsfSkeleton::parse(&text).unwrap_or_else(|e| panic!("{e}\n{text}"));
    assert_eq!(parsed.documentation, "Example skeleton\nfrom a test");
    assert_eq!(parsed.bones().len(), 1);
    // A word that only starts like the keyword is still not one.
    let other = asf_with(BONE_B, "    root b\n").replace(":units", ":documentations\n:units");
    assert!(
        AsfSkeleton::parse(&other).is_ok_and(|s| s.skipped_sections.iter().any(|n| n == ":documentations"))
    );
}

#[test]
fn parentheses_and_commas_are_whitespace() {
    // The Acclaim spec reads commas and parentheses as whitespace: limits without them, a
    // direction in them with commas, and AMC values with commas are the same file.
    let ok = asf_with(BONE_B, "    root b\n");
    let reference = AsfSkeleton::parse(&ok).expect("the base case parses");
    let variants = [
        ok.replace(
            "    limits (-10 10)\n           (-20 20)\n           (-30 30)\n",
            "    limits -10 10\n -20 20 -30 30\n",
        ),
        ok.replace("(-20 20)", "(-20, 20)"),
        ok.replace("direction 1 0 0", "direction (1, 0, 0)"),
        ok.replace("direction 1 0 0", "direction 1,0,0"),
    ];
    for text in variants {
        let parsed = AsfSkeleton::parse(&text).unwrap_or_else(|e| panic!("{e}\n{text}"));
        assert_eq!(parsed.bones(), reference.bones(), "{text}");
    }
    let amc = ":FULLY-SPECIFIED\n:DEGREES\n1\nroot 1 2 3 4 5 6\nb 10 -5 7\n";
    let with_commas = ":FULLY-SPECIFIED\n:DEGREES\n1\nroot 1, 2, 3, 4, 5, 6\nb 10,-5,7\n";
    let (a, b) = (
        AmcMotion::parse(amc, &reference).expect("the AMC parses"),
        AmcMotion::parse(with_commas, &reference).expect("with commas"),
    );
    assert_eq!(a.frames(), b.frames(), "commas are whitespace in an AMC line");
}

#[test]
fn errors_name_the_line_and_what_was_expected() {
    let ok = asf_with(BONE_B, "    root b\n");
    AsfSkeleton::parse(&ok).expect("the base case parses");
    let cases: Vec<(String, &str)> = vec![
        (ok.replace("           (-30 30)\n", ""), "line 18: expected 3 values after `limits`, found 2"),
        (
            ok.replace("direction 1 0 0", "direction 1 0"),
            "line 14: expected 3 values after `direction`, found 2",
        ),
        (ok.replace("length 2", "length two"), "line 15: expected a number after `length`, found `two`"),
        (ok.replace("length 2", "length 1e40"), "line 15: `1e40` after `length` is not a finite number"),
        // A limit too large for f32 is an error, not an unlimited side (only `inf` is one).
        (ok.replace("(-20 20)", "(-20 1e39)"), "line 19: `1e39` after `limits` is not a finite number"),
        (ok.replace("(-20 20)", "(20 -20)"), "line 19: limit min 20 is greater than max -20"),
        (ok.replace("(-20 20)", "(inf inf)"), "line 19: limit (inf inf) leaves no finite value"),
        (ok.replace("(-20 20)", "(-inf -inf)"), "line 19: limit (-inf -inf) leaves no finite value"),
        (
            ok.replace("dof rx ry rz", "dof rx ry rw"),
            "line 17: expected a channel (rx ry rz tx ty tz l) after `dof`, found `rw`",
        ),
        (ok.replace("    root b\n", "    root c\n"), "line 24: unknown bone `c` in `:hierarchy`"),
        (
            ok.replace("  end\n:hierarchy", ":hierarchy"),
            "line 21: expected a bone field (id, name, direction, length, axis, dof, limits) or `end`, found `:hierarchy`",
        ),
        (ok[..ok.find(":hierarchy").expect("hierarchy")].to_owned(), "the file has no `:hierarchy` section"),
        (
            ok.replace("axis XYZ", "axis XYQ"),
            "line 7: expected an axis order such as `XYZ` after `axis`, found `XYQ`",
        ),
        (
            ok.replace("order TX TY TZ RX RY RZ", "order TX TY TZ RX RY RZ L"),
            "line 6: `L` is not a root channel (TX TY TZ RX RY RZ)",
        ),
        // A missing value: the line is the one of what came instead.
        (
            ok.replace(":version 1.10\n", ":version\n:name VICON\n"),
            "line 2: expected a value after `:version`, found `:name`",
        ),
        // A second `dof` would put the limits given on other channels.
        (
            ok.replace("           (-30 30)\n", "           (-30 30)\n    dof rz ry rx\n"),
            "line 21: a second `dof` line in one bone",
        ),
    ];
    for (text, expected) in cases {
        let error: AsfError = AsfSkeleton::parse(&text).expect_err(expected);
        assert_eq!(error.to_string(), expected);
        let _: &dyn std::error::Error = &error;
    }

    // Two bones in a cycle: neither reaches the root.
    let two = format!("{BONE_B}{}", BONE_B.replace("name b", "name c").replace("id 1", "id 2"));
    let cyclic = asf_with(&two, "    root b\n    b c\n    c b\n");
    let error = AsfSkeleton::parse(&cyclic).expect_err("a cycle");
    assert!(error.to_string().contains("two parents"), "{error}");
    let cyclic = asf_with(&two, "    b c\n    c b\n");
    let error = AsfSkeleton::parse(&cyclic).expect_err("a cycle");
    assert!(error.to_string().contains("cycle"), "{error}");
    // A bone hanging off a cycle (listed first) is not named as on it: the cycle's bone is.
    let three = format!("{}{two}", BONE_B.replace("name b", "name d").replace("id 1", "id 3"));
    let hanging = asf_with(&three, "    b c\n    c b\n    b d\n");
    let error = AsfSkeleton::parse(&hanging).expect_err("a cycle");
    assert!(error.to_string().contains("cycle through bone `b`"), "{error}");

    // AMC errors.
    let skeleton = AsfSkeleton::parse(&ok).expect("parses");
    for (text, expected) in [
        ("1\nb 0 1\n", "line 2: expected 3 values after `b`, found 2"),
        ("1\nq 0 1 2\n", "line 2: unknown bone `q` (not in the skeleton)"),
        ("b 0 1 2\n", "line 1: expected a frame number before the values of `b`"),
        (":FULLY-SPECIFIED\n1\nb 0 x 2\n", "line 3: expected a finite number for `b`, found `x`"),
        ("1\nroot 0 0 0 0 0 1e39\n", "line 2: expected a finite number for `root`, found `1e39`"),
        ("99999999999999999999999\n", "line 1: frame number `99999999999999999999999` is too large"),
        ("1\nb 0 1 2\nb 0 1 2\n", "line 3: `b` appears twice in frame 1"),
        ("1\nroot 0 0 0 0 0 0\nroot 0 0 0 0 0 0\n", "line 3: `root` appears twice in frame 1"),
        ("1\n2\n1\n", "line 3: frame 1 follows frame 2: frames are numbered one by one"),
        ("1\n3\n", "line 2: frame 3 follows frame 1: frames are numbered one by one"),
        ("1\n:RADIANS\n2\n", "line 2: the header `:RADIANS` must come before the first frame"),
        (
            ":FULLY-SPECIFIED\n1\nroot 0 0 0 0 0 0\n",
            "line 2: frame 1 leaves out `b`, but the file is `:FULLY-SPECIFIED`",
        ),
        (
            ":FULLY-SPECIFIED\n1\nb 0 1 2\n2\n",
            "line 2: frame 1 leaves out `root`, but the file is `:FULLY-SPECIFIED`",
        ),
        (":DEGREES\n# nothing else\n", "the motion has no frames"),
        ("", "the motion has no frames"),
    ] {
        let error = AmcMotion::parse(text, &skeleton).expect_err(expected);
        assert_eq!(error.to_string(), expected);
    }
    // A BOM before the first line is not a token; frames without bone lines take no slots.
    let motion = AmcMotion::parse("\u{feff}:DEGREES\n1\n2\nb 0 1 2\n", &skeleton).expect("parses");
    assert_eq!(motion.frames()[0].bones().len(), 0, "nothing stored for a frame without bones");
    assert_eq!(motion.frames()[0].bone(0), &[] as &[f32], "read through `bone`");
    assert_eq!(motion.frames()[1].bone(0).len(), 3, "the second frame's values");
    assert_eq!(motion.frames()[1].bones().map(|(i, v)| (i, v.len())).collect::<Vec<_>>(), [(0, 3)]);
    // A line of separators only is blank, as in the ASF (it was "frame number `` is too large").
    let motion = AmcMotion::parse("1\n, ,\nb 0 1 2\n,\n2\n", &skeleton).expect("parses");
    assert_eq!(motion.frames().len(), 2);
    assert_eq!(motion.frames()[0].bone(0).len(), 3, "the bone line after it");
    // A complete `:FULLY-SPECIFIED` file parses.
    AmcMotion::parse(
        ":FULLY-SPECIFIED\n7\nroot 0 0 0 0 0 0\nb 0 1 2\n8\nb 0 1 2\nroot 1 0 0 0 0 0\n",
        &skeleton,
    )
    .expect("fully specified");
    AsfSkeleton::parse(&format!("\u{feff}{ok}")).expect("a BOM before `:version`");
}

#[test]
fn extreme_numbers_in_a_skeleton_are_errors_or_exact() {
    let ok = asf_with(BONE_B, "    root b\n");
    // A unit so small that metres per unit overflow, and a bone too long for its unit.
    let tiny = ok.replace("  length 1\n  angle", "  length 1e-41\n  angle");
    let error = AsfSkeleton::parse(&tiny).expect_err("tiny unit");
    assert!(error.to_string().contains("no usable scale"), "{error}");
    let long = ok.replace("  length 1\n  angle", "  length 1e-35\n  angle").replace("length 2", "length 1e6");
    let error = AsfSkeleton::parse(&long).expect_err("too long");
    assert!(error.to_string().contains("too far from the origin to place in metres"), "{error}");
    // Each bone finite in metres, but two in a row overflow: the second is refused.
    let two = format!("{BONE_B}{}", BONE_B.replace("name b", "name c").replace("id 1", "id 2"));
    let in_a_row = asf_with(&two, "    root b\n    b c\n")
        .replace("  length 1\n  angle", "  length 1e-3\n  angle")
        .replace("length 2", "length 1e37");
    let error = AsfSkeleton::parse(&in_a_row).expect_err("overflow down the chain");
    assert_eq!(error.to_string(), "bone `c` ends too far from the origin to place in metres");
    AsfSkeleton::parse(&in_a_row.replace("    b c\n", "    root c\n")).expect("side by side, each is finite");
    // Huge and tiny directions are normalised exactly, not overflowed to zero or refused.
    for direction in ["1e20 0 0", "1e-7 1e-7 0"] {
        let text = ok.replace("direction 1 0 0", &format!("direction {direction}"));
        let skeleton = AsfSkeleton::parse(&text).unwrap_or_else(|e| panic!("{direction}: {e}"));
        let d = skeleton.bones()[0].direction;
        assert!((d.length() - 1.0).abs() < 1e-6, "{direction}: unit direction, got {d}");
    }
    // Two bones with one id.
    let two = format!("{BONE_B}{}", BONE_B.replace("name b", "name c"));
    let error = AsfSkeleton::parse(&asf_with(&two, "    root b\n    b c\n")).expect_err("same id");
    assert!(error.to_string().contains("repeats the id 1"), "{error}");
}

/// The angle between two rotations, accurate for small angles (unlike `acos` of the dot product).
fn small_angle(a: Quat, b: Quat) -> f32 {
    2.0 * (a.inverse() * b).xyz().length()
}

fn asf_app() -> App {
    test_app()
}

fn spawn(app: &mut App, skeleton: &AsfSkeleton) -> Entity {
    let mut commands = app.world_mut().commands();
    let root = spawn_asf_skeleton(&mut commands, skeleton, AsfSpawnSettings::default()).expect("spawns");
    app.world_mut().flush();
    app.update();
    root
}

fn named(app: &mut App, name: &str) -> Entity {
    let mut q = app.world_mut().query::<(Entity, &Name)>();
    q.iter(app.world())
        .find(|(_, n)| n.as_str() == name)
        .map(|(e, _)| e)
        .unwrap_or_else(|| panic!("no entity `{name}`"))
}

/// The skeleton root and the playback are registered for reflection: an inspector can read and
/// set the playback's speed, and a copied skeleton root (a spawned scene, a cloned prefab) maps
/// its joints to the copy's entities.
#[test]
fn skeleton_roots_and_playback_are_reflected() {
    use bevy::ecs::entity::EntityHashMap;
    use bevy::ecs::reflect::ReflectComponent;
    use bevy::reflect::{ReflectMut, TypeRegistry};
    use bevy_jacobian_ik::asf::AsfSkeletonRoot;
    let (skeleton, motion) = sample();
    let mut app = asf_app();
    let root = spawn(&mut app, &skeleton);
    app.world_mut().entity_mut(root).insert(AmcPlayback::new(motion));
    let registry = app.world().resource::<AppTypeRegistry>().clone();
    let registry: &TypeRegistry = &registry.read();
    for type_name in [core::any::type_name::<AsfSkeletonRoot>(), core::any::type_name::<AmcPlayback>()] {
        let registration =
            registry.get_with_type_path(type_name).unwrap_or_else(|| panic!("{type_name} registered"));
        assert!(registration.data::<ReflectComponent>().is_some(), "{type_name} reflects as a component");
    }
    // Through reflection, as an inspector sets it.
    let reflect = registry
        .get_type_data::<ReflectComponent>(core::any::TypeId::of::<AmcPlayback>())
        .expect("component");
    let mut entity = app.world_mut().entity_mut(root);
    let mut playback = reflect.reflect_mut(&mut entity).expect("the root plays");
    let ReflectMut::Struct(fields) = playback.reflect_mut() else { panic!("a struct") };
    *fields.field_mut("speed").expect("speed").try_downcast_mut::<f32>().expect("f32") = 0.5;
    assert_eq!(app.world().get::<AmcPlayback>(root).expect("playback").speed, 0.5);
    // A copy's joints are the copy's.
    let mut copy = app.world().get::<AsfSkeletonRoot>(root).expect("root").clone();
    let mut map = EntityHashMap::default();
    let others: Vec<Entity> = copy.joints.iter().map(|_| app.world_mut().spawn_empty().id()).collect();
    for (&from, &to) in copy.joints.iter().zip(&others) {
        map.insert(from, to);
    }
    Component::map_entities(&mut copy, &mut map);
    assert_eq!(copy.joints, others);
}

/// A scene (a save game, a prefab) holding a playing ASF skeleton saves and loads: the
/// playback's settings and the root's placement come back, its joints are the loaded bones, and
/// with no parsed files (not saved) the loaded playback poses nothing, where the original does.
#[test]
fn a_saved_scene_with_a_playing_skeleton_loads_and_plays_nothing() {
    use bevy_jacobian_ik::asf::AsfSkeletonRoot;
    let (skeleton, motion) = sample();
    let mut app = asf_app();
    let root = spawn(&mut app, &skeleton);
    let mut playback = AmcPlayback::new(motion);
    playback.speed = 0.0;
    playback.looping = false;
    playback.time = 37.0 / playback.frame_rate;
    app.world_mut().entity_mut(root).insert(playback);
    app.update();
    let mut loaded = asf_app();
    let map = load_scene(&mut loaded, &save_scene(&app));
    let (original, copy) = (app.world(), loaded.world());
    let playback = copy.get::<AmcPlayback>(map[&root]).expect("the playback is loaded");
    assert_eq!((playback.speed, playback.looping, playback.time), (0.0, false, 37.0 / 120.0));
    assert!(playback.motion.frames().is_empty(), "the motion is not saved");
    let (from, to) = (
        original.get::<AsfSkeletonRoot>(root).expect("root"),
        copy.get::<AsfSkeletonRoot>(map[&root]).expect("the skeleton root is loaded"),
    );
    assert_eq!((to.scale, to.placement), (from.scale, from.placement));
    assert_eq!(to.joints.len(), skeleton.bones().len());
    for (&a, &b) in from.joints.iter().zip(&to.joints) {
        assert_eq!(map[&a], b, "a joint is the loaded bone");
        assert_eq!(original.get::<Name>(a), copy.get::<Name>(b));
    }

    // Another frame of the motion: the original takes it, the loaded copy (no motion) keeps the
    // pose it was saved with.
    let joints = to.joints.clone();
    let poses = |world: &World, joints: &[Entity]| -> Vec<Transform> {
        joints.iter().map(|&j| *world.get::<Transform>(j).expect("transform")).collect()
    };
    let before = poses(loaded.world(), &joints);
    let original_before = poses(app.world(), &from.joints.clone());
    for world in [app.world_mut(), loaded.world_mut()] {
        let mut q = world.query::<&mut AmcPlayback>();
        for mut playback in q.iter_mut(world) {
            playback.time = 100.0 / 120.0;
        }
    }
    app.update();
    loaded.update();
    let original_joints = app.world().get::<AsfSkeletonRoot>(root).expect("root").joints.clone();
    assert_ne!(poses(app.world(), &original_joints), original_before, "the original plays frame 100");
    assert_eq!(poses(loaded.world(), &joints), before, "the loaded copy plays nothing");
    assert!(all_transforms_finite(loaded.world_mut()));
}

#[test]
fn spawned_bones_carry_the_files_dof_and_limits() {
    let (skeleton, _) = sample();
    let mut app = asf_app();
    let root = spawn(&mut app, &skeleton);
    assert_eq!(app.world().get::<Name>(root).map(Name::as_str), Some("root"));
    for (i, bone) in skeleton.bones().iter().enumerate() {
        let e = named(&mut app, &bone.name);
        let parent = app.world().get::<ChildOf>(e).expect("parented").parent();
        let parent_name = app.world().get::<Name>(parent).expect("named").as_str().to_owned();
        assert_eq!(parent_name, bone.parent.map_or("root", |p| skeleton.bones()[p].name.as_str()));
        assert_eq!(app.world().get::<AsfJoint>(e).and_then(|j| j.bone), Some(i));
        let rotations: Vec<_> = bone.rotations().collect();
        match app.world().get::<Bone>(e) {
            None => assert!(rotations.is_empty(), "{} has rotations but no Bone", bone.name),
            Some(b) => {
                assert_eq!(b.dof.count(), rotations.len(), "{}", bone.name);
                for (slot, (_, (lo, hi))) in rotations.iter().enumerate() {
                    assert!(b.dof.has(slot));
                    assert_eq!((b.min[slot], b.max[slot]), (*lo, *hi), "{} slot {slot}", bone.name);
                }
                assert!(small_angle(b.frame, bone.frame()) < 1e-6, "{} frame", bone.name);
                // The angles in the file's order: slot k is the k-th rotation of the `dof` line.
                assert_eq!(b.euler, bone.rotation_order().euler(), "{} order", bone.name);
            }
        }
    }
    // The left hand lists `rz` before `rx`: Z is applied first.
    let lhand = skeleton.bone("lhand").expect("lhand");
    assert_eq!(lhand.rotation_order().euler(), EulerRot::ZXYEx, "`dof rz rx` applies Z first, then X");
}

/// Rotation about `axis` (0, 1, 2) by `degrees`, as a matrix.
fn rot(axis: usize, degrees: f32) -> Mat3 {
    let a = degrees.to_radians();
    [Mat3::from_rotation_x(a), Mat3::from_rotation_y(a), Mat3::from_rotation_z(a)][axis]
}

fn axis_index(channel: &str) -> usize {
    match channel {
        "rx" => 0,
        "ry" => 1,
        _ => 2,
    }
}

#[test]
fn forward_kinematics_of_an_amc_frame_matches_an_independent_computation() {
    let (skeleton, motion) = sample();
    let mut app = asf_app();
    let root = spawn(&mut app, &skeleton);
    let frame_index = 37;
    let mut playback = AmcPlayback::new(motion);
    playback.speed = 0.0;
    playback.time = frame_index as f32 / playback.frame_rate;
    app.world_mut().entity_mut(root).insert(playback);
    app.update();

    // Independently: the generator's bones (metres, degrees) and values, with plain matrices.
    // Local rotation C · R · C⁻¹, C = Rz·Ry·Rx of `axis`, R the dof rotations applied in the
    // order listed; a child's joint at its parent's joint plus the parent's world rotation
    // times its direction · length.
    let t = frame_index as f32 / 120.0;
    let w = core::f32::consts::TAU * t / 2.0;
    let bones = mocap_sample::bones();
    let root_rotation = rot(1, 3.0 * w.sin());
    let root_position = Vec3::new(0.01 * w.sin(), 0.93, 0.0);
    let mut world: Vec<(Vec3, Mat3)> = Vec::new();
    for bone in &bones {
        let (start, parent_rotation) = match bones.iter().position(|p| p.name == bone.parent) {
            Some(p) => {
                let (p_start, p_rot) = world[p];
                let dir = Vec3::from(bones[p].direction).normalize();
                (p_start + p_rot * (dir * bones[p].length), p_rot)
            }
            None => (root_position, root_rotation),
        };
        let c = rot(2, bone.axis[2]) * rot(1, bone.axis[1]) * rot(0, bone.axis[0]);
        let mut r = Mat3::IDENTITY;
        for (k, (channel, _, _)) in bone.dof.iter().enumerate() {
            r = rot(axis_index(channel), mocap_sample::value(bone, k, t)) * r;
        }
        world.push((start, parent_rotation * c * r * c.transpose()));
    }
    let scale = 1.0 / mocap_sample::METERS_PER_UNIT * skeleton.meters_per_unit();
    for (bone, (start, rotation)) in bones.iter().zip(&world) {
        let e = named(&mut app, bone.name);
        let g = app.world().get::<GlobalTransform>(e).expect("global").compute_transform();
        // AMC values are written with 6 decimals: agree to 1e-4 m.
        assert!(
            g.translation.distance(*start * scale) < 1e-4,
            "{}: {} vs {}",
            bone.name,
            g.translation,
            start
        );
        let expected = Quat::from_mat3(rotation);
        assert!(g.rotation.angle_between(expected) < 1e-3, "{} rotation", bone.name);
    }
}

#[test]
fn cmu_frame_forward_kinematics_matches_matrices() {
    let Some((asf, amc)) = cmu_files() else { return };
    let skeleton = AsfSkeleton::parse(&asf).expect("parses");
    let motion = AmcMotion::parse(&amc, &skeleton).expect("parses");
    let mut app = asf_app();
    let root = spawn(&mut app, &skeleton);
    let k = 100;
    let mut playback = AmcPlayback::new(Arc::new(motion.clone()));
    playback.speed = 0.0;
    playback.time = k as f32 / 120.0;
    app.world_mut().entity_mut(root).insert(playback);
    app.update();
    let frame = &motion.frames()[k];
    let scale = skeleton.meters_per_unit();
    let m = |v: Vec3| rot(2, v.z.to_degrees()) * rot(1, v.y.to_degrees()) * rot(0, v.x.to_degrees());
    let root_rot = m(Vec3::new(frame.root[3], frame.root[4], frame.root[5]));
    let root_pos = Vec3::new(frame.root[0], frame.root[1], frame.root[2]) * scale;
    let mut world: Vec<Option<(Vec3, Mat3)>> = vec![None; skeleton.bones().len()];
    for i in skeleton.depth_first() {
        let bone = &skeleton.bones()[i];
        let (start, parent_rot) = match bone.parent {
            Some(p) => {
                let (s, r) = world[p].expect("parents first");
                (s + r * (skeleton.bones()[p].direction * skeleton.bones()[p].length * scale), r)
            }
            None => (root_pos, root_rot),
        };
        let c = m(bone.axis);
        let mut r = Mat3::IDENTITY;
        for (channel, value) in bone.dof.iter().zip(frame.bone(i)) {
            if let Some(axis) = channel.rotation_axis() {
                r = rot(axis, value.to_degrees()) * r;
            }
        }
        world[i] = Some((start, parent_rot * c * r * c.transpose()));
        let e = named(&mut app, &bone.name);
        let g = app.world().get::<GlobalTransform>(e).expect("global").translation();
        assert!(g.distance(start) < 1e-4, "{}: {g} vs {start}", bone.name);
    }
}

#[test]
fn hand_chain_on_the_sample_skeleton_reaches_within_the_files_limits() {
    let (skeleton, _) = sample();
    let mut app = asf_app();
    spawn(&mut app, &skeleton);
    let start = named(&mut app, "rclavicle");
    let end = named(&mut app, "rhand");
    let tip = app.world().get::<AsfJoint>(end).expect("joint").tip();
    let target = app.world_mut().spawn((Transform::default(), IkTarget::default())).id();
    let chain = app.world_mut().spawn(IkChain::new(start, end, target).with_effector_offset(tip)).id();
    app.update();
    let rate = reaches_fk_targets(&mut app, chain, tip, 200, 77);
    println!("sample skeleton, rclavicle → rhand: {:.1}% of 200 FK targets reached", rate * 100.0);
    assert!(rate >= 0.98, "reach rate {rate}");
    // And against the file itself: every angle of every chain bone within the ASF limits.
    for name in ["rclavicle", "rhumerus", "rradius", "rwrist", "rhand"] {
        let e = named(&mut app, name);
        let bone = app.world().get::<Bone>(e).expect("bone").clone();
        for (slot, (_, (lo, hi))) in skeleton.bone(name).expect("bone").rotations().enumerate() {
            let a = bone.angles[slot];
            assert!(a >= lo - 1e-5 && a <= hi + 1e-5, "{name} slot {slot}: {a} outside [{lo}, {hi}]");
        }
    }
}

#[test]
fn cmu_hand_chain_reaches_within_the_files_limits() {
    let Some((asf, _)) = cmu_files() else { return };
    let skeleton = AsfSkeleton::parse(&asf).expect("parses");
    let mut app = asf_app();
    spawn(&mut app, &skeleton);
    let start = named(&mut app, "lhumerus");
    let end = named(&mut app, "lhand");
    let target = app.world_mut().spawn((Transform::default(), IkTarget::default())).id();
    let chain = app.world_mut().spawn(IkChain::new(start, end, target)).id();
    app.update();
    let rate = reaches_fk_targets(&mut app, chain, Vec3::ZERO, 200, 5);
    println!("CMU backflip skeleton, lhumerus → lhand: {:.1}% of 200 FK targets reached", rate * 100.0);
    // Every pose stays within the file's limits (checked in every case above); the reach rate
    // is lower than on the sample (99.0% in the last run, 97.5% before the first restart started
    // from the previous case's result): from a cold start at the T-pose a few targets stall
    // against the CMU shoulder's limits.
    assert!(rate >= 0.95, "reach rate {rate}");
}

#[test]
fn a_bone_a_frame_leaves_out_holds_its_values() {
    // Frame 2 gives the root but not bone `b`: between frames 1 and 2, `b` keeps frame 1's
    // rotation instead of turning halfway back to zero.
    let skeleton = AsfSkeleton::parse(&asf_with(BONE_B, "    root b\n")).expect("parses");
    let motion =
        AmcMotion::parse("1\nroot 0 0 0 0 0 0\nb 8 0 0\n2\nroot 0 0 0 0 0 0\n", &skeleton).expect("parses");
    let mut app = asf_app();
    let root = spawn(&mut app, &skeleton);
    let mut playback = AmcPlayback::new(motion.clone()).with_frame_rate(1.0);
    playback.speed = 0.0;
    playback.time = 0.5;
    playback.looping = false;
    app.world_mut().entity_mut(root).insert(playback);
    app.update();
    let b = named(&mut app, "b");
    let expected = skeleton.bones()[0].rotation(motion.frames()[0].bone(0));
    let actual = app.world().get::<Transform>(b).expect("b").rotation;
    assert!(small_angle(actual, expected) < 1e-6, "held: {actual} vs {expected}");
}

#[test]
fn root_playback_keeps_unanimated_axes_and_the_placement() {
    // The root animates only its rotation and x: y and z stay at the file's `position`, and
    // the placement's scale applies to root motion as to the bones.
    let text = asf_with(BONE_B, "    root b\n")
        .replace("order TX TY TZ RX RY RZ", "order TX RX RY RZ")
        .replace("position 0 0 0", "position 1 20 3");
    let skeleton = AsfSkeleton::parse(&text).expect("parses");
    let motion = AmcMotion::parse("1\nroot 5 0 0 0\n", &skeleton).expect("parses");
    let mut app = asf_app();
    let placement = Transform::from_xyz(10.0, 0.0, 0.0).with_scale(Vec3::splat(2.0));
    let settings = AsfSpawnSettings { scale: Some(0.1), transform: placement, ..default() };
    let mut commands = app.world_mut().commands();
    let root = spawn_asf_skeleton(&mut commands, &skeleton, settings).expect("spawns");
    app.world_mut().flush();
    app.update();
    let at_rest = app.world().get::<Transform>(root).expect("root").translation;
    assert!(
        at_rest.distance(Vec3::new(10.2, 4.0, 0.6)) < 1e-5,
        "rest: placement of position·scale, {at_rest}"
    );
    let mut playback = AmcPlayback::new(motion);
    playback.speed = 0.0;
    app.world_mut().entity_mut(root).insert(playback);
    app.update();
    let played = app.world().get::<Transform>(root).expect("root").translation;
    assert!(played.distance(Vec3::new(11.0, 4.0, 0.6)) < 1e-5, "x from the motion, y and z kept: {played}");
    // The placement is a public field the game may set to a rotation that is not one: one not of
    // unit length is normalised, not written as a scaling quaternion; a zero one (or a NaN
    // anywhere in the placement) skips the root motion instead of writing it.
    let root_of = |app: &App| *app.world().get::<Transform>(root).expect("root");
    app.world_mut().get_mut::<AsfSkeletonRoot>(root).expect("root").placement.rotation =
        Quat::from_xyzw(0.0, 0.0, 0.0, 2.0);
    app.update();
    let t = root_of(&app);
    assert!((t.rotation.length() - 1.0).abs() < 1e-6, "a unit rotation written: {}", t.rotation);
    assert!(t.translation.distance(played) < 1e-5, "the same placement: {}", t.translation);
    for rotation in [Quat::from_xyzw(0.0, 0.0, 0.0, 0.0), Quat::from_xyzw(f32::NAN, 0.0, 0.0, 1.0)] {
        app.world_mut().get_mut::<AsfSkeletonRoot>(root).expect("root").placement.rotation = rotation;
        app.update();
        let now = root_of(&app);
        assert_eq!(now, t, "{rotation}: the root is left as it was");
    }
}

#[test]
fn playback_time_wraps_and_survives_a_bad_speed() {
    let (_, motion) = sample();
    let count = motion.frames().len() as f32;
    let mut playback = AmcPlayback::new(motion);
    let duration = playback.duration().expect("a frame rate");
    assert!((duration - count / 120.0).abs() < 1e-6, "looping: every frame lasts one frame time");
    // A day of play stays within one loop, at full precision.
    for _ in 0..1000 {
        playback.advance(86.4);
    }
    assert!((0.0..duration).contains(&playback.time), "wrapped: {}", playback.time);
    // Backwards wraps too; a NaN or infinite speed leaves the time alone.
    playback.time = 0.01;
    playback.speed = -1.0;
    playback.advance(0.02);
    assert!((playback.time - (duration - 0.01)).abs() < 1e-5, "backwards: {}", playback.time);
    // An infinite frame rate (or one whose product with the time overflows) has no frame to
    // show: the first, not a NaN position.
    for rate in [f32::INFINITY, f32::MAX] {
        let fast = playback.clone().with_frame_rate(rate);
        assert_eq!(fast.frame_position(), 0.0, "frame rate {rate}");
    }
    for speed in [f32::NAN, f32::INFINITY] {
        playback.speed = speed;
        let before = playback.time;
        playback.advance(1.0 / 60.0);
        assert_eq!(playback.time, before, "speed {speed}");
    }
    // A NaN or infinite time set by the game plays on from the start, instead of freezing.
    playback.speed = 1.0;
    for time in [f32::NAN, f32::INFINITY] {
        playback.time = time;
        playback.advance(0.01);
        assert!((playback.time - 0.01).abs() < 1e-6, "time {time}: from 0, {}", playback.time);
    }
    // Not looping: held between the first and the last frame.
    playback.looping = false;
    playback.speed = 1.0;
    playback.advance(1e6);
    assert_eq!(playback.time, playback.duration().expect("a frame rate"));
    playback.speed = -1.0;
    playback.advance(1e7);
    assert_eq!(playback.time, 0.0);
}

#[test]
fn spawn_settings_that_cannot_place_the_skeleton_are_errors() {
    let skeleton = AsfSkeleton::parse(&asf_with(BONE_B, "    root b\n")).expect("parses");
    let mut world = World::new();
    let bad = [
        (
            AsfSpawnSettings { scale: Some(f32::NAN), ..default() },
            "the spawn scale NaN is not a positive finite number",
        ),
        (
            AsfSpawnSettings { scale: Some(0.0), ..default() },
            "the spawn scale 0 is not a positive finite number",
        ),
        (AsfSpawnSettings { scale: Some(3e38), ..default() }, "bone `b` would end too far from the origin"),
        (
            AsfSpawnSettings { transform: Transform::from_scale(Vec3::new(1.0, 0.0, 1.0)), ..default() },
            "the spawn transform is not finite, or scales by zero",
        ),
        (
            AsfSpawnSettings { transform: Transform::from_xyz(f32::NAN, 0.0, 0.0), ..default() },
            "the spawn transform is not finite, or scales by zero",
        ),
    ];
    for (settings, expected) in bad {
        let mut commands = world.commands();
        let error = spawn_asf_skeleton(&mut commands, &skeleton, settings).expect_err(expected);
        assert!(error.to_string().contains(expected), "{error}");
        world.flush();
        assert_eq!(world.query::<&Transform>().iter(&world).count(), 0, "{expected}: nothing spawned");
    }
    // A skeleton of no bones whose root stands where the scale takes it beyond f32.
    let far_root = asf_with("", "").replace("position 0 0 0", "position 1e20 0 0");
    let skeleton = AsfSkeleton::parse(&far_root).expect("parses (finite in file units)");
    let mut commands = world.commands();
    let error =
        spawn_asf_skeleton(&mut commands, &skeleton, AsfSpawnSettings { scale: Some(1e19), ..default() })
            .expect_err("too far");
    assert!(error.to_string().contains("the root would stand too far from the origin"), "{error}");
    world.flush();
    assert_eq!(world.query::<&Transform>().iter(&world).count(), 0, "nothing spawned");
}

#[test]
fn ik_runs_on_top_of_amc_playback() {
    let (skeleton, motion) = sample();
    let mut app = asf_app();
    // A fixed 1/60 s per update, so the motion advances every frame however fast the machine is.
    app.insert_resource(bevy::time::TimeUpdateStrategy::ManualDuration(std::time::Duration::from_secs_f32(
        1.0 / 60.0,
    )));
    let root = spawn(&mut app, &skeleton);
    app.world_mut().entity_mut(root).insert(AmcPlayback::new(motion.clone()));
    let start = named(&mut app, "lhumerus");
    let end = named(&mut app, "lhand");
    let target = app.world_mut().spawn((Transform::from_xyz(0.45, 1.25, 0.25), IkTarget::default())).id();
    let chain = app.world_mut().spawn(IkChain::new(start, end, target)).id();
    let mut reached = 0;
    let mut moved = 0;
    let mut last_root = None;
    for frame in 0..30 {
        // Move the target a little each frame; the motion moves the body underneath.
        let p = Vec3::new(0.45, 1.25 + 0.01 * frame as f32, 0.25);
        app.world_mut().get_mut::<Transform>(target).expect("target").translation = p;
        app.update();
        let status = app.world().get::<IkStatus>(chain).expect("status").clone();
        let hand = app.world().get::<GlobalTransform>(end).expect("hand").translation();
        if status.reached && hand.distance(p) <= status.error + 1e-4 {
            reached += 1;
        } else {
            println!("frame {frame}: {status:?}, hand {hand} target {p}");
        }
        let r = app.world().get::<Transform>(root).expect("root").rotation;
        if last_root.is_some_and(|l: Quat| l.angle_between(r) > 1e-6) {
            moved += 1;
        }
        last_root = Some(r);
    }
    assert!(moved > 20, "the motion plays ({moved} frames moved the root)");
    assert!(reached >= 29, "the hand stays on the target ({reached} of 30 frames)");
    assert!(all_transforms_finite(app.world_mut()));

    // Weight 0: the pose is exactly the motion's.
    app.world_mut().get_mut::<IkChain>(chain).expect("chain").weight = 0.0;
    let mut playback = app.world_mut().get_mut::<AmcPlayback>(root).expect("playback");
    playback.speed = 0.0;
    playback.time = 0.5;
    app.update();
    let frame = &motion.frames()[60];
    let index = skeleton.bone_index("lradius").expect("lradius");
    let expected = skeleton.bones()[index].rotation(frame.bone(index));
    let lradius = named(&mut app, "lradius");
    let actual = app.world().get::<Transform>(lradius).expect("radius").rotation;
    assert!(
        small_angle(actual, expected) < 1e-5,
        "weight 0 leaves the motion's pose: {actual} vs {expected}"
    );
}

/// Mutations of a real file: the kinds of damage a bad export, a truncated download or a
/// hand edit does.
#[derive(Clone, Debug)]
enum Mutation {
    Truncate(usize),
    DeleteLine(usize),
    DuplicateLine(usize),
    SwapLines(usize, usize),
    ReplaceToken(usize, &'static str),
    InsertLine(usize, &'static str),
}

const TOKENS: &[&str] = &[
    "",
    "0",
    "-1",
    "1e39",
    "-1e39",
    "1e30",
    "nan",
    "inf",
    "-inf",
    "x",
    "(",
    ")",
    "((",
    "begin",
    "end",
    ":hierarchy",
    ":bonedata",
    ":root",
    ":units",
    ":unknown",
    "root",
    "lhumerus",
    "rhand",
    "dof",
    "limits",
    "rx",
    "tx",
    "l",
    "axis",
    "XXX",
    "ZYX",
    "999999999999999999999",
    "#",
    "é",
    "\t",
    "1 2 3 4 5 6 7 8 9",
];

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        any::<usize>().prop_map(Mutation::Truncate),
        any::<usize>().prop_map(Mutation::DeleteLine),
        any::<usize>().prop_map(Mutation::DuplicateLine),
        (any::<usize>(), any::<usize>()).prop_map(|(a, b)| Mutation::SwapLines(a, b)),
        (any::<usize>(), prop::sample::select(TOKENS)).prop_map(|(a, t)| Mutation::ReplaceToken(a, t)),
        (any::<usize>(), prop::sample::select(TOKENS)).prop_map(|(a, t)| Mutation::InsertLine(a, t)),
    ]
}

fn mutate(text: &str, mutations: &[Mutation]) -> String {
    let mut text = text.to_owned();
    for m in mutations {
        let mut lines: Vec<String> = text.lines().map(str::to_owned).collect();
        let n = lines.len().max(1);
        match *m {
            Mutation::Truncate(at) => {
                let mut at = at % (text.len() + 1);
                while !text.is_char_boundary(at) {
                    at -= 1;
                }
                text.truncate(at);
                continue;
            }
            Mutation::DeleteLine(i) if !lines.is_empty() => {
                lines.remove(i % n);
            }
            Mutation::DuplicateLine(i) if !lines.is_empty() => {
                let l = lines[i % n].clone();
                lines.insert(i % n, l);
            }
            Mutation::SwapLines(a, b) if !lines.is_empty() => lines.swap(a % n, b % n),
            Mutation::ReplaceToken(i, token) => {
                let words: Vec<(usize, usize)> = text
                    .char_indices()
                    .filter(|&(k, c)| {
                        !c.is_whitespace() && (k == 0 || text[..k].ends_with(char::is_whitespace))
                    })
                    .map(|(k, _)| (k, text[k..].find(char::is_whitespace).map_or(text.len(), |e| k + e)))
                    .collect();
                if let Some(&(s, e)) = words.get(i % words.len().max(1)) {
                    text.replace_range(s..e, token);
                }
                continue;
            }
            Mutation::InsertLine(i, token) => lines.insert(i % (lines.len() + 1), token.to_owned()),
            _ => {}
        }
        text = lines.join("\n");
    }
    text
}

/// What must hold for any input: no panic; an error has a line within the file (or 0) and a
/// message; a skeleton that parses is usable: finite values, parents that exist and come
/// first in `depth_first`, and it spawns into entities with finite transforms.
fn check_asf(text: &str) -> Result<AsfSkeleton, AsfError> {
    let result = AsfSkeleton::parse(text);
    match &result {
        Err(e) => {
            assert!(e.line <= text.lines().count().max(1), "line {} past the end: {e}", e.line);
            assert!(!e.message.is_empty());
        }
        Ok(s) => {
            let order = s.depth_first();
            assert_eq!(order.len(), s.bones().len(), "every bone reachable from the root");
            for (i, b) in s.bones().iter().enumerate() {
                assert!(b.direction.is_finite() && b.length.is_finite() && b.axis.is_finite(), "{b:?}");
                assert_eq!(b.limits.len(), b.dof.len());
                assert!(b.limits.iter().all(|(lo, hi)| lo <= hi));
                if let Some(p) = b.parent {
                    let pos = |k| order.iter().position(|&o| o == k);
                    assert!(pos(p) < pos(i), "parent before child");
                }
                assert!(b.frame().is_finite());
            }
            let mut world = World::new();
            let mut commands = world.commands();
            spawn_asf_skeleton(&mut commands, s, AsfSpawnSettings::default())
                .expect("a skeleton that parsed spawns with the default settings");
            world.flush();
            let mut q = world.query::<&Transform>();
            assert!(q.iter(&world).all(|t| t.translation.is_finite() && t.rotation.is_finite()));
            // Finite in the world too, in any pose: the distances from the root add up finite.
            let mut q = world.query::<(Entity, &Transform, Option<&ChildOf>)>();
            let joints: std::collections::HashMap<Entity, (f32, Option<Entity>)> = q
                .iter(&world)
                .map(|(e, t, parent)| (e, (t.translation.length(), parent.map(ChildOf::parent))))
                .collect();
            for &(length, mut parent) in joints.values() {
                let mut distance = length;
                while let Some(p) = parent {
                    let &(up_length, up) = joints.get(&p).expect("parent spawned");
                    distance += up_length;
                    parent = up;
                }
                assert!(distance.is_finite(), "a joint at {distance} m from the origin");
            }
        }
    }
    result
}

fn check_amc(text: &str, skeleton: &AsfSkeleton) {
    match AmcMotion::parse(text, skeleton) {
        Err(e) => assert!(e.line <= text.lines().count().max(1), "line {} past the end: {e}", e.line),
        Ok(m) => {
            for f in m.frames() {
                assert!(f.root.iter().chain(f.bones().flat_map(|(_, v)| v)).all(|v| v.is_finite()));
                let mut last = None;
                for (i, values) in f.bones() {
                    assert!(last < Some(i), "bones by increasing index, each once");
                    last = Some(i);
                    assert_eq!(values.len(), skeleton.bones()[i].dof.len(), "a value per dof");
                    assert_eq!(f.bone(i), values);
                }
            }
        }
    }
}

/// 400 cases per run; set `ASF_FUZZ_CASES` to fuzz longer (inputs that fail go into
/// `tests/asf_corpus/`).
fn fuzz_cases() -> u32 {
    std::env::var("ASF_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(400)
}

/// A fixed seed, so a run (CI's included) sees the same inputs every time and a failure comes
/// back; `ASF_FUZZ_SEED=N` explores others (with `ASF_FUZZ_CASES` for longer runs).
fn fuzz_seed() -> proptest::test_runner::RngSeed {
    let seed = std::env::var("ASF_FUZZ_SEED").ok().and_then(|v| v.parse().ok()).unwrap_or(0x00A5_F0A3_u64);
    proptest::test_runner::RngSeed::Fixed(seed)
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: fuzz_cases(),
        rng_seed: fuzz_seed(),
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    #[test]
    fn mutated_asf_files_never_panic(mutations in prop::collection::vec(mutation(), 1..4)) {
        let sample = repo_file("sample.asf");
        check_asf(&mutate(&sample, &mutations)).ok();
        if let Some((asf, _)) = cmu_files_quiet() {
            check_asf(&mutate(&asf, &mutations)).ok();
        }
    }

    #[test]
    fn mutated_amc_files_never_panic(mutations in prop::collection::vec(mutation(), 1..4)) {
        let (skeleton, _) = sample();
        // The first 30 frames are enough to meet every kind of line.
        let amc: String = repo_file("wave.amc").lines().take(30 * 25).collect::<Vec<_>>().join("\n");
        check_amc(&mutate(&amc, &mutations), &skeleton);
    }
}

fn cmu_files_quiet() -> Option<(String, String)> {
    let dir = common::repo_dir::repo_dir().join("../shared/assets/cmu-asf-amc");
    Some((std::fs::read_to_string(dir.join("backflip.asf")).ok()?, String::new()))
}

#[test]
fn truncated_files_and_unknown_sections() {
    let (skeleton, _) = sample();
    let asf = repo_file("sample.asf");
    // Every cut of the file is an error or a usable skeleton, never a panic.
    let mut errors = 0;
    for cut in (0..asf.len()).step_by(41) {
        if check_asf(&asf[..cut]).is_err() {
            errors += 1;
        }
    }
    assert!(errors > 0, "cut-off files are reported");
    let amc = repo_file("wave.amc");
    for cut in (0..4000).step_by(37) {
        check_amc(&amc[..cut], &skeleton);
    }
    // A section the parser does not know is skipped and listed.
    let extended = asf.replace(":root", ":vendor-extension\n   colour blue 3\n:root");
    let parsed = AsfSkeleton::parse(&extended).expect("unknown sections are skipped");
    assert_eq!(parsed.skipped_sections, vec![":vendor-extension".to_owned()]);
    assert_eq!(parsed.bones().len(), skeleton.bones().len());
}

/// Inputs the fuzzer found problems with, kept as regression tests (`tests/asf_corpus/`): each
/// must give an error or a usable skeleton, never a panic.
#[test]
fn fuzz_corpus_regressions() {
    let dir = common::repo_dir::repo_dir().join("tests/asf_corpus");
    let mut count = 0;
    let (skeleton, _) = sample();
    for entry in std::fs::read_dir(&dir).expect("tests/asf_corpus exists") {
        let path = entry.expect("entry").path();
        let text = std::fs::read_to_string(&path).expect("readable");
        match path.extension().and_then(|e| e.to_str()) {
            Some("asf") => {
                check_asf(&text).ok();
            }
            Some("amc") => check_amc(&text, &skeleton),
            _ => continue,
        }
        count += 1;
    }
    assert!(count > 0, "the corpus has files");
}

#[test]
fn a_random_pose_of_the_sample_is_within_limits_after_ik_with_playback_paused() {
    // Many chains at once on one skeleton (both arms and both legs), all within the file's limits.
    let (skeleton, _) = sample();
    let mut app = asf_app();
    spawn(&mut app, &skeleton);
    let mut rng = Rng(3);
    let mut chains = Vec::new();
    for (start, end) in
        [("lhumerus", "lhand"), ("rhumerus", "rhand"), ("lfemur", "lfoot"), ("rfemur", "rfoot")]
    {
        let (s, e) = (named(&mut app, start), named(&mut app, end));
        let at = app.world().get::<GlobalTransform>(e).expect("end").translation() + rng.direction() * 0.1;
        let target = app.world_mut().spawn((Transform::from_translation(at), IkTarget::default())).id();
        chains.push(app.world_mut().spawn(IkChain::new(s, e, target)).id());
    }
    for _ in 0..3 {
        app.update();
    }
    assert!(common::bones_within_limits(app.world_mut()));
    for chain in chains {
        let status = app.world().get::<IkStatus>(chain).expect("status");
        assert!(status.problem.is_none(), "{:?}", status.problem);
    }
}

/// Under animation every frame starts again from the animated pose, so a rest-pose pull has to
/// settle again every frame. Its steps within epsilon speed up (the gain doubles while the
/// target stays reached) and a frame spends at most `settle_iterations` on it: 16 to 19
/// iterations per frame here with a pull of 0.05, where it took 87 every frame before (100, the
/// cap, with 0.02), against 6 or 7 without a pull. The pose the pull settles to is still closer
/// to rest than the one without it, every frame.
#[test]
fn a_rest_pull_under_playback_settles_in_few_iterations_per_frame() {
    const EPSILON: f32 = 5e-4;
    let (skeleton, motion) = sample();
    // Two apps in lock step (a fixed 1/60 s per update): with and without the pull.
    let run = |rest_weight: f32| {
        let mut app = asf_app();
        app.insert_resource(bevy::time::TimeUpdateStrategy::ManualDuration(
            std::time::Duration::from_secs_f32(1.0 / 60.0),
        ));
        let root = spawn(&mut app, &skeleton);
        app.world_mut().entity_mut(root).insert(AmcPlayback::new(motion.clone()));
        let (start, end) = (named(&mut app, "lhumerus"), named(&mut app, "lhand"));
        let target = app.world_mut().spawn((Transform::from_xyz(0.45, 1.25, 0.25), IkTarget::default())).id();
        let chain = IkChain { record_errors: true, ..IkChain::new(start, end, target) };
        let chain = app.world_mut().spawn(chain.with_rest_weight(rest_weight).with_epsilon(EPSILON)).id();
        let bones: Vec<Entity> =
            ["lhumerus", "lradius", "lwrist", "lhand"].map(|n| named(&mut app, n)).into();
        let mut frames = Vec::new();
        for _ in 0..60 {
            app.update();
            let status = app.world().get::<IkStatus>(chain).expect("status").clone();
            let norm: f32 = bones
                .iter()
                .map(|&b| app.world().get::<Bone>(b).expect("bone").angles.length_squared())
                .sum();
            frames.push((status, norm));
        }
        frames
    };
    let (pulled, plain) = (run(0.05), run(0.0));
    let iterations: Vec<u32> = pulled.iter().map(|(s, _)| s.iterations).collect();
    let closer = pulled.iter().zip(&plain).filter(|((_, a), (_, b))| a < b).count();
    println!(
        "AMC playback, arm with a rest pull of 0.05: iterations per frame {iterations:?} (without the pull: {:?}); \
         {closer} of 60 frames closer to rest; largest final error {:e}",
        plain.iter().map(|(s, _)| s.iterations).collect::<Vec<_>>(),
        pulled.iter().map(|(s, _)| s.error).fold(0.0f32, f32::max)
    );
    for (frame, (status, _)) in pulled.iter().enumerate() {
        assert!(status.reached && status.problem.is_none(), "frame {frame}: {status:?}");
        // The iterations after the first pose within epsilon are the pull's alone.
        let first = status.errors.iter().position(|&e| e <= EPSILON).expect("a pose within epsilon");
        let settling = status.iterations - first as u32;
        assert!(
            settling <= bevy_jacobian_ik::solver::SolveSettings::DEFAULT_SETTLE_ITERATIONS,
            "frame {frame}: {} iterations, {settling} of them within epsilon",
            status.iterations
        );
    }
    let mut sorted = iterations.clone();
    sorted.sort_unstable();
    assert!(sorted[30] <= 25, "median {} iterations per frame", sorted[30]);
    assert_eq!(closer, 60, "every frame's pose closer to rest than without the pull");
}
