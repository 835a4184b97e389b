//! The live tuning panel (feature `egui`): [`IkEguiPlugin`].
//!
//! One egui window lists the chains. For the selected chain it shows the start and end bones as
//! combo boxes of the skeleton's bone names (changing one rebuilds the chain), the target's
//! position, the solver and every setting, the live [`IkStatus`] and a convergence plot (error
//! against iteration of the latest solve, log scale). A bone inspector edits the selected bone's
//! degrees of freedom, limits (degrees) and stiffness, and "Reset pose" puts the skeleton's bones
//! back at their rest rotations. With the `gizmos` feature, checkboxes turn the debug drawing
//! ([`IkGizmos`](crate::debug::IkGizmos)) and each of its parts on and off.
//!
//! ```no_run
//! use bevy::prelude::*;
//! use bevy_jacobian_ik::prelude::*;
//! use bevy_jacobian_ik::ui::IkEguiPlugin;
//!
//! App::new()
//!     .add_plugins((DefaultPlugins, IkPlugin::default(), IkEguiPlugin::default()))
//!     // egui draws on a camera's window: the panel needs one.
//!     .add_systems(Startup, |mut commands: Commands| {
//!         commands.spawn(Camera3d::default());
//!     })
//!     .run();
//! ```

use bevy::ecs::entity::EntityHashSet;
use bevy::prelude::*;
use bevy_egui::{EguiContexts, EguiPlugin, EguiPostUpdateSet, EguiPrimaryContextPass, egui};
use egui_plot::{Line, Plot, PlotPoints, Points};

use crate::components::{
    Bone, IkChain, IkChainByName, IkPriority, IkRoot, IkSolver, IkStatus, IkStopReason, IkTarget,
};
use crate::solver::{Dof, MAX_DEPTH, euler_factors, find_path};

/// Adds the tuning panel (and `bevy_egui`'s `EguiPlugin` when the app has none yet: add yours
/// before this plugin, since adding it twice panics).
///
/// The panel runs in `PostUpdate` before [`IkSystems::Prepare`](crate::plugin::IkSystems::Prepare), so
/// what it edits (targets, limits, settings, a pose reset) is solved in the same frame, and it
/// shows the statuses of the frame before. It records the shown chain's error history while the
/// chain is selected (switching [`IkChain::record_errors`] on, and back off when another is
/// selected, unless the chain had it on already).
#[derive(Debug, Clone, Default)]
pub struct IkEguiPlugin {
    /// Start with the window collapsed.
    pub collapsed: bool,
}

impl Plugin for IkEguiPlugin {
    fn build(&self, app: &mut App) {
        if !app.is_plugin_added::<EguiPlugin>() {
            app.add_plugins(EguiPlugin::default());
        }
        app.insert_resource(IkPanel { collapsed: self.collapsed, ..IkPanel::default() })
            .init_resource::<PanelRecording>()
            .configure_sets(PostUpdate, EguiPostUpdateSet::EndPass.before(crate::plugin::IkSystems::Prepare))
            .add_systems(EguiPrimaryContextPass, panel);
    }
}

/// The chain whose error recording the panel switched on (switched off again when another chain
/// is selected).
#[derive(Resource, Debug, Default)]
struct PanelRecording(Option<Entity>);

/// What the panel shows: the selected chain and bone. Set it to select from code.
#[derive(Resource, Debug, Clone, Default)]
pub struct IkPanel {
    /// The chain being tuned (the first one when `None`).
    pub chain: Option<Entity>,
    /// The bone in the inspector (the chain's end when `None`).
    pub bone: Option<Entity>,
    /// Start with the window collapsed.
    pub collapsed: bool,
}

