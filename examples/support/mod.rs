//! Shared set-up of the windowed examples: the window and plugins, a lit stage (camera, sun,
//! ground), the bundled humanoid, draggable target spheres and `--screenshot PATH`.

#![allow(dead_code, reason = "each example uses a different subset")]

use std::path::PathBuf;

use bevy::animation::graph::{AnimationGraph, AnimationGraphHandle, AnimationNodeIndex};
use bevy::gltf::GltfAssetLabel;
use bevy::math::Affine3A;
use bevy::picking::mesh_picking::MeshPickingPlugin;
use bevy::prelude::*;
use bevy::render::view::screenshot::{Screenshot, save_to_disk};
use bevy::world_serialization::{WorldAssetRoot, WorldInstanceReady};
use bevy_jacobian_ik::prelude::*;

pub mod repo_dir;

/// Path of the bundled humanoid inside `assets/`.
pub const HUMANOID: &str = "models/humanoid.glb";

/// The palm of the humanoid's right hand in the hand bone's frame, an effector offset: the hand
/// bone's origin is the wrist, and the palm is 8 cm along the hand (the bone's −X), so a chain
/// with this offset touches the target with its palm rather than its wrist.
pub const RIGHT_PALM: Vec3 = Vec3::new(-0.08, 0.0, 0.0);
/// The palm of the humanoid's left hand (along the bone's +X): see [`RIGHT_PALM`].
pub const LEFT_PALM: Vec3 = Vec3::new(0.08, 0.0, 0.0);

/// The value after `--name` on the command line (a flag given without a value, or with one
/// that is not UTF-8, stops the example with an error, rather than being ignored or panicking).
#[must_use]
pub fn arg(name: &str) -> Option<String> {
    let utf8 = |value: std::ffi::OsString| {
        value.into_string().unwrap_or_else(|value| {
            eprintln!("error: the value of {name} is not UTF-8: {}", value.to_string_lossy());
            std::process::exit(2);
        })
    };
    // (Arguments that are not UTF-8 are compared lossily: they are never `name`.)
    let mut args = std::env::args_os();
    while let Some(a) = args.next() {
        let text = a.to_string_lossy();
        if text == name {
            let Some(value) = args.next() else {
                eprintln!("error: {name} needs a value");
                std::process::exit(2);
            };
            return Some(utf8(value));
        }
        if text.strip_prefix(name).is_some_and(|rest| rest.starts_with('=')) {
            return Some(utf8(a)[name.len() + 1..].to_owned());
        }
    }
    None
}

/// Stops the example with an error and its usage if the command line holds anything but
/// `--screenshot PATH` and the value flags `flags` (each as `--name VALUE` or `--name=VALUE`),
/// and, with `positional` (their usage text, such as `[FILE.asf [FILE.amc]]`), arguments that
/// are not flags: a mistyped flag (`--cuont 500`) is not silently ignored, nor is a flag given
/// twice (`--count 5 --count 7`). `-h` or `--help` prints the usage and exits.
pub fn check_args(flags: &[&str], positional: Option<&str>) {
    let known = |a: &str| {
        std::iter::once("--screenshot")
            .chain(flags.iter().copied())
            .find(|&f| a == f || a.strip_prefix(f).is_some_and(|rest| rest.starts_with('=')))
    };
    let mut args = std::env::args_os();
    let program = args.next().map(PathBuf::from);
    let name = program.as_ref().and_then(|p| p.file_stem()).map_or("example".into(), |n| n.to_string_lossy());
    let mut usage = format!("usage: cargo run --release --example {name} --");
    if let Some(text) = positional {
        usage.push(' ');
        usage.push_str(text);
    }
    for flag in std::iter::once("--screenshot").chain(flags.iter().copied()) {
        let value = if flag == "--screenshot" { "PATH" } else { "VALUE" };
        usage.push_str(&format!(" [{flag} {value}]"));
    }
    let mut given = Vec::new();
    while let Some(a) = args.next() {
        let text = a.to_string_lossy();
        if text == "-h" || text == "--help" {
            println!("{usage}");
            std::process::exit(0);
        }
        match known(&text) {
            Some(flag) if given.contains(&flag) => {
                eprintln!("error: {flag} given twice\n{usage}");
                std::process::exit(2);
            }
            // The value is checked by `arg` (there, a missing one is an error too).
            Some(flag) => {
                given.push(flag);
                if text == flag {
                    args.next();
                }
            }
            // (`-x` is a mistyped flag too, not a file.)
            None if positional.is_some() && !text.starts_with('-') => {}
            None => {
                eprintln!("error: unknown argument {text}\n{usage}");
                std::process::exit(2);
            }
        }
    }
}

