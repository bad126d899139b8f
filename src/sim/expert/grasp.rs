//! Where and how the experts pinch an object ([`Grasp`]): a bowl by a rim stave, a mug or a
//! moka pot by its handle, anything else across its narrower side with the palm just above
//! its top; and the alternatives pick-and-place falls back on when the palm or a finger of
//! those would land on a neighbour (shifted along a box's long side, turned about an upright
//! cylinder's axis).

use super::geometry::{fingers_clear, half_extents, horizontal, palm_clear, Grasp, PartBox, PALM_ABOVE_TCP};
use crate::sim::predicates::{BodyState, Pose, Vec3};
use crate::sim::primitives::mat_vec;
use crate::sim::scene::{compose, parts_bounds, Model, Part, Primitive, MUG_WALLS};

/// Widest thing the fingers can pinch (m): the 8 cm stroke less a margin.
pub const MAX_PINCH_WIDTH: f64 = 0.074;
/// Lowest TCP height above a surface the hand may grasp at (m; the pads stop just above it).
const MIN_GRASP_HEIGHT: f64 = 0.008;
/// How far below a bowl's rim the TCP pinches a stave (m): the pads, reaching 6 mm past the
/// TCP, then cover the stave's top 2.2 cm.
const STAVE_GRASP_BELOW_RIM: f64 = 0.016;
/// How far below a handle's top the TCP pinches it (m), unless the palm would then reach the
/// body's top.
const HANDLE_GRASP_BELOW_TOP: f64 = 0.03;
/// Gap between the palm and the top of a body held by its handle (m).
const PALM_OVER_BODY_GAP: f64 = 0.002;
/// Gap between the palm and the top of a solid pinched across its body (m).
const PALM_OVER_TOP_GAP: f64 = 0.004;
/// The direction the default grasp lies in from the object's centre: toward the robot
/// (world -x), where the hand comes from.
pub(super) const TOWARD_ROBOT: [f64; 2] = [-1.0, 0.0];
/// An object counts as upright when its up axis's vertical component is at least this (cos
/// 8.1 degrees): only then is a pinch across its round body the same at every yaw.
const UPRIGHT: f64 = 0.99;
/// Turned grasps are tried at every multiple of a half turn divided by this (pi/8 steps).
const TURNS_PER_HALF_TURN: usize = 8;
/// How far short of a box's end the shifted grasps stop (m): the pads' 1 cm half width and
/// 5 mm to spare.
const SHIFT_END_MARGIN: f64 = 0.015;
/// Shortest shift worth trying (m): a box whose long half side is less than this past the
/// end margin is pinched at its centre only.
const MIN_SHIFT: f64 = 0.01;
/// The shifts tried along a box's long side, as fractions of the longest: half way first,
/// each side, then all the way.
const SHIFT_FRACTIONS: [f64; 4] = [-0.5, 0.5, -1.0, 1.0];

/// The grasp of `model` at `body`'s pose. `prefer` is a horizontal direction: of several
/// candidate points (a bowl's staves), the one lying most that way from the centre is taken
/// (default: toward the robot, world -x).
pub fn grasp_for(model: &Model, body: &BodyState, prefer: Option<[f64; 2]>) -> Option<Grasp> {
    let prefer = prefer.unwrap_or(TOWARD_ROBOT);
    grasp_candidates(model, body)
        .into_iter()
        .max_by(|a, b| preference(a, body, prefer).total_cmp(&preference(b, body, prefer)))
}

/// How far a grasp point lies in direction `prefer` from the body's origin.
pub(super) fn preference(g: &Grasp, body: &BodyState, prefer: [f64; 2]) -> f64 {
    (g.point[0] - body.pose.pos[0]) * prefer[0] + (g.point[1] - body.pose.pos[1]) * prefer[1]
}

/// Every grasp of `model` at `body`'s pose: one per rim stave for a bowl, else one.
pub fn grasp_candidates(model: &Model, body: &BodyState) -> Vec<Grasp> {
    let Some(link) = model.links.first() else { return vec![] };
    let parts = &link.parts;
    let pose = &body.pose;
    let height = body.local_max[2] - body.local_min[2];
    // A bowl: pinch a rim stave across its thickness (radially).
    let staves: Vec<_> = parts.iter().filter(|p| p.name.starts_with("stave")).collect();
    if !staves.is_empty() {
        return staves
            .iter()
            .map(|st| {
                let at = compose(pose, &Pose::at([st.centre[0], st.centre[1], 0.0])).pos;
                Grasp {
                    point: [at[0], at[1], pose.pos[2] + height - STAVE_GRASP_BELOW_RIM],
                    finger_axis: horizontal(mat_vec(&pose.rot, st.centre)),
                }
            })
            .collect();
    }
    single_grasp(model, body).into_iter().collect()
}