/// The joints of the skeleton that holds `entity`, depth first from its root: up to an
/// [`IkRoot`] (a character under a level lists its own bones, not the level's) or to `top` (a
/// by-name chain's character). Named ones by name; with `unnamed`, the others by entity id (a
/// procedural rig; a by-name chain can only take names).
fn skeleton_bones(
    entity: Entity,
    top: Option<Entity>,
    unnamed: bool,
    parents: &Query<&ChildOf>,
    children: &Query<&Children>,
    names: &Query<&Name>,
    roots: &Query<(), With<IkRoot>>,
) -> Vec<(Entity, String)> {
    // (Bounded, and each entity listed once: a `ChildOf` cycle, which the solver reports, must
    // not hang the panel.)
    let mut root = entity;
    for _ in 0..MAX_DEPTH {
        if Some(root) == top || roots.contains(root) {
            break;
        }
        let Ok(p) = parents.get(root) else { break };
        root = p.parent();
    }
    let mut out = Vec::new();
    let mut seen = EntityHashSet::default();
    let mut stack = vec![root];
    while let Some(e) = stack.pop() {
        if !seen.insert(e) {
            continue;
        }
        match names.get(e) {
            Ok(name) => out.push((e, name.to_string())),
            Err(_) if unnamed => out.push((e, e.to_string())),
            Err(_) => {}
        }
        if let Ok(c) = children.get(e) {
            stack.extend(c.iter().rev());
        }
    }
    out
}

/// The bone nearest a chain's end that has a `Bone` (`is_bone`), up to its start (the end itself
/// often has none); the end when there is none. At most [`MAX_DEPTH`] steps up (a `ChildOf` cycle
/// above the end need not hold the start).
fn nearest_bone(
    chain: &IkChain,
    parent_of: impl Fn(Entity) -> Option<Entity>,
    is_bone: impl Fn(Entity) -> bool,
) -> Entity {
    core::iter::successors(Some(chain.end), |&e| parent_of(e))
        .take(MAX_DEPTH)
        .take_while(|&e| e != chain.start)
        .chain([chain.start])
        .find(|&e| is_bone(e))
        .unwrap_or(chain.end)
}

fn label_of(entity: Entity, bones: &[(Entity, String)]) -> String {
    bones.iter().find(|(e, _)| *e == entity).map_or_else(|| entity.to_string(), |(_, n)| n.clone())
}

fn bone_combo(ui: &mut egui::Ui, id: &str, current: &mut Entity, bones: &[(Entity, String)]) -> bool {
    let mut changed = false;
    egui::ComboBox::from_id_salt(id).selected_text(label_of(*current, bones)).height(320.0).show_ui(
        ui,
        |ui| {
            for (e, name) in bones {
                changed |= ui.selectable_value(current, *e, name).changed();
            }
        },
    );
    changed
}

/// The axis each angle of an Euler order turns about, as the inspector labels it: angle 0 of
/// `ZXYEx` turns about Z, so its checkbox reads "z".
fn angle_labels(order: EulerRot) -> [&'static str; 3] {
    let mut labels = ["x", "y", "z"];
    for factor in euler_factors(order) {
        labels[factor.angle] = ["x", "y", "z"][factor.axis];
    }
    labels
}

fn solver_name(s: &IkSolver) -> &'static str {
    match s {
        IkSolver::PseudoInverse { .. } => "Pseudo-inverse (SVD)",
        IkSolver::DampedLeastSquares { .. } => "Damped least squares",
        IkSolver::SelectivelyDamped { .. } => "Selectively damped",
        IkSolver::Transpose => "Jacobian transpose",
    }
}

/// What the panel reads of each chain.
type ChainRow = (
    Entity,
    &'static mut IkChain,
    &'static IkStatus,
    Option<&'static Name>,
    Option<&'static mut IkChainByName>,
);