/// Window, renderer, picking, IK, gizmos and (optionally) the panel; the stage; and the
/// screenshot mode.
pub struct ExamplePlugin {
    /// Window title.
    pub title: &'static str,
    /// Add the egui panel.
    pub panel: bool,
    /// Where the camera looks from and at.
    pub camera: (Vec3, Vec3),
    /// The example's own value flags besides `--screenshot` (see [`check_args`]).
    pub flags: &'static [&'static str],
    /// The usage text of the arguments that are not flags (file paths) the example takes, if
    /// any.
    pub positional: Option<&'static str>,
    /// Side of the square ground, centred on the origin, metres.
    pub ground: f32,
}

impl Default for ExamplePlugin {
    fn default() -> Self {
        Self {
            title: "bevy_jacobian_ik",
            panel: true,
            camera: (Vec3::new(-1.0, 1.55, 2.4), Vec3::new(-0.15, 1.1, 0.0)),
            flags: &[],
            positional: None,
            ground: 60.0,
        }
    }
}

/// Frames to render before a screenshot is taken (llvmpipe needs a few to compile pipelines).
const SCREENSHOT_FRAME: u32 = 60;

#[derive(Resource)]
struct ScreenshotMode {
    path: PathBuf,
    frame: u32,
    taken_at: Option<u32>,
}

#[derive(Resource, Clone, Copy)]
struct CameraSpot(Vec3, Vec3);

#[derive(Resource, Clone, Copy)]
struct GroundSize(f32);

impl Plugin for ExamplePlugin {
    fn build(&self, app: &mut App) {
        // Read first: a bad flag stops the example before a window is opened.
        check_args(self.flags, self.positional);
        let screenshot_path = arg("--screenshot");
        // Checked before the window opens, as the flags are.
        let screenshot_mode = screenshot_path.map(|path| {
            // A picture left by an earlier run must not pass for this one's.
            let path = PathBuf::from(path);
            // Only PNG is written (the renderer's image encoder), and a path that cannot be
            // written is said now, not after the frames a screenshot waits for.
            if !path.extension().is_some_and(|e| e.eq_ignore_ascii_case("png")) {
                eprintln!(
                    "error: --screenshot writes PNG: give a path ending in .png, not {}",
                    path.display()
                );
                std::process::exit(2);
            }
            if let Err(e) = std::fs::remove_file(&path)
                && e.kind() != std::io::ErrorKind::NotFound
            {
                eprintln!("error: cannot remove the old {}: {e}", path.display());
                std::process::exit(2);
            }
            if let Err(e) = std::fs::File::create(&path).and_then(|_| std::fs::remove_file(&path)) {
                eprintln!("error: cannot write the screenshot {}: {e}", path.display());
                std::process::exit(2);
            }
            ScreenshotMode { path, frame: 0, taken_at: None }
        });
        app.add_plugins(DefaultPlugins.set(WindowPlugin {
            primary_window: Some(Window {
                title: self.title.into(),
                resolution: (1280u32, 720u32).into(),
                ..default()
            }),
            ..default()
        }))
        .add_plugins((MeshPickingPlugin, IkPlugin::default(), IkGizmosPlugin))
        .insert_resource(CameraSpot(self.camera.0, self.camera.1))
        .insert_resource(GroundSize(self.ground))
        .insert_resource(GlobalAmbientLight { brightness: 350.0, ..default() })
        .add_systems(Startup, stage);
        if self.panel {
            app.add_plugins(IkEguiPlugin::default());
        }
        if let Some(mode) = screenshot_mode {
            app.insert_resource(mode).add_systems(Update, screenshot);
        }
    }
}

fn stage(
    mut commands: Commands,
    spot: Res<CameraSpot>,
    ground: Res<GroundSize>,
    mut meshes: ResMut<Assets<Mesh>>,
    mut materials: ResMut<Assets<StandardMaterial>>,
) {
    commands.spawn((Camera3d::default(), Transform::from_translation(spot.0).looking_at(spot.1, Vec3::Y)));
    commands.spawn((
        DirectionalLight { illuminance: 9000.0, shadow_maps_enabled: true, ..default() },
        Transform::from_xyz(2.0, 4.0, 3.0).looking_at(Vec3::ZERO, Vec3::Y),
    ));
    commands.spawn((
        Mesh3d(meshes.add(Plane3d::default().mesh().size(ground.0, ground.0))),
        MeshMaterial3d(materials.add(StandardMaterial {
            base_color: Color::srgb(0.42, 0.45, 0.40),
            perceptual_roughness: 0.95,
            ..default()
        })),
        Pickable::IGNORE,
    ));
}

fn screenshot(mut commands: Commands, mut mode: ResMut<ScreenshotMode>, mut exit: MessageWriter<AppExit>) {
    mode.frame += 1;
    if mode.frame == SCREENSHOT_FRAME {
        let path = mode.path.clone();
        commands.spawn(Screenshot::primary_window()).observe(save_to_disk(path));
        mode.taken_at = Some(mode.frame);
    }
    // Give the capture a few frames to come back and be written.
    if mode.taken_at.is_some_and(|t| mode.frame > t + 20 && mode.path.is_file()) {
        exit.write(AppExit::Success);
    } else if mode.frame > SCREENSHOT_FRAME + 600 {
        error!("the screenshot {} was not written", mode.path.display());
        exit.write(AppExit::from_code(1));
    }
}