/// Every grasp pick and place may take of `body`: the candidates, then the shifted and the
/// turned ones.
pub(super) fn all_grasps(model: &Model, body: &BodyState) -> Vec<Grasp> {
    let candidates = grasp_candidates(model, body);
    let more: Vec<Grasp> = candidates
        .iter()
        .flat_map(|g| shifted_grasps(model, g).into_iter().chain(turned_grasps(model, body, g)))
        .collect();
    candidates.into_iter().chain(more).collect()
}

/// Whether some grasp of `body` has its palm column and its closing fingers' stroke clear.
pub(super) fn some_grasp_clear(parts: &[PartBox], model: &Model, body: &BodyState, object: &str) -> bool {
    grasp_candidates(model, body).iter().any(|g| grasp_clear(parts, object, g))
}

/// Whether grasp `g` of `object` has its palm column and its closing fingers' stroke clear.
pub(super) fn grasp_clear(parts: &[PartBox], object: &str, g: &Grasp) -> bool {
    palm_clear(parts, object, g) && fingers_clear(parts, object, g, [0.0; 3], true)
}

/// `g` turned about the vertical in steps of pi/8, for an upright cylinder without a handle,
/// which can be pinched across its body at any yaw: the palm, 18 cm along the finger axis,
/// then misses a taller neighbour (a ketchup bottle beside the alphabet soup).
pub(super) fn turned_grasps(model: &Model, body: &BodyState, g: &Grasp) -> Vec<Grasp> {
    let Some(link) = model.links.first() else { return vec![] };
    let cylinder = link.parts.iter().any(|p| p.name == "body" && matches!(p.primitive, Primitive::Cylinder { .. }));
    if !cylinder || link.parts.iter().any(|p| p.name == "handle") || body.pose.rot[2][2] < UPRIGHT {
        return vec![];
    }
    let a0 = g.finger_axis[1].atan2(g.finger_axis[0]);
    (1..TURNS_PER_HALF_TURN)
        .map(|k| {
            let a = a0 + k as f64 * std::f64::consts::PI / TURNS_PER_HALF_TURN as f64;
            Grasp { finger_axis: [a.cos(), a.sin()], ..*g }
        })
        .collect()
}

/// `g` moved along a one-part box's long side, half and all the way to where the pads stay
/// 5 mm inside its ends: the 18 cm palm, lying along the finger axis, then clears a neighbour
/// standing off one end (a tomato sauce can beside the cream cheese). Boxes only: a cylinder
/// pinched off its axis is held by a narrower chord.
pub(super) fn shifted_grasps(model: &Model, g: &Grasp) -> Vec<Grasp> {
    let Some([part]) = model.links.first().map(|l| l.parts.as_slice()) else { return vec![] };
    let Primitive::Box { half } = part.primitive else { return vec![] };
    let reach = half[0].max(half[1]) - SHIFT_END_MARGIN;
    if part.name != "body" || reach < MIN_SHIFT {
        return vec![];
    }
    let along = [-g.finger_axis[1], g.finger_axis[0]];
    SHIFT_FRACTIONS
        .map(|f| Grasp {
            point: [g.point[0] + along[0] * f * reach, g.point[1] + along[1] * f * reach, g.point[2]],
            ..*g
        })
        .to_vec()
}

/// The centre and half extents (link frame) of an object's body: its `body` part, or the
/// bounds of a mug's floor and wall staves.
fn body_extent(parts: &[Part]) -> Option<(Vec3, Vec3)> {
    if let Some(p) = parts.iter().find(|p| p.name == "body") {
        return Some((p.centre, half_extents(&p.primitive)));
    }
    if !parts.iter().any(|p| MUG_WALLS.contains(&p.name)) {
        return None;
    }
    let (lo, hi) = parts_bounds(parts.iter().filter(|p| p.name == "floor" || MUG_WALLS.contains(&p.name)));
    Some(([0, 1, 2].map(|i| (lo[i] + hi[i]) / 2.0), [0, 1, 2].map(|i| (hi[i] - lo[i]) / 2.0)))
}