#[expect(clippy::too_many_arguments, reason = "a UI system reads many queries")]
fn panel(
    mut contexts: EguiContexts,
    mut state: ResMut<IkPanel>,
    mut recording: ResMut<PanelRecording>,
    mut chains: Query<ChainRow>,
    mut bones: Query<&mut Bone>,
    mut transforms: Query<&mut Transform>,
    mut targets: Query<&mut IkTarget>,
    parents: Query<&ChildOf>,
    children: Query<&Children>,
    names: Query<&Name>,
    roots: Query<(), With<IkRoot>>,
    globals: Query<&GlobalTransform>,
    #[cfg(feature = "gizmos")] mut gizmos: Option<ResMut<GizmoConfigStore>>,
) -> Result {
    let ctx = contexts.ctx_mut()?;
    let mut chain_ids: Vec<(Entity, String)> = chains
        .iter()
        .map(|(e, c, _, name, _)| {
            (
                e,
                name.map_or_else(|| format!("chain {e}"), |n| format!("{n}"))
                    + &format!(" ({})", names.get(c.end).map_or("?", |n| n.as_str())),
            )
        })
        .collect();
    // In spawn order (the entity's index; `Entity`'s own order is the reverse for new entities).
    chain_ids.sort_by_key(|(e, _)| (e.index_u32(), e.generation().to_bits()));
    if state.chain.is_none_or(|c| !chain_ids.iter().any(|(e, _)| *e == c)) {
        state.chain = chain_ids.first().map(|(e, _)| *e);
    }
    // As tall as the window lets it be, and scrolling when it needs more (a full-body chain's
    // panel is about 760 points tall, more than a 720-pixel window). (Without a default height
    // a scrolling window starts about 400 points tall; the panel is made while the scene may
    // still be loading, so with no chain to show it is that tall too.)
    let height = ctx.content_rect().height();
    let window = egui::Window::new("IK")
        .default_open(!state.collapsed)
        .default_width(330.0)
        .default_height(height)
        .max_height(height)
        .vscroll(true);
    window.show(ctx, |ui| {
        let Some(selected) = state.chain else {
            ui.label("No IkChain in the world.");
            return;
        };
        egui::ComboBox::from_label("chain").selected_text(label_of(selected, &chain_ids)).show_ui(ui, |ui| {
            for (e, label) in &chain_ids {
                if ui.selectable_label(*e == selected, label).clicked() {
                    state.chain = Some(*e);
                    state.bone = None;
                }
            }
        });
        if let Some(previous) = recording.0.filter(|&c| c != selected) {
            if let Ok((_, mut chain, ..)) = chains.get_mut(previous) {
                chain.record_errors = false;
            }
            recording.0 = None;
        }
        let Ok((_, mut chain, status, _, mut by_name)) = chains.get_mut(selected) else { return };
        if !chain.record_errors {
            chain.record_errors = true;
            recording.0 = Some(selected);
        }
        let top = by_name.as_ref().map(|b| b.character);
        let skeleton = skeleton_bones(chain.start, top, top.is_none(), &parents, &children, &names, &roots);
        // The chain's world length (start to end through the common ancestor): what an epsilon
        // set by hand starts from, as the solver's default is relative to it.
        let length = find_path(chain.start, chain.end, |e| parents.get(e).ok().map(ChildOf::parent)).map_or(
            1.0,
            |path| {
                let points: Vec<Vec3> = path
                    .up
                    .iter()
                    .chain([&path.common_ancestor])
                    .chain(&path.down)
                    .filter_map(|&e| globals.get(e).ok().map(GlobalTransform::translation))
                    .collect();
                let length: f32 = points.windows(2).map(|w| w[0].distance(w[1])).sum();
                if length.is_finite() && length > 0.0 { length } else { 1.0 }
            },
        );
        let template_before = by_name.as_ref().map(|b| b.chain.clone());

        egui::Grid::new("ik_chain_grid").num_columns(2).show(ui, |ui| {
            ui.label("start bone");
            let mut start = chain.start;
            let start_changed = bone_combo(ui, "start", &mut start, &skeleton);
            ui.end_row();
            ui.label("end bone");
            let mut end = chain.end;
            let end_changed = bone_combo(ui, "end", &mut end, &skeleton);
            ui.end_row();
            if start_changed || end_changed {
                chain.start = start;
                chain.end = end;
                state.bone = None;
                if let Some(by_name) = by_name.as_mut() {
                    by_name.start = label_of(start, &skeleton);
                    by_name.end = label_of(end, &skeleton);
                }
            }
            ui.label("target");
            if let Ok(mut t) = transforms.get_mut(chain.target) {
                ui.horizontal(|ui| {
                    let mut p = t.translation;
                    for axis in 0..3 {
                        ui.add(egui::DragValue::new(&mut p[axis]).speed(0.005).fixed_decimals(3));
                    }
                    // A typed `inf` (or `1e39`) is not taken: a target at infinity could not be
                    // dragged back (the drag plane through it has no intersection). Any finite
                    // place is, however far (the solvers work relative to the character).
                    if p != t.translation && p.is_finite() {
                        t.translation = p;
                    }
                });
            } else {
                ui.label("(missing)");
            }
            ui.end_row();
            if let Ok(mut target) = targets.get_mut(chain.target) {
                ui.label("target rotation weight");
                let (response, w) = slider(ui, target.rotation_weight, 0.0..=4.0, |s| s);
                response
                    .on_hover_text("0: position only; above 0 the end bone also takes the target's rotation");
                if let Some(w) = w {
                    target.rotation_weight = w;
                }
                ui.end_row();
            }
            ui.label("priority");
            let mut priority = chain.priority;
            ui.horizontal(|ui| {
                ui.selectable_value(&mut priority, IkPriority::Primary, "primary");
                ui.selectable_value(&mut priority, IkPriority::Secondary, "secondary");
            });
            if priority != chain.priority {
                chain.priority = priority;
            }
            ui.end_row();
            if let Some(pole) = chain.pole {
                ui.label("pole");
                ui.label(names.get(pole).map_or_else(|_| format!("{pole}"), |n| n.to_string()));
                ui.end_row();
            }
            if let Some(axis) = chain.aim {
                ui.label("look-at axis");
                ui.label(format!("{axis}"));
                ui.end_row();
            }
            ui.label("solver");
            let mut solver = chain.solver;
            egui::ComboBox::from_id_salt("solver").selected_text(solver_name(&solver)).show_ui(ui, |ui| {
                for s in [
                    IkSolver::damped_least_squares(),
                    IkSolver::pseudo_inverse(),
                    IkSolver::selectively_damped(),
                    IkSolver::Transpose,
                ] {
                    let same = core::mem::discriminant(&s) == core::mem::discriminant(&solver);
                    if ui.selectable_label(same, solver_name(&s)).clicked() && !same {
                        solver = s;
                    }
                }
            });
            ui.end_row();
            if status.full_body {
                ui.label("");
                ui.label("solved full-body: damped least squares").on_hover_text(
                    "This chain is solved with others (or alone, for its orientation, look-at, pole, \
                     a pin or root motion) as one full-body problem. It always damps, with the \
                     settings of the problem's first chain (its λ when that chain's solver is damped \
                     least squares, else the default λ): the others' solver settings do not apply.",
                );
                ui.end_row();
                if let Some(first) = status.settings_from.filter(|&first| first != selected) {
                    ui.label("");
                    let tune = ui.button(format!("settings from {}: tune", label_of(first, &chain_ids)));
                    if tune
                        .on_hover_text(
                            "the set is solved with its first chain's step, epsilon, iterations, \
                             restarts, rest-pose pull, limits and damping: this chain's own do not apply",
                        )
                        .clicked()
                    {
                        state.chain = Some(first);
                        state.bone = None;
                    }
                    ui.end_row();
                }
            }
            match &mut solver {
                IkSolver::DampedLeastSquares { lambda } => {
                    ui.label("damping λ (× reach)");
                    let edit =
                        slider(ui, *lambda, 0.0..=1.0, |s| s.logarithmic(true).smallest_positive(1e-4));
                    *lambda = edit.1.unwrap_or(*lambda);
                    ui.end_row();
                }
                IkSolver::PseudoInverse { threshold } => {
                    ui.label("σ threshold (× σmax)");
                    let edit = slider(ui, *threshold, 1e-6..=0.1, |s| s.logarithmic(true));
                    *threshold = edit.1.unwrap_or(*threshold);
                    ui.end_row();
                }
                IkSolver::SelectivelyDamped { gamma_max } => {
                    ui.label("γmax (rad)");
                    *gamma_max =
                        slider(ui, *gamma_max, 0.01..=core::f32::consts::PI, |s| s).1.unwrap_or(*gamma_max);
                    ui.end_row();
                }
                IkSolver::Transpose => {}
            }
            if solver != chain.solver {
                chain.solver = solver;
            }
            ui.label("step");
            if let Some(step) = slider(ui, chain.step, 0.05..=1.0, |s| s).1 {
                chain.step = step;
            }
            ui.end_row();
            ui.label("epsilon (m)");
            ui.horizontal(|ui| {
                let mut auto = chain.epsilon.is_none();
                if ui.checkbox(&mut auto, "auto").changed() {
                    // From the default, 1e-3 of the chain's length (a ×100 rig's arm is 42 m).
                    chain.epsilon = if auto { None } else { Some(1e-3 * length) };
                }
                if let Some(e) = chain.epsilon
                    && let Some(e) = slider(ui, e, 1e-5 * length..=0.05 * length, |s| s.logarithmic(true)).1
                {
                    chain.epsilon = Some(e);
                }
            });
            ui.end_row();
            ui.label("max iterations");
            if let Some(n) = slider(ui, chain.max_iterations, 1..=500, |s| s).1 {
                chain.max_iterations = n;
            }
            ui.end_row();
            ui.label("restarts");
            let (response, n) = slider(ui, chain.restarts, 0..=16, |s| s);
            response.on_hover_text(
                "other poses tried when a solve stalls short of the target; a chain its limits \
                 keep from the target spends up to max iterations on them every frame (a \
                 full-body set takes its first chain's value)",
            );
            if let Some(n) = n {
                chain.restarts = n;
            }
            ui.end_row();
            ui.label("joint limits");
            let mut use_limits = chain.use_limits;
            if ui.checkbox(&mut use_limits, "on").changed() {
                chain.use_limits = use_limits;
            }
            ui.end_row();
            ui.label("rest-pose weight");
            if let Some(w) = slider(ui, chain.rest_weight, 0.0..=1.0, |s| s).1 {
                chain.rest_weight = w;
            }
            ui.end_row();
            ui.label("settle iterations");
            let (response, n) = slider(ui, chain.settle_iterations, 0..=100, |s| s);
            response.on_hover_text(
                "most iterations per frame the rest-pose pull goes on once the target is reached",
            );
            if let Some(n) = n {
                chain.settle_iterations = n;
            }
            ui.end_row();
            ui.label("blend weight");
            if let Some(w) = slider(ui, chain.weight, 0.0..=1.0, |s| s).1 {
                chain.weight = w;
            }
            ui.end_row();
        });
        // A by-name chain is made again from its template (the character disabled and enabled,
        // the model swapped): every edit goes into the template too, without the panel's own
        // error recording.
        if let (Some(by_name), Some(before)) = (by_name.as_mut(), template_before) {
            // (Its bones and target are found by name, and recording is the panel's own.)
            let template = IkChain {
                start: before.start,
                end: before.end,
                target: before.target,
                record_errors: before.record_errors,
                ..chain.clone()
            };
            // (Compared as text too: a NaN in the template, which never equals itself, would
            // otherwise write it every frame and make the chain be looked up again.)
            if template != before && format!("{template:?}") != format!("{before:?}") {
                by_name.chain = template;
            }
        }

        ui.separator();
        let colour =
            if status.reached { egui::Color32::LIGHT_GREEN } else { egui::Color32::from_rgb(255, 170, 90) };
        ui.colored_label(
            colour,
            format!(
                "{}  error {:.2e} m  {} iteration{}{}{}",
                if status.reached { "reached" } else { "not reached" },
                status.error,
                status.iterations,
                if status.iterations == 1 { "" } else { "s" },
                match status.restarts {
                    0 => String::new(),
                    1 => ", 1 restart".to_owned(),
                    n => format!(", {n} restarts"),
                },
                // Why a solve that did not reach stopped (the last one run, for a repeat).
                match (status.stop, status.reached) {
                    (_, true) | (None | Some(IkStopReason::Reached), _) => String::new(),
                    (Some(stop), false) => format!(
                        "  ({}{})",
                        match stop {
                            IkStopReason::OutOfReach => "out of reach",
                            IkStopReason::Stalled => "stalled",
                            _ => "iterations ran out",
                        },
                        if status.repeated { "; nothing changed since" } else { "" }
                    ),
                }
            ),
        );
        if let Some(problem) = status.problem {
            ui.colored_label(egui::Color32::LIGHT_RED, problem.to_string());
        }
        // Error before each iteration and after the last, log scale. Markers as well as the line:
        // a chain solved again from its settled pose takes 0 iterations, a single point.
        let points: Vec<[f64; 2]> = status
            .errors
            .iter()
            .enumerate()
            .map(|(i, e)| [i as f64, f64::from(e.max(1e-9)).log10()])
            .collect();
        Plot::new("convergence")
            .height(120.0)
            .allow_drag(false)
            .allow_zoom(false)
            .allow_scroll(false)
            .x_axis_label("iteration")
            .y_axis_label("error (m)")
            .y_axis_formatter(|mark, _| format!("{:.0e}", 10f64.powf(mark.value)))
            .show(ui, |plot| {
                let colour = egui::Color32::from_rgb(230, 110, 90);
                plot.line(Line::new("error", PlotPoints::from(points.clone())).color(colour));
                plot.points(Points::new("error", PlotPoints::from(points)).radius(2.5).color(colour));
            });

        ui.separator();
        // The bone inspector.
        let movable: Vec<(Entity, String)> =
            skeleton.iter().filter(|(e, _)| bones.contains(*e)).cloned().collect();
        // By default the bone nearest the end that has a `Bone` (the end itself often has none).
        let nearest =
            nearest_bone(&chain, |e| parents.get(e).ok().map(ChildOf::parent), |e| bones.contains(e));
        let mut bone = state.bone.filter(|b| bones.contains(*b)).unwrap_or(nearest);
        ui.horizontal(|ui| {
            ui.label("bone");
            if bone_combo(ui, "bone", &mut bone, &movable) {
                state.bone = Some(bone);
            }
        });
        if let Ok(mut b) = bones.get_mut(bone) {
            let mut edited = b.clone();
            let labels = angle_labels(edited.euler);
            ui.horizontal(|ui| {
                ui.label(format!("DOF ({:?})", edited.euler));
                for (axis, label) in labels.iter().enumerate() {
                    let mut free = edited.dof.has(axis);
                    if ui.checkbox(&mut free, *label).changed() {
                        let bit = Dof::from_bits(1 << axis);
                        edited.dof = if free {
                            edited.dof | bit
                        } else {
                            Dof::from_bits(edited.dof.bits() & !bit.bits())
                        };
                    }
                }
            });
            egui::Grid::new("ik_limits_grid").num_columns(3).show(ui, |ui| {
                for (axis, label) in labels.iter().enumerate() {
                    if !edited.dof.has(axis) {
                        continue;
                    }
                    let lo =
                        if edited.min[axis].is_finite() { edited.min[axis].to_degrees() } else { -180.0 };
                    let hi = if edited.max[axis].is_finite() { edited.max[axis].to_degrees() } else { 180.0 };
                    ui.label(format!("{label} min/max (°)"));
                    let new_lo = slider(ui, lo, -180.0..=180.0, |s| s.fixed_decimals(0)).1;
                    let new_hi = slider(ui, hi, -180.0..=180.0, |s| s.fixed_decimals(0)).1;
                    (edited.min[axis], edited.max[axis]) = edit_limits(
                        (edited.min[axis], edited.max[axis]),
                        new_lo.map(f32::to_radians),
                        new_hi.map(f32::to_radians),
                    );
                    ui.end_row();
                }
                ui.label("stiffness");
                ui.horizontal(|ui| {
                    for axis in 0..3 {
                        if let Some(v) = drag_value(ui, edited.stiffness[axis], 0.05..=100.0, 0.05) {
                            edited.stiffness[axis] = v;
                        }
                    }
                });
                ui.end_row();
            });
            if edited != *b {
                *b = edited;
            }
        }
        if ui.button("Reset pose").clicked() {
            for (e, _) in &movable {
                if let (Ok(mut b), Ok(mut t)) = (bones.get_mut(*e), transforms.get_mut(*e)) {
                    // (A rest not captured yet, or one the chain reports as invalid, is left.)
                    b.reset_to_rest(&mut t);
                }
            }
        }
        // (Passed as the `ResMut`: only an edit marks the store changed.)
        #[cfg(feature = "gizmos")]
        if let Some(store) = gizmos.take() {
            gizmo_toggles(ui, store);
        }
    });
    Ok(())
}

