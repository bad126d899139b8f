//! Success predicates for LIBERO goals, evaluated on a plain world state that any backend
//! (Rapier, MuJoCo, a hand-built test) can fill in.
//!
//! Semantics follow LIBERO's `libero/libero/envs/predicates/base_predicates.py`,
//! `object_states/base_object_states.py`, `objects/site_object.py`, `objects/target_zones.py`
//! and the thresholds in `objects/articulated_objects.py`. Positions are body origins
//! (LIBERO's `body_xpos`); in our scenes (`scene.rs`) a body's origin is the centre of its
//! footprint at its bottom, as for most of LIBERO's scanned meshes.
//!
//! | predicate | holds when (LIBERO source) |
//! |---|---|
//! | `On A S`, S a region | A's origin, in S's frame, is within S's x/y half-size and `h - 0.005 < z < h + 0.10` above S's centre (`h` = S's z half-size), and A touches S's parent body if S has one (`SiteObject.under`, `SiteObjectState.check_ontop`; regions on the table have no parent) |
//! | `On A B`, B a body | `B.z <= A.z`, A and B touch, and their origins are less than 0.03 m apart in x/y (`ObjectState.check_ontop`) |
//! | `In A S`, S a region | A's origin lies strictly inside S's box, its bottom lowered by 0.01 m (`SiteObject.in_box`; a site counts as always in contact) |
//! | `Open X` | any joint of X is open (`is_open`); for a region, the joints of the drawer it sits in, judged by its parent's model |
//! | `Close X` | every joint of X is closed (`is_close`) |
//! | `Turnon X` | any joint of X is at or past the "on" threshold (`FlatStove.turn_on`) |
//! | `Turnoff X` | every joint of X is below the "off" threshold (`FlatStove.turn_off`) |
//!
//! Joint thresholds (`articulated_objects.py`): cabinet drawers (`WoodenCabinet`,
//! `WhiteCabinet`, prismatic, negative = pulled out) open when `q < -0.14`, closed when
//! `q > 0.0`; the microwave door (`Microwave`, hinge, negative = open) open when `q < -1.3`,
//! closed when `q > -0.005`; the stove knob (`FlatStove`) on when `q >= 0.5`, off when
//! `q < 0.0`. LIBERO's strict `q > 0.0` means a drawer resting exactly at 0 is neither open nor
//! closed: a scene must put the drawer's closed stop slightly above 0 (see [`ArticulationModel`]).
//!
//! Two deliberate differences, both invisible on the 40 tasks' goals: region boxes are tested
//! in the region's own frame (LIBERO uses `|R size|` and `R (p - c)`, which agree with the exact
//! test only for yaw 0 and pi, the only yaws of the goal regions in the 40 tasks), and `Open`/
//! `Close`/`Turnon`/`Turnoff` on something without joints is an error instead of LIBERO's
//! vacuous false/true, so a scene that forgot a joint cannot pass a goal by accident.

use super::bddl::{Atom, PredicateKind};
use super::math::{cross, dot, sub};
use std::collections::{BTreeMap, BTreeSet};

/// The vector and rotation types, also under this module's name, which most stages import them by.
pub use super::math::{Mat3, Vec3, IDENTITY};

/// `On A B` between bodies: largest x/y distance of the origins (`check_ontop`).
pub const ON_OBJECT_XY_TOLERANCE: f64 = 0.03;
/// `On A S` on a region: A's origin may sit this far below the region's top face...
pub const ON_REGION_BELOW: f64 = 0.005;
/// ...and up to this far above it (`under(..., other_height=0.10)`).
pub const ON_REGION_ABOVE: f64 = 0.10;
/// `In A S`: the region's box reaches this far below its bottom face (`lb[2] -= 0.01`).
pub const IN_REGION_BELOW: f64 = 0.01;

/// A rigid pose.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Pose {
    pub pos: Vec3,
    pub rot: Mat3,
}

impl Pose {
    pub fn at(pos: Vec3) -> Self {
        Pose { pos, rot: IDENTITY }
    }