/// The one grasp of an object without staves: by its handle when its body is too wide to
/// pinch, else across its body's narrower side.
pub(super) fn single_grasp(model: &Model, body: &BodyState) -> Option<Grasp> {
    let parts = &model.links.first()?.parts;
    let pose = &body.pose;
    let height = body.local_max[2] - body.local_min[2];
    let (body_centre, half) = body_extent(parts)?;
    // A handle when the body itself is too wide: pinch the handle across its thin side, high
    // enough that the palm clears the body's top.
    if 2.0 * half[0].min(half[1]) > MAX_PINCH_WIDTH {
        let handle = parts.iter().find(|p| p.name == "handle")?;
        let hh = half_extents(&handle.primitive);
        if 2.0 * hh[0].min(hh[1]) > MAX_PINCH_WIDTH {
            return None;
        }
        let thin_local = if hh[0] < hh[1] { [1.0, 0.0, 0.0] } else { [0.0, 1.0, 0.0] };
        let at = compose(pose, &Pose::at(handle.centre)).pos;
        let handle_top = handle.centre[2] + hh[2];
        let body_top = body_centre[2] + half[2];
        let z = (handle_top - HANDLE_GRASP_BELOW_TOP).max(body_top - PALM_ABOVE_TCP + PALM_OVER_BODY_GAP);
        return Some(Grasp {
            point: [at[0], at[1], pose.pos[2] + z],
            finger_axis: horizontal(mat_vec(&pose.rot, thin_local)),
        });
    }
    // A solid: across its narrower side, palm just above its top.
    let thin_local = if half[0] <= half[1] { [1.0, 0.0, 0.0] } else { [0.0, 1.0, 0.0] };
    let z = (height - PALM_ABOVE_TCP + PALM_OVER_TOP_GAP).max(MIN_GRASP_HEIGHT.min(height / 2.0));
    let c = compose(pose, &Pose::at([body_centre[0], body_centre[1], 0.0])).pos;
    Some(Grasp { point: [c[0], c[1], pose.pos[2] + z], finger_axis: horizontal(mat_vec(&pose.rot, thin_local)) })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::bddl::Problem;
    use crate::sim::predicates::WorldState;
    use crate::sim::scene::Scene;
    use crate::sim::suites::{SuiteId, Task};

    /// A can, a box and a mug on an empty table, and their poses.
    fn three_objects() -> (Scene, WorldState) {
        let text = "(define (problem LIBERO_Tabletop_Manipulation) (:domain robosuite) (:language test)
          (:regions (a (:target main_table) (:ranges ((-0.2 -0.2 -0.19 -0.19)))) (b (:target main_table) (:ranges ((0.0 0.0 0.01 0.01))))
                    (c (:target main_table) (:ranges ((0.2 0.2 0.21 0.21)))))
          (:fixtures main_table - table) (:objects alphabet_soup_1 - alphabet_soup cream_cheese_1 - cream_cheese white_yellow_mug_1 - white_yellow_mug)
          (:init (On alphabet_soup_1 main_table_a) (On cream_cheese_1 main_table_b) (On white_yellow_mug_1 main_table_c))
          (:goal (And (On alphabet_soup_1 main_table_a))))";
        let problem = Problem::parse(text, "test.bddl").unwrap();
        let task =
            Task::from_problem(SuiteId::LiberoGoal, 0, "test", problem, std::path::PathBuf::from("test.bddl")).unwrap();
        let scene = Scene::for_task(&task).unwrap();
        let world = scene.world_state(&scene.sample_layout(0).unwrap(), 0.001);
        (scene, world)
    }

    #[test]
    fn only_an_upright_can_is_turned_and_only_a_box_is_shifted() {
        let (scene, world) = three_objects();
        let grasps = |name: &str| {
            let (model, body) = (&scene.models[name], &world.bodies[name]);
            let first = single_grasp(model, body).unwrap();
            (first, turned_grasps(model, body, &first), shifted_grasps(model, &first))
        };
        let (can, turned, shifted) = grasps("alphabet_soup_1");
        assert_eq!(turned.len(), 7);
        assert!(shifted.is_empty());
        let a0 = can.finger_axis[1].atan2(can.finger_axis[0]);
        for (k, g) in turned.iter().enumerate() {
            assert_eq!(g.point, can.point);
            let a = g.finger_axis[1].atan2(g.finger_axis[0]);
            assert!(
                crate::sim::primitives::yaw_distance(a, a0 + (k + 1) as f64 * std::f64::consts::PI / 8.0) < 1e-12,
                "{k}: {a} from {a0}"
            );
        }
        let (cheese, turned, shifted) = grasps("cream_cheese_1");
        assert!(turned.is_empty());
        assert_eq!(shifted.len(), 4);
        let centre = world.bodies["cream_cheese_1"].pose.pos;
        for g in &shifted {
            assert_eq!((g.finger_axis, g.point[2]), (cheese.finger_axis, cheese.point[2]));
            let d = [g.point[0] - centre[0], g.point[1] - centre[1]];
            // Along the long side (across the finger axis), the pads 5 mm inside its ends.
            assert!((d[0] * g.finger_axis[0] + d[1] * g.finger_axis[1]).abs() < 1e-9);
            assert!(d[0].hypot(d[1]) <= 0.081 / 2.0 - 0.015 + 1e-9, "{d:?}");
        }
        let (_, turned, shifted) = grasps("white_yellow_mug_1");
        assert!(turned.is_empty() && shifted.is_empty(), "a mug is held by its handle");
    }
}