/// Checkboxes for what [`IkGizmos`](crate::debug::IkGizmos) draws (when its drawing is added).
#[cfg(feature = "gizmos")]
fn gizmo_toggles(ui: &mut egui::Ui, mut store: impl core::ops::DerefMut<Target = GizmoConfigStore>) {
    // Absent unless the debug drawing was added.
    let Some((config, ik)) = store.get_config::<crate::debug::IkGizmos>() else { return };
    let mut edited = (config.enabled, ik.clone());
    ui.separator();
    ui.horizontal_wrapped(|ui| {
        ui.checkbox(&mut edited.0, "gizmos");
        ui.add_enabled_ui(edited.0, |ui| {
            ui.checkbox(&mut edited.1.bones, "bones");
            ui.checkbox(&mut edited.1.target, "target");
            ui.checkbox(&mut edited.1.effector, "effector");
            ui.checkbox(&mut edited.1.limits, "hinge limits");
        });
    });
    // Written only on an edit, so showing the panel changes nothing.
    if (edited.0 != config.enabled || edited.1 != *ik)
        && let Some((config, ik)) = store.get_config_mut::<crate::debug::IkGizmos>()
    {
        config.enabled = edited.0;
        *ik = edited.1;
    }
}

/// A limit pair after the user moved its min slider to `lo` or its max slider to `hi`
/// (radians): only the side moved changes, so an unlimited other side (shown as ±180°) stays
/// unlimited, and a side dragged past the other pushes it along. A side dragged to its end of
/// the slider (−180° for min, 180° for max) is unlimited again.
fn edit_limits((mut min, mut max): (f32, f32), lo: Option<f32>, hi: Option<f32>) -> (f32, f32) {
    use core::f32::consts::PI;
    if let Some(lo) = lo {
        min = if lo <= -PI { f32::NEG_INFINITY } else { lo };
        max = max.max(min);
    }
    if let Some(hi) = hi {
        max = if hi >= PI { f32::INFINITY } else { hi };
        min = min.min(max);
    }
    (min, max)
}