    /// A pose rotated by `yaw` radians about the world z axis.
    pub fn with_yaw(pos: Vec3, yaw: f64) -> Self {
        let (s, c) = yaw.sin_cos();
        Pose { pos, rot: [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]] }
    }

    /// `p` in this pose's local frame: `R^T (p - pos)`.
    pub fn to_local(&self, p: Vec3) -> Vec3 {
        let d = sub(p, self.pos);
        let r = &self.rot;
        [0, 1, 2].map(|j| r[0][j] * d[0] + r[1][j] * d[1] + r[2][j] * d[2])
    }

    /// The world direction of local axis `j` (column `j` of R).
    pub fn axis(&self, j: usize) -> Vec3 {
        [self.rot[0][j], self.rot[1][j], self.rot[2][j]]
    }
}

/// A movable object or a fixture: its pose and its bounding box in its own frame.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct BodyState {
    pub pose: Pose,
    pub local_min: Vec3,
    pub local_max: Vec3,
}

impl BodyState {
    /// A body whose box of half extents `half` is centred on its origin.
    pub fn centred(pose: Pose, half: Vec3) -> Self {
        BodyState { pose, local_min: half.map(|h| -h), local_max: half }
    }

    pub fn half_extents(&self) -> Vec3 {
        [0, 1, 2].map(|i| (self.local_max[i] - self.local_min[i]) / 2.0)
    }

    /// The box centre in world coordinates.
    pub fn world_centre(&self) -> Vec3 {
        let c = [0, 1, 2].map(|i| (self.local_max[i] + self.local_min[i]) / 2.0);
        let r = &self.pose.rot;
        [0, 1, 2].map(|i| self.pose.pos[i] + r[i][0] * c[0] + r[i][1] * c[1] + r[i][2] * c[2])
    }
}

/// A region (LIBERO's site): an oriented box, the body it belongs to, and the joints that
/// move it (a drawer's slide joint for a cabinet's `top_region`).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SiteState {
    pub pose: Pose,
    pub half_size: Vec3,
    /// The owning object or fixture; `None` for regions on the table or floor, whose `On` needs
    /// no contact (LIBERO's table zones have no parent).
    pub parent: Option<String>,
    pub joints: Vec<String>,
}

/// Which of LIBERO's articulated models a body is; it fixes the open/closed/on/off thresholds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum ArticulationModel {
    /// `WoodenCabinet`, `WhiteCabinet`: drawers on slide joints, pulled out towards negative q.
    /// Closed needs q > 0, so the closed stop belongs slightly above 0 (we use 0.005, the top of
    /// LIBERO's `default_close_ranges` [0.0, 0.005]).
    CabinetDrawers,
    /// `Microwave`: a door hinge opening towards negative q.
    MicrowaveDoor,
    /// `FlatStove`: one knob joint.
    StoveKnob,
}

impl ArticulationModel {
    /// The model of a LIBERO object category, if it is articulated.
    pub fn for_category(category: &str) -> Option<Self> {
        match category {
            "wooden_cabinet" | "white_cabinet" => Some(Self::CabinetDrawers),
            "microwave" => Some(Self::MicrowaveDoor),
            "flat_stove" => Some(Self::StoveKnob),
            _ => None,
        }
    }

    pub fn is_open(self, q: f64) -> bool {
        match self {
            Self::CabinetDrawers => q < -0.14,
            Self::MicrowaveDoor => q < -1.3,
            Self::StoveKnob => false,
        }
    }

    pub fn is_closed(self, q: f64) -> bool {
        match self {
            Self::CabinetDrawers => q > 0.0,
            Self::MicrowaveDoor => q > -0.005,
            Self::StoveKnob => false,
        }
    }

    pub fn is_on(self, q: f64) -> bool {
        matches!(self, Self::StoveKnob) && q >= 0.5
    }

    pub fn is_off(self, q: f64) -> bool {
        matches!(self, Self::StoveKnob) && q < 0.0
    }