/// A draggable target sphere: drag it with the left mouse button in the plane facing the
/// camera.
pub fn spawn_target(
    commands: &mut Commands,
    meshes: &mut Assets<Mesh>,
    materials: &mut Assets<StandardMaterial>,
    position: Vec3,
    color: Color,
) -> Entity {
    let (mesh, material) = target_look(meshes, materials, color);
    let target = spawn_target_with(commands, mesh, material, position);
    commands.entity(target).observe(drag_target);
    target
}

/// The sphere mesh and glowing material of a target: make them once and share them between many
/// targets (see [`spawn_target_with`]), so that they draw in one batch.
pub fn target_look(
    meshes: &mut Assets<Mesh>,
    materials: &mut Assets<StandardMaterial>,
    color: Color,
) -> (Handle<Mesh>, Handle<StandardMaterial>) {
    let mesh = meshes.add(Sphere::new(0.035).mesh().uv(24, 16));
    let material = materials.add(StandardMaterial {
        base_color: color,
        emissive: LinearRgba::from(color) * 0.6,
        ..default()
    });
    (mesh, material)
}

/// A target sphere with a shared mesh and material, not draggable (for targets a system moves).
pub fn spawn_target_with(
    commands: &mut Commands,
    mesh: Handle<Mesh>,
    material: Handle<StandardMaterial>,
    position: Vec3,
) -> Entity {
    commands
        .spawn((
            Name::new("Target"),
            Mesh3d(mesh),
            MeshMaterial3d(material),
            Transform::from_translation(position),
            IkTarget::default(),
        ))
        .id()
}

/// Moves a dragged target in the plane through it that faces the camera. Works in world space
/// (the point under the pointer) and writes the local translation, so a parented target follows
/// the pointer too.
fn drag_target(
    drag: On<Pointer<Drag>>,
    mut transforms: Query<(&mut Transform, &GlobalTransform, Option<&ChildOf>)>,
    globals: Query<&GlobalTransform>,
    cameras: Query<(&Camera, &GlobalTransform)>,
) {
    if drag.button != PointerButton::Primary {
        return;
    }
    let Ok((camera, camera_transform)) = cameras.single() else { return };
    let Ok((mut transform, global, parent)) = transforms.get_mut(drag.entity) else { return };
    // A pointer dragged out of the window still reports positions: kept within the viewport, the
    // target stays on screen, where it can be grabbed again.
    let position = drag.pointer_location.position;
    let position = camera.logical_viewport_rect().map_or(position, |r| position.clamp(r.min, r.max));
    let Ok(ray) = camera.viewport_to_world(camera_transform, position) else { return };
    let plane = InfinitePlane3d::new(camera_transform.forward());
    let Some(distance) = ray.intersect_plane(global.translation(), plane) else { return };
    let world = ray.get_point(distance);
    let parent_world =
        parent.and_then(|p| globals.get(p.parent()).ok()).map_or(Affine3A::IDENTITY, |g| g.affine());
    transform.translation = parent_world.inverse().transform_point3(world);
}

/// Spawns the bundled humanoid. Its bones come from the IK extras in the file.
pub fn spawn_humanoid(commands: &mut Commands, assets: &AssetServer, transform: Transform) -> Entity {
    commands
        .spawn((
            Name::new("Humanoid"),
            WorldAssetRoot(assets.load(GltfAssetLabel::Scene(0).from_asset(HUMANOID))),
            transform,
        ))
        .id()
}

/// Which clip of the bundled humanoid to loop once its scene is ready (see [`play_clip`]).
#[derive(Component, Clone, Copy)]
pub struct PlayClip(pub usize);

/// An observer for a humanoid entity with [`PlayClip`]: loops that clip on every animation
/// player of its scene. Attach with `.observe(support::play_clip)`.
pub fn play_clip(
    ready: On<WorldInstanceReady>,
    clips: Query<&PlayClip>,
    mut commands: Commands,
    assets: Res<AssetServer>,
    mut graphs: ResMut<Assets<AnimationGraph>>,
    children: Query<&Children>,
    players: Query<(), With<AnimationPlayer>>,
) {
    let Ok(&PlayClip(clip)) = clips.get(ready.entity) else { return };
    let (graph, node): (AnimationGraph, AnimationNodeIndex) =
        AnimationGraph::from_clip(assets.load(GltfAssetLabel::Animation(clip).from_asset(HUMANOID)));
    let graph = graphs.add(graph);
    for e in children.iter_descendants(ready.entity) {
        if players.contains(e) {
            let mut player = AnimationPlayer::default();
            player.play(node).repeat();
            commands.entity(e).insert((player, AnimationGraphHandle(graph.clone())));
        }
    }
}