/// A slider over a copy of `value`: returns the response and, when the user changed it, the new
/// value. Only edits are clamped to `range` (a value set in code outside it is shown and kept
/// as it is: egui's default clamps it as soon as the slider is drawn), and the caller writes
/// the component only on a change, so showing the panel marks nothing changed.
fn slider<N: egui::emath::Numeric>(
    ui: &mut egui::Ui,
    mut value: N,
    range: core::ops::RangeInclusive<N>,
    style: impl FnOnce(egui::Slider<'_>) -> egui::Slider<'_>,
) -> (egui::Response, Option<N>) {
    let response = ui.add(style(egui::Slider::new(&mut value, range).clamping(egui::SliderClamping::Edits)));
    let changed = response.changed();
    (response, changed.then_some(value))
}

/// A drag value on a copy of `value`, like [`slider`]: `Some` only when the user edited it, and
/// only edits are clamped to `range` (an infinite stiffness, which locks an angle, stays as it is
/// until the user drags it).
fn drag_value(
    ui: &mut egui::Ui,
    mut value: f32,
    range: core::ops::RangeInclusive<f32>,
    speed: f32,
) -> Option<f32> {
    let widget = egui::DragValue::new(&mut value).speed(speed).range(range).clamp_existing_to_range(false);
    ui.add(widget).changed().then_some(value)
}

#[cfg(test)]
mod tests {
    use super::{drag_value, slider};
    use bevy_egui::egui;

    /// Draws one slider in a headless egui frame and returns what the helper reported.
    fn draw(value: f32) -> Option<f32> {
        let ctx = egui::Context::default();
        let mut out = None;
        let mut output = ctx.run_ui(egui::RawInput::default(), |ui| {
            out = slider(ui, value, 0.05..=1.0, |s| s).1;
        });
        // (Nothing renders the font atlas here.)
        output.textures_delta.clear();
        out
    }

    #[test]
    fn drawing_a_slider_changes_nothing() {
        // The hazard: a slider drawn over a field with egui's default clamping sets a value
        // outside its range (a step of 2.0 set in code) to the range's end, unasked. The panel
        // drew its sliders over the chain's own fields, so showing a chain changed it (and
        // marked it changed every frame).
        let ctx = egui::Context::default();
        let mut step = 2.0f32;
        let mut output = ctx.run_ui(egui::RawInput::default(), |ui| {
            ui.add(egui::Slider::new(&mut step, 0.05..=1.0));
        });
        output.textures_delta.clear();
        assert_eq!(step, 1.0, "egui's default clamping");
        // The helper: in range and outside it, no edit, no new value.
        for value in [0.5, 2.0, 0.01] {
            assert_eq!(draw(value), None, "{value}");
        }
    }

    #[cfg(feature = "gizmos")]
    #[test]
    fn the_gizmo_toggles_show_the_config_and_change_nothing_unasked() {
        use bevy::gizmos::config::{GizmoConfig, GizmoConfigStore};

        use crate::debug::IkGizmos;
        let ctx = egui::Context::default();
        // Without the debug drawing there is nothing to show.
        let mut empty = GizmoConfigStore::default();
        let mut output = ctx.run_ui(egui::RawInput::default(), |ui| super::gizmo_toggles(ui, &mut empty));
        output.textures_delta.clear();
        assert!(empty.get_config::<IkGizmos>().is_none());
        let mut store = GizmoConfigStore::default();
        let ik = IkGizmos { limits: true, effector: false, ..IkGizmos::default() };
        store.insert(GizmoConfig::default(), ik.clone());
        let mut output = ctx.run_ui(egui::RawInput::default(), |ui| super::gizmo_toggles(ui, &mut store));
        output.textures_delta.clear();
        assert_eq!(store.config::<IkGizmos>().1, &ik, "drawing the toggles changes nothing");
    }

    #[test]
    fn editing_one_side_of_a_limit_keeps_the_other() {
        use super::edit_limits;
        let inf = f32::INFINITY;
        assert_eq!(edit_limits((-inf, inf), Some(-0.5), None), (-0.5, inf), "max stays unlimited");
        assert_eq!(edit_limits((-inf, inf), None, Some(1.0)), (-inf, 1.0), "min stays unlimited");
        assert_eq!(edit_limits((-1.0, 1.0), Some(1.5), None), (1.5, 1.5), "min pushes max");
        assert_eq!(edit_limits((-1.0, 1.0), None, Some(-2.0)), (-2.0, -2.0), "max pushes min");
        assert_eq!(edit_limits((-1.0, 1.0), None, None), (-1.0, 1.0), "no edit, no change");
        // Dragged to the slider's end (±180°, as an unlimited side is shown): unlimited again.
        let pi = core::f32::consts::PI;
        assert_eq!(edit_limits((-1.0, 1.0), Some(-pi), None), (-inf, 1.0), "min unlimited again");
        assert_eq!(edit_limits((-1.0, 1.0), None, Some(pi)), (-1.0, inf), "max unlimited again");
        assert_eq!(edit_limits((-1.0, 1.0), Some(pi), None), (pi, pi), "min at +180 pushes max along");
    }

    #[test]
    fn drawing_a_drag_value_changes_nothing() {
        // The same hazard with egui's drag values, which clamp what they show by default: an
        // infinite stiffness (a locked angle) shown in the panel became 100, unlocking it.
        let ctx = egui::Context::default();
        let mut stiffness = f32::INFINITY;
        let mut output = ctx.run_ui(egui::RawInput::default(), |ui| {
            ui.add(egui::DragValue::new(&mut stiffness).range(0.05..=100.0));
        });
        output.textures_delta.clear();
        assert_eq!(stiffness, 100.0, "egui's default clamping");
        for value in [1.0, f32::INFINITY, 0.01] {
            let mut out = Some(f32::NAN);
            let mut output = ctx.run_ui(egui::RawInput::default(), |ui| {
                out = drag_value(ui, value, 0.05..=100.0, 0.05);
            });
            output.textures_delta.clear();
            assert_eq!(out, None, "{value}");
        }
    }

    #[test]
    fn a_childof_cycle_does_not_hang_the_bone_lists() {
        use super::{IkChain, IkRoot, nearest_bone, skeleton_bones};
        use bevy::ecs::system::RunSystemOnce;
        use bevy::prelude::*;
        // a ↔ b, a cycle with no `IkRoot` on it, and c below b; a chain from c up to a bone `d`
        // that is not on the way (the upward walk from c never meets it).
        let mut world = World::new();
        let a = world.spawn(Name::new("a")).id();
        let b = world.spawn((Name::new("b"), ChildOf(a))).id();
        world.entity_mut(a).insert(ChildOf(b));
        let c = world.spawn((Name::new("c"), ChildOf(b))).id();
        let d = world.spawn(Name::new("d")).id();
        let listed = world
            .run_system_once(
                move |parents: Query<&ChildOf>,
                      children: Query<&Children>,
                      names: Query<&Name>,
                      roots: Query<(), With<IkRoot>>| {
                    skeleton_bones(c, None, true, &parents, &children, &names, &roots)
                },
            )
            .expect("runs");
        let mut names: Vec<&str> = listed.iter().map(|(_, n)| n.as_str()).collect();
        names.sort_unstable();
        assert_eq!(names, ["a", "b", "c"], "each entity of the cycle once");
        let parent_of = |e: Entity| world.get::<ChildOf>(e).map(ChildOf::parent);
        let chain = IkChain::new(d, c, Entity::PLACEHOLDER);
        assert_eq!(nearest_bone(&chain, parent_of, |e| e == d), d, "the start when no bone is met");
        assert_eq!(nearest_bone(&chain, parent_of, |e| e == a), a);
    }
}