    /// LIBERO's `default_open_ranges`, `default_close_ranges`, `default_turnon_ranges` and
    /// `default_turnoff_ranges`, from which `(:init ...)` articulation states are drawn
    /// (`OpenCloseSampler`, `TurnOnOffSampler`).
    pub fn default_range(self, kind: PredicateKind) -> Option<[f64; 2]> {
        match (self, kind) {
            (Self::CabinetDrawers, PredicateKind::Open) => Some([-0.16, -0.14]),
            (Self::CabinetDrawers, PredicateKind::Close) => Some([0.0, 0.005]),
            (Self::MicrowaveDoor, PredicateKind::Open) => Some([-2.094, -1.3]),
            (Self::MicrowaveDoor, PredicateKind::Close) => Some([-0.005, 0.0]),
            (Self::StoveKnob, PredicateKind::TurnOn) => Some([0.5, 2.1]),
            (Self::StoveKnob, PredicateKind::TurnOff) => Some([-0.005, 0.0]),
            _ => None,
        }
    }

    /// A joint value well inside each state, for building states and initial conditions
    /// (midpoints of LIBERO's `default_*_ranges`).
    pub fn typical(self, kind: PredicateKind) -> Option<f64> {
        match (self, kind) {
            (Self::CabinetDrawers, PredicateKind::Open) => Some(-0.15),
            (Self::CabinetDrawers, PredicateKind::Close) => Some(0.0025),
            (Self::MicrowaveDoor, PredicateKind::Open) => Some(-1.697),
            (Self::MicrowaveDoor, PredicateKind::Close) => Some(-0.0025),
            (Self::StoveKnob, PredicateKind::TurnOn) => Some(1.3),
            (Self::StoveKnob, PredicateKind::TurnOff) => Some(-0.0025),
            _ => None,
        }
    }
}

/// An articulated body: its model and its joints (names into [`WorldState::joints`]).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Articulation {
    pub model: ArticulationModel,
    pub joints: Vec<String>,
}

/// Errors: the state lacks something a predicate needs, or the predicate does not apply.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PredicateError {
    #[error("{atom}: `{name}` is not in the world state (expected a {expected})")]
    Missing { atom: String, name: String, expected: &'static str },
    #[error("{atom}: `{name}` has no joints with {expected} semantics")]
    NotArticulated { atom: String, name: String, expected: &'static str },
}

/// Everything the predicates read. Contacts are unordered pairs of body names.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct WorldState {
    pub bodies: BTreeMap<String, BodyState>,
    pub sites: BTreeMap<String, SiteState>,
    pub joints: BTreeMap<String, f64>,
    pub articulations: BTreeMap<String, Articulation>,
    pub contacts: BTreeSet<(String, String)>,
}

fn pair(a: &str, b: &str) -> (String, String) {
    if a <= b {
        (a.to_owned(), b.to_owned())
    } else {
        (b.to_owned(), a.to_owned())
    }
}

impl WorldState {
    pub fn in_contact(&self, a: &str, b: &str) -> bool {
        self.contacts.contains(&pair(a, b))
    }

    pub fn set_contact(&mut self, a: &str, b: &str, touching: bool) {
        if touching {
            self.contacts.insert(pair(a, b));
        } else {
            self.contacts.remove(&pair(a, b));
        }
    }

    /// Replaces the contact set with the pairs of bodies whose boxes are closer than
    /// `tolerance` (separating-axis test), for backends that report no contacts.
    pub fn infer_contacts(&mut self, tolerance: f64) {
        let names: Vec<&String> = self.bodies.keys().collect();
        let mut contacts = BTreeSet::new();
        for (i, a) in names.iter().enumerate() {
            for b in &names[i + 1..] {
                if boxes_within(&self.bodies[*a], &self.bodies[*b], tolerance) {
                    contacts.insert(pair(a, b));
                }
            }
        }
        self.contacts = contacts;
    }

    /// Whether one goal or init predicate holds.
    pub fn holds(&self, atom: &Atom) -> Result<bool, PredicateError> {
        let arg = |i: usize| atom.args.get(i).map(String::as_str).unwrap_or("");
        match atom.kind {
            PredicateKind::On => self.on(atom, arg(0), arg(1)),
            PredicateKind::In => self.inside(atom, arg(0), arg(1)),
            PredicateKind::Open => self.any_joint(atom, arg(0), "open/close", |m, q| m.is_open(q)),
            PredicateKind::Close => self.all_joints(atom, arg(0), "open/close", |m, q| m.is_closed(q)),
            PredicateKind::TurnOn => self.any_joint(atom, arg(0), "on/off", |m, q| m.is_on(q)),
            PredicateKind::TurnOff => self.all_joints(atom, arg(0), "on/off", |m, q| m.is_off(q)),
        }
    }

    /// The conjunction of a goal, like LIBERO's `_check_success` (every predicate is evaluated).
    pub fn satisfies(&self, goal: &[Atom]) -> Result<bool, PredicateError> {
        let mut all = true;
        for atom in goal {
            all &= self.holds(atom)?;
        }
        Ok(all)
    }

    fn body(&self, atom: &Atom, name: &str) -> Result<&BodyState, PredicateError> {
        self.bodies.get(name).ok_or_else(|| missing(atom, name, "body"))
    }

    fn on(&self, atom: &Atom, what: &str, support: &str) -> Result<bool, PredicateError> {
        let thing = self.body(atom, what)?;
        if let Some(site) = self.sites.get(support) {
            let local = site.pose.to_local(thing.pose.pos);
            let h = site.half_size[2];
            let above = h - ON_REGION_BELOW < local[2] && local[2] < h + ON_REGION_ABOVE;
            let within = local[0].abs() < site.half_size[0] && local[1].abs() < site.half_size[1];
            let touching = site.parent.as_deref().is_none_or(|p| self.in_contact(p, what));
            return Ok(above && within && touching);
        }
        let base = self.bodies.get(support).ok_or_else(|| missing(atom, support, "region or body"))?;
        let (p, q) = (thing.pose.pos, base.pose.pos);
        let xy = ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt();
        Ok(q[2] <= p[2] && self.in_contact(what, support) && xy < ON_OBJECT_XY_TOLERANCE)
    }

    fn inside(&self, atom: &Atom, what: &str, container: &str) -> Result<bool, PredicateError> {
        let thing = self.body(atom, what)?;
        let site = self.sites.get(container).ok_or_else(|| missing(atom, container, "region"))?;
        let l = site.pose.to_local(thing.pose.pos);
        let s = site.half_size;
        Ok(l[0].abs() < s[0] && l[1].abs() < s[1] && -s[2] - IN_REGION_BELOW < l[2] && l[2] < s[2])
    }

    /// The joints an articulation predicate reads and the model judging them: a region's own
    /// joints under its parent's model, or a body's joints.
    fn joints_of(
        &self,
        atom: &Atom,
        name: &str,
        expected: &'static str,
    ) -> Result<(ArticulationModel, Vec<f64>), PredicateError> {
        let (owner, joints) = match self.sites.get(name) {
            Some(site) => (site.parent.as_deref().unwrap_or(""), &site.joints),
            None => {
                let art =
                    self.articulations.get(name).ok_or_else(|| missing(atom, name, "region or articulated body"))?;
                (name, &art.joints)
            }
        };
        let not_articulated =
            || PredicateError::NotArticulated { atom: atom.to_string(), name: name.to_owned(), expected };
        let model = self.articulations.get(owner).ok_or_else(not_articulated)?.model;
        if joints.is_empty() {
            return Err(not_articulated());
        }
        let values = joints
            .iter()
            .map(|j| self.joints.get(j).copied().ok_or_else(|| missing(atom, j, "joint")))
            .collect::<Result<Vec<_>, _>>()?;
        Ok((model, values))
    }

    fn any_joint(
        &self,
        atom: &Atom,
        name: &str,
        expected: &'static str,
        test: impl Fn(ArticulationModel, f64) -> bool,
    ) -> Result<bool, PredicateError> {
        let (model, values) = self.joints_of(atom, name, expected)?;
        Ok(values.into_iter().any(|q| test(model, q)))
    }

    fn all_joints(
        &self,
        atom: &Atom,
        name: &str,
        expected: &'static str,
        test: impl Fn(ArticulationModel, f64) -> bool,
    ) -> Result<bool, PredicateError> {
        let (model, values) = self.joints_of(atom, name, expected)?;
        Ok(values.into_iter().all(|q| test(model, q)))
    }
}

fn missing(atom: &Atom, name: &str, expected: &'static str) -> PredicateError {
    PredicateError::Missing { atom: atom.to_string(), name: name.to_owned(), expected }
}

/// Separating-axis test for two oriented boxes grown by `tolerance`: true when no axis among
/// the 3 + 3 face normals and 9 edge cross products separates them by more than `tolerance`
/// (a negative tolerance asks whether they interpenetrate by more than `-tolerance`).
pub fn boxes_within(a: &BodyState, b: &BodyState, tolerance: f64) -> bool {
    // Most pairs of a scene are far apart: passing a's three face axes needs
    // |d| <= |ha| + |hb|_1 + sqrt(3) tol (and symmetrically), so a centre distance beyond that
    // fails the test below anyway and is rejected here without it (same answers).
    let d = sub(b.world_centre(), a.world_centre());
    let (ha, hb) = (a.half_extents(), b.half_extents());
    let (na, nb) = (dot(ha, ha).sqrt(), dot(hb, hb).sqrt());
    let (la, lb) = (ha.iter().sum::<f64>(), hb.iter().sum::<f64>());
    let reach = (na + lb).min(la + nb) + 3f64.sqrt() * tolerance.max(0.0);
    if dot(d, d) > reach * reach {
        return false;
    }
    separating_axes_within(a, b, tolerance)
}

/// The separating-axis test itself (15 axes), without the distance cull of [`boxes_within`].
fn separating_axes_within(a: &BodyState, b: &BodyState, tolerance: f64) -> bool {
    let d = sub(b.world_centre(), a.world_centre());
    let (ha, hb) = (a.half_extents(), b.half_extents());
    let axes_a = [0, 1, 2].map(|j| a.pose.axis(j));
    let axes_b = [0, 1, 2].map(|j| b.pose.axis(j));
    let mut candidates: Vec<Vec3> = axes_a.iter().chain(&axes_b).copied().collect();
    for u in &axes_a {
        for v in &axes_b {
            let c = cross(*u, *v);
            let n = dot(c, c).sqrt();
            // Parallel edges give no new axis; the face normals already cover that case.
            if n > 1e-9 {
                candidates.push(c.map(|x| x / n));
            }
        }
    }
    candidates.iter().all(|l| {
        let ra: f64 = (0..3).map(|j| ha[j] * dot(axes_a[j], *l).abs()).sum();
        let rb: f64 = (0..3).map(|j| hb[j] * dot(axes_b[j], *l).abs()).sum();
        dot(d, *l).abs() <= ra + rb + tolerance
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(3000))]
        #[test]
        fn the_distance_cull_never_changes_the_box_test(
            wa in proptest::array::uniform3(-3.2f64..3.2), wb in proptest::array::uniform3(-3.2f64..3.2),
            ha in proptest::array::uniform3(0.001f64..0.2), hb in proptest::array::uniform3(0.001f64..0.2),
            direction in proptest::array::uniform3(-1.0f64..1.0), scale in 0.3f64..1.3, tolerance in -0.01f64..0.15,
        ) {
            // Centres around the cull's boundary: the spheres' reach times 0.3 to 1.3.
            let rot = |w: Vec3| crate::sim::math::rotation_exp(w);
            let norm = |v: Vec3| dot(v, v).sqrt();
            let reach = norm(ha) + norm(hb) + tolerance.max(0.0);
            let d = direction.map(|x| x / norm(direction).max(1e-9) * reach * scale);
            let a = BodyState::centred(Pose { pos: [0.0; 3], rot: rot(wa) }, ha);
            let b = BodyState::centred(Pose { pos: d, rot: rot(wb) }, hb);
            proptest::prop_assert_eq!(boxes_within(&a, &b, tolerance), separating_axes_within(&a, &b, tolerance));
        }
    }
    use crate::sim::bddl::Pos;

    fn atom(kind: PredicateKind, args: &[&str]) -> Atom {
        Atom { kind, args: args.iter().map(|s| s.to_string()).collect(), pos: Pos::default() }
    }

    fn body(pos: Vec3, half: Vec3) -> BodyState {
        BodyState::centred(Pose::at(pos), half)
    }

    /// A table region at the origin (half-size 0.1 x 0.05 x 0.007, like a TargetZone), a stove
    /// with a cook region and a knob, a cabinet with a drawer region, a microwave, a plate, a bowl.
    fn world() -> WorldState {
        let mut w = WorldState::default();
        w.bodies.insert("bowl_1".into(), body([0.0, 0.0, 0.05], [0.04, 0.04, 0.02]));
        w.bodies.insert("plate_1".into(), body([0.5, 0.0, 0.01], [0.1, 0.1, 0.01]));
        w.bodies.insert("stove_1".into(), body([1.0, 0.0, 0.02], [0.15, 0.15, 0.02]));
        w.bodies.insert("cabinet_1".into(), body([2.0, 0.0, 0.2], [0.15, 0.15, 0.2]));
        w.bodies.insert("microwave_1".into(), body([3.0, 0.0, 0.15], [0.2, 0.15, 0.15]));
        w.sites.insert(
            "table_zone".into(),
            SiteState { pose: Pose::at([0.0, 0.0, 0.0]), half_size: [0.1, 0.05, 0.007], parent: None, joints: vec![] },
        );
        w.sites.insert(
            "stove_1_cook_region".into(),
            SiteState {
                pose: Pose::at([1.0, 0.0, 0.03]),
                half_size: [0.08, 0.08, 0.01],
                parent: Some("stove_1".into()),
                joints: vec![],
            },
        );
        w.sites.insert(
            "cabinet_1_top_region".into(),
            SiteState {
                pose: Pose::with_yaw([2.0, 0.0, 0.3], std::f64::consts::PI),
                half_size: [0.1, 0.1, 0.04],
                parent: Some("cabinet_1".into()),
                joints: vec!["top_slide".into()],
            },
        );
        w.joints.insert("top_slide".into(), 0.0025);
        w.joints.insert("knob".into(), 0.0);
        w.joints.insert("door".into(), -0.0025);
        w.articulations.insert(
            "stove_1".into(),
            Articulation { model: ArticulationModel::StoveKnob, joints: vec!["knob".into()] },
        );
        w.articulations.insert(
            "cabinet_1".into(),
            Articulation { model: ArticulationModel::CabinetDrawers, joints: vec!["top_slide".into()] },
        );
        w.articulations.insert(
            "microwave_1".into(),
            Articulation { model: ArticulationModel::MicrowaveDoor, joints: vec!["door".into()] },
        );
        w
    }

    fn holds(w: &WorldState, kind: PredicateKind, args: &[&str]) -> bool {
        w.holds(&atom(kind, args)).unwrap()
    }

    #[test]
    fn on_a_table_region_needs_footprint_and_height_but_no_contact() {
        let mut w = world();
        let on = |w: &WorldState| holds(w, PredicateKind::On, &["bowl_1", "table_zone"]);
        // z window: (0.007 - 0.005, 0.007 + 0.10) above the zone's centre.
        assert!(on(&w));
        for (z, expect) in [(0.0021, true), (0.0019, false), (0.1069, true), (0.1071, false)] {
            w.bodies.get_mut("bowl_1").unwrap().pose.pos = [0.0, 0.0, z];
            assert_eq!(on(&w), expect, "z = {z}");
        }
        for (x, y, expect) in [(0.099, 0.049, true), (0.101, 0.0, false), (0.0, 0.051, false)] {
            w.bodies.get_mut("bowl_1").unwrap().pose.pos = [x, y, 0.05];
            assert_eq!(on(&w), expect, "({x}, {y})");
        }
    }

    #[test]
    fn on_a_fixture_region_needs_contact_with_the_fixture() {
        let mut w = world();
        w.bodies.get_mut("bowl_1").unwrap().pose.pos = [1.02, -0.03, 0.07];
        assert!(!holds(&w, PredicateKind::On, &["bowl_1", "stove_1_cook_region"]));
        w.set_contact("stove_1", "bowl_1", true);
        assert!(holds(&w, PredicateKind::On, &["bowl_1", "stove_1_cook_region"]));
        w.bodies.get_mut("bowl_1").unwrap().pose.pos = [1.09, 0.0, 0.07];
        assert!(!holds(&w, PredicateKind::On, &["bowl_1", "stove_1_cook_region"]));
    }

    #[test]
    fn on_an_object_needs_contact_height_order_and_alignment() {
        let mut w = world();
        let on = |w: &WorldState| holds(w, PredicateKind::On, &["bowl_1", "plate_1"]);
        w.bodies.get_mut("bowl_1").unwrap().pose.pos = [0.52, 0.0, 0.04];
        assert!(!on(&w), "no contact yet");
        w.set_contact("plate_1", "bowl_1", true);
        assert!(on(&w));
        w.bodies.get_mut("bowl_1").unwrap().pose.pos = [0.5, 0.031, 0.04];
        assert!(!on(&w), "3.1 cm off centre");
        w.bodies.get_mut("bowl_1").unwrap().pose.pos = [0.5, 0.0, 0.005];
        assert!(!on(&w), "below the plate's origin");
        w.bodies.get_mut("bowl_1").unwrap().pose.pos = [0.5, 0.0, 0.01];
        assert!(on(&w), "equal heights count (<=)");
    }

    #[test]
    fn in_a_rotated_region_uses_its_frame_and_the_lowered_bottom() {
        let mut w = world();
        let inside = |w: &WorldState| holds(w, PredicateKind::In, &["bowl_1", "cabinet_1_top_region"]);
        for (p, expect) in [
            ([2.0, 0.0, 0.3], true),
            ([2.09, -0.09, 0.33], true),
            ([2.11, 0.0, 0.3], false),
            ([2.0, 0.0, 0.251], true),  // 0.049 below the centre: within the extra 0.01
            ([2.0, 0.0, 0.249], false), // 0.051 below
            ([2.0, 0.0, 0.341], false),
        ] {
            w.bodies.get_mut("bowl_1").unwrap().pose.pos = p;
            assert_eq!(inside(&w), expect, "{p:?}");
        }
    }

    #[test]
    fn drawer_thresholds_follow_libero() {
        let mut w = world();
        for (q, open, closed) in
            [(-0.15, true, false), (-0.139, false, false), (0.0, false, false), (0.0025, false, true)]
        {
            w.joints.insert("top_slide".into(), q);
            assert_eq!(holds(&w, PredicateKind::Open, &["cabinet_1_top_region"]), open, "q = {q}");
            assert_eq!(holds(&w, PredicateKind::Close, &["cabinet_1_top_region"]), closed, "q = {q}");
            assert_eq!(holds(&w, PredicateKind::Open, &["cabinet_1"]), open, "q = {q}");
        }
    }

    #[test]
    fn microwave_and_stove_thresholds_follow_libero() {
        let mut w = world();
        for (q, open, closed) in
            [(-1.5, true, false), (-1.29, false, false), (-0.006, false, false), (-0.004, false, true)]
        {
            w.joints.insert("door".into(), q);
            assert_eq!(holds(&w, PredicateKind::Open, &["microwave_1"]), open, "q = {q}");
            assert_eq!(holds(&w, PredicateKind::Close, &["microwave_1"]), closed, "q = {q}");
        }
        for (q, on, off) in [(0.5, true, false), (0.49, false, false), (0.0, false, false), (-0.001, false, true)] {
            w.joints.insert("knob".into(), q);
            assert_eq!(holds(&w, PredicateKind::TurnOn, &["stove_1"]), on, "q = {q}");
            assert_eq!(holds(&w, PredicateKind::TurnOff, &["stove_1"]), off, "q = {q}");
        }
    }

    #[test]
    fn close_needs_every_joint_open_needs_one() {
        let mut w = world();
        w.joints.insert("bottom_slide".into(), 0.0025);
        w.articulations.get_mut("cabinet_1").unwrap().joints.push("bottom_slide".into());
        assert!(holds(&w, PredicateKind::Close, &["cabinet_1"]));
        w.joints.insert("bottom_slide".into(), -0.15);
        assert!(!holds(&w, PredicateKind::Close, &["cabinet_1"]));
        assert!(holds(&w, PredicateKind::Open, &["cabinet_1"]));
    }

    #[test]
    fn missing_things_are_errors_not_false() {
        let w = world();
        let err = w.holds(&atom(PredicateKind::On, &["mug_1", "plate_1"])).unwrap_err();
        assert!(matches!(err, PredicateError::Missing { ref name, .. } if name == "mug_1"), "{err}");
        let err = w.holds(&atom(PredicateKind::TurnOn, &["plate_1"])).unwrap_err();
        assert!(err.to_string().contains("`plate_1` is not in the world state"), "{err}");
        let err = w.holds(&atom(PredicateKind::Close, &["stove_1_cook_region"])).unwrap_err();
        assert!(matches!(err, PredicateError::NotArticulated { .. }), "{err}");
    }

    #[test]
    fn satisfies_is_a_conjunction() {
        let mut w = world();
        let goal = [atom(PredicateKind::On, &["bowl_1", "table_zone"]), atom(PredicateKind::TurnOn, &["stove_1"])];
        assert!(!w.satisfies(&goal).unwrap());
        w.joints.insert("knob".into(), 1.0);
        assert!(w.satisfies(&goal).unwrap());
        w.bodies.get_mut("bowl_1").unwrap().pose.pos[0] = 0.3;
        assert!(!w.satisfies(&goal).unwrap());
    }

    #[test]
    fn contact_inference_uses_oriented_boxes() {
        let mut w = WorldState::default();
        w.bodies.insert("a".into(), body([0.0, 0.0, 0.0], [0.1, 0.1, 0.1]));
        w.bodies.insert("b".into(), body([0.0, 0.0, 0.2005], [0.1, 0.1, 0.1]));
        // Rotated 45 degrees: its corner reaches 0.1 * sqrt(2) = 0.1414 along x.
        w.bodies.insert(
            "c".into(),
            BodyState::centred(Pose::with_yaw([0.24, 0.0, 0.0], std::f64::consts::FRAC_PI_4), [0.1; 3]),
        );
        w.infer_contacts(0.001);
        assert!(w.in_contact("a", "b") && w.in_contact("b", "a"));
        assert!(w.in_contact("a", "c"), "0.1 + 0.1414 > 0.24");
        w.bodies.get_mut("c").unwrap().pose.pos[0] = 0.245;
        w.infer_contacts(0.001);
        assert!(!w.in_contact("a", "c"));
        // b sits above a; c at x 0.245 reaches down to 0.1 only, never touching b at z 0.1005..
        assert_eq!(w.contacts.len(), 1);
    }

    #[test]
    fn boxes_may_sit_off_their_origin() {
        // A 0.1 m tall box whose origin is its bottom face, resting on a unit slab's top.
        let slab = body([0.0, 0.0, -0.05], [0.5, 0.5, 0.05]);
        let mut standing =
            BodyState { pose: Pose::at([0.0, 0.0, 0.0]), local_min: [-0.05, -0.05, 0.0], local_max: [0.05, 0.05, 0.1] };
        assert_eq!(standing.world_centre(), [0.0, 0.0, 0.05]);
        assert!(boxes_within(&slab, &standing, 1e-6));
        assert!(!boxes_within(&slab, &standing, -1e-6), "touching is not interpenetrating");
        standing.pose.pos[2] = 0.002;
        assert!(!boxes_within(&slab, &standing, 0.001));
    }
}
