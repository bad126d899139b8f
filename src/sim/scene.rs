//! Scene description (data only): primitive stand-ins for every object and
//! fixture category of the 40 tasks, the workspace of each problem class, and seeded sampling
//! of initial layouts inside the BDDL init regions. The physics world is built from this later.
//!
//! Sizes come from LIBERO's asset files (`libero/libero/assets/...`): the bounding boxes of each
//! model's collision geoms, and, verbatim, the sites that are BDDL regions (a cabinet's
//! `top_region`, a basket's `contain_region`) and the articulated joints with their ranges
//! (`articulated_objects/{wooden,white}_cabinet.xml`, `microwave.xml`, `flat_stove.xml`).
//! Every model is z-up with its origin at the centre of its footprint on its bottom face (LIBERO's
//! scanned meshes are close to that; its HOPE groceries are centred, and some lie on their side:
//! ours stand upright, which changes nothing the goals test). Fronts face -y, as in LIBERO's
//! cabinets and microwave. Workspaces follow the problem classes in `libero/libero/envs/problems/`.
//!
//! Sampling follows `bddl_base_domain.py::_add_placement_initializer`: fixtures and objects with
//! `On X <workspace>_<region>` get a point drawn uniformly in one of the region's rectangles and a
//! yaw in its `:yaw_rotation` range; `On X <site>` / `In X <site>` draw within half the site's
//! footprint (LIBERO's `SiteRegionRandomSampler` range), shrunk so the object stays inside, and
//! are lowered onto the parts under them; `On X <object>` centres X on the object and lowers it
//! onto it (`ObjectBasedSampler`). Articulations named in `(:init ...)` get a value from LIBERO's
//! `default_*_ranges`, the others rest closed/off (drawers at 0.0025, inside LIBERO's closed
//! range). Unlike LIBERO, fixtures too are kept from interpenetrating anything, every draw is
//! retried up to [`MAX_ATTEMPTS`] times, and yaw comes from the region, not the object class.

use super::bddl::{Atom, PredicateKind};
use super::math::mat_mul;
use super::predicates::{
    boxes_within, Articulation, ArticulationModel, BodyState, Mat3, Pose, SiteState, Vec3, WorldState,
};
use super::suites::{ProblemClass, Task};
use crate::util::rng::{hash_name, SplitMix64};
use std::collections::BTreeMap;

/// Draws per placement before a layout is given up.
pub const MAX_ATTEMPTS: usize = 2000;
/// Parts of different bodies may touch but not interpenetrate by more than this (metres).
pub const PENETRATION_TOLERANCE: f64 = 0.001;

pub type Rgb = [u8; 3];

/// A collision/visual primitive, in its link's frame. Cylinders stand along z.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub enum Primitive {
    Box { half: Vec3 },
    Cylinder { radius: f64, half_height: f64 },
}

impl Primitive {
    fn half_extents(&self) -> Vec3 {
        match *self {
            Primitive::Box { half } => half,
            Primitive::Cylinder { radius, half_height } => [radius, radius, half_height],
        }
    }
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Part {
    pub name: &'static str,
    pub primitive: Primitive,
    /// Centre in the link frame (links at joint value 0 coincide with the model frame).
    pub centre: Vec3,
    /// Rotation about the link's z axis (radians).
    pub yaw: f64,
    pub colour: Rgb,
}

impl Part {
    fn pose(&self) -> Pose {
        Pose::with_yaw(self.centre, self.yaw)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum JointKind {
    /// Prismatic along `axis`.
    Slide,
    /// Revolute about `axis` through `anchor`.
    Hinge,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct JointSpec {
    /// LIBERO's joint name (`top_level`, `microjoint`, `button`).
    pub name: &'static str,
    pub kind: JointKind,
    pub axis: Vec3,
    pub anchor: Vec3,
    pub range: [f64; 2],
}

/// A rigid link; link 0 is the base, the others hang off it by one joint each.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Link {
    pub name: &'static str,
    pub joint: Option<JointSpec>,
    pub parts: Vec<Part>,
}

/// A BDDL region provided by a model (LIBERO's site of the same name).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SiteSpec {
    pub name: &'static str,
    pub link: usize,
    pub centre: Vec3,
    pub half_size: Vec3,
}

/// The stand-in for one object or fixture category.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Model {
    pub category: String,
    pub links: Vec<Link>,
    pub sites: Vec<SiteSpec>,
    pub articulation: Option<ArticulationModel>,
}

impl Model {
    /// Bounds of every part at joint value 0, in the model frame.
    pub fn bounds(&self) -> (Vec3, Vec3) {
        parts_bounds(self.links.iter().flat_map(|l| &l.parts))
    }

    pub fn joints(&self) -> impl Iterator<Item = &JointSpec> {
        self.links.iter().filter_map(|l| l.joint.as_ref())
    }

    /// The link poses (model frame) for joint values `q` (by joint name; missing = 0).
    fn link_poses(&self, q: &BTreeMap<String, f64>) -> Vec<Pose> {
        self.links
            .iter()
            .map(|l| match &l.joint {
                None => Pose::at([0.0; 3]),
                Some(j) => joint_transform(j, q.get(j.name).copied().unwrap_or(0.0)),
            })
            .collect()
    }
}

fn joint_transform(j: &JointSpec, q: f64) -> Pose {
    match j.kind {
        JointKind::Slide => Pose::at(j.axis.map(|a| a * q)),
        JointKind::Hinge => {
            let rot = axis_angle(j.axis, q);
            // p' = R (p - anchor) + anchor
            let ra = mat_vec(&rot, j.anchor);
            Pose { pos: [0, 1, 2].map(|i| j.anchor[i] - ra[i]), rot }
        }
    }
}

/// Rodrigues' rotation about a unit axis.
fn axis_angle(axis: Vec3, angle: f64) -> Mat3 {
    let (s, c) = angle.sin_cos();
    let [x, y, z] = axis;
    let t = 1.0 - c;
    [
        [t * x * x + c, t * x * y - s * z, t * x * z + s * y],
        [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
        [t * x * z - s * y, t * y * z + s * x, t * z * z + c],
    ]
}

#[inline]
fn mat_vec(m: &Mat3, v: Vec3) -> Vec3 {
    [0, 1, 2].map(|i| m[i][0] * v[0] + m[i][1] * v[1] + m[i][2] * v[2])
}

/// `outer` composed with `inner` (inner expressed in outer's frame).
#[inline]
pub fn compose(outer: &Pose, inner: &Pose) -> Pose {
    let p = mat_vec(&outer.rot, inner.pos);
    Pose { pos: [0, 1, 2].map(|i| outer.pos[i] + p[i]), rot: mat_mul(&outer.rot, &inner.rot) }
}

// ---------------------------------------------------------------------------------------------
// Catalogue

fn part(name: &'static str, primitive: Primitive, centre: Vec3, colour: Rgb) -> Part {
    Part { name, primitive, centre, yaw: 0.0, colour }
}

/// Bounds (lowest and highest corner) of `parts` in their link frame; infinite when empty.
pub fn parts_bounds<'p>(parts: impl IntoIterator<Item = &'p Part>) -> (Vec3, Vec3) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for part in parts {
        let h = part_aabb_half(part);
        for i in 0..3 {
            lo[i] = lo[i].min(part.centre[i] - h[i]);
            hi[i] = hi[i].max(part.centre[i] + h[i]);
        }
    }
    (lo, hi)
}

/// Half extents of a part's axis-aligned bounds in its link frame (its yaw included).
fn part_aabb_half(p: &Part) -> Vec3 {
    let h = p.primitive.half_extents();
    let (s, c) = p.yaw.sin_cos();
    [h[0] * c.abs() + h[1] * s.abs(), h[0] * s.abs() + h[1] * c.abs(), h[2]]
}

fn boxed(name: &'static str, centre: Vec3, half: Vec3, colour: Rgb) -> Part {
    part(name, Primitive::Box { half }, centre, colour)
}

/// A solid box of full size `size`, standing on z = 0.
fn solid_box(size: Vec3, colour: Rgb) -> Vec<Part> {
    vec![boxed("body", [0.0, 0.0, size[2] / 2.0], size.map(|s| s / 2.0), colour)]
}

fn solid_cylinder(radius: f64, height: f64, colour: Rgb) -> Vec<Part> {
    vec![part("body", Primitive::Cylinder { radius, half_height: height / 2.0 }, [0.0, 0.0, height / 2.0], colour)]
}

/// An open-topped box (floor and four walls) of outer size `size` centred at `centre_xy`, its
/// floor bottom at `z0`.
fn open_box(centre_xy: [f64; 2], z0: f64, size: Vec3, wall: f64, colour: Rgb) -> Vec<Part> {
    let [cx, cy] = centre_xy;
    let [hx, hy, hz] = size.map(|s| s / 2.0);
    let w = wall / 2.0;
    let zc = z0 + hz;
    vec![
        boxed("floor", [cx, cy, z0 + w], [hx, hy, w], colour),
        boxed("wall_front", [cx, cy - hy + w, zc], [hx, w, hz], colour),
        boxed("wall_back", [cx, cy + hy - w, zc], [hx, w, hz], colour),
        boxed("wall_left", [cx - hx + w, cy, zc], [w, hy - wall, hz], colour),
        boxed("wall_right", [cx + hx - w, cy, zc], [w, hy - wall, hz], colour),
    ]
}

/// A bowl: a narrow foot, a floor disc on it, and an octagonal ring of eight wall staves
/// (circumradius `radius`) above the foot. Like the real bowls, the rim overhangs low things
/// such as a neighbouring plate: LIBERO's regions put bowls and plates closer than the sum of
/// their radii (libero_spatial task 0: centres 9-11 cm apart).
fn bowl(radius: f64, height: f64, colour: Rgb) -> Vec<Part> {
    let wall = 0.006;
    let (foot_r, foot_h) = (0.4 * radius, 0.4 * height);
    let apothem = radius * (std::f64::consts::PI / 8.0).cos();
    let mut parts = vec![
        part(
            "foot",
            Primitive::Cylinder { radius: foot_r, half_height: foot_h / 2.0 },
            [0.0, 0.0, foot_h / 2.0],
            colour,
        ),
        part(
            "floor",
            Primitive::Cylinder { radius: apothem - wall, half_height: wall / 2.0 },
            [0.0, 0.0, foot_h + wall / 2.0],
            colour,
        ),
    ];
    const STAVES: [&str; 8] = ["stave_0", "stave_1", "stave_2", "stave_3", "stave_4", "stave_5", "stave_6", "stave_7"];
    parts.extend(octagon_wall(STAVES, radius, wall, foot_h, height, colour));
    parts
}

/// Eight boxes `wall` thick (named `names`, counter-clockwise from +x) forming the octagonal
/// wall of circumradius `radius` from height `z0` to `top`.
fn octagon_wall(names: [&'static str; 8], radius: f64, wall: f64, z0: f64, top: f64, colour: Rgb) -> Vec<Part> {
    let apothem = radius * (std::f64::consts::PI / 8.0).cos();
    let side_half = radius * (std::f64::consts::PI / 8.0).sin();
    let wall_half = (top - z0) / 2.0;
    let r = apothem - wall / 2.0;
    names
        .into_iter()
        .enumerate()
        .map(|(k, name)| {
            let a = k as f64 * std::f64::consts::FRAC_PI_4;
            let mut stave =
                boxed(name, [r * a.cos(), r * a.sin(), z0 + wall_half], [wall / 2.0, side_half, wall_half], colour);
            stave.yaw = a;
            stave
        })
        .collect()
}

/// A mug: hollow like LIBERO's meshes (a floor and eight wall staves, 6 mm thick, so a mug of
/// 10 cm weighs about 0.13 kg at the scene's density, not the 0.45 kg of a solid cylinder),
/// with a handle on its +x side. Solid, its weight twisted it out of the handle pinch (see
/// `sim::robot`).
fn mug(radius: f64, height: f64, colour: Rgb) -> Vec<Part> {
    let wall = 0.006;
    let apothem = radius * (std::f64::consts::PI / 8.0).cos();
    let mut parts = vec![part(
        "floor",
        Primitive::Cylinder { radius: apothem, half_height: wall / 2.0 },
        [0.0, 0.0, wall / 2.0],
        colour,
    )];
    parts.extend(octagon_wall(MUG_WALLS, radius, wall, wall, height, colour));
    // From the wall's flat outer face out to 2.4 cm past the radius.
    let (inner, outer) = (apothem, radius + 0.024);
    parts.push(boxed(
        "handle",
        [(inner + outer) / 2.0, 0.0, height / 2.0],
        [(outer - inner) / 2.0, 0.006, height * 0.3],
        colour,
    ));
    parts
}

/// The part names of a mug's wall staves (`mug`).
pub const MUG_WALLS: [&str; 8] = ["wall_0", "wall_1", "wall_2", "wall_3", "wall_4", "wall_5", "wall_6", "wall_7"];

/// Colours, one per category (RGB 0-255), chosen far apart so a policy can tell them apart.
fn colour_of(category: &str) -> Option<Rgb> {
    Some(match category {
        "alphabet_soup" => [200, 40, 40],
        "tomato_sauce" => [150, 20, 60],
        "bbq_sauce" => [90, 45, 20],
        "ketchup" => [230, 70, 0],
        "salad_dressing" => [190, 200, 60],
        "milk" => [235, 235, 245],
        "orange_juice" => [255, 160, 0],
        "butter" => [250, 225, 120],
        "cream_cheese" => [70, 130, 220],
        "chocolate_pudding" => [100, 30, 80],
        "cookies" => [200, 150, 90],
        "akita_black_bowl" => [25, 25, 25],
        "glazed_rim_porcelain_ramekin" => [170, 190, 200],
        "plate" => [245, 245, 230],
        "basket" => [160, 120, 70],
        "chefmate_8_frypan" => [60, 60, 70],
        "black_book" => [40, 40, 90],
        "desk_caddy" => [120, 170, 120],
        "moka_pot" => [180, 180, 190],
        "porcelain_mug" => [250, 250, 255],
        "red_coffee_mug" => [220, 20, 20],
        "white_yellow_mug" => [250, 220, 60],
        "wine_bottle" => [40, 90, 40],
        "wine_rack" => [130, 90, 50],
        "wooden_cabinet" => [110, 70, 40],
        "white_cabinet" => [225, 225, 215],
        "microwave" => [90, 90, 95],
        "flat_stove" => [150, 150, 155],
        _ => return None,
    })
}

/// The stand-in for a category, or `None` for a category the 40 tasks do not use.
pub fn model_for(category: &str) -> Option<Model> {
    let colour = colour_of(category)?;
    let simple = |parts: Vec<Part>| Some(vec![Link { name: "base", joint: None, parts }]);
    let (links, sites, articulation) = match category {
        // LIBERO's HOPE groceries: collision-box sizes, upright.
        "alphabet_soup" | "tomato_sauce" => (simple(solid_cylinder(0.031, 0.076, colour)), vec![], None),
        "bbq_sauce" => (simple(solid_box([0.047, 0.029, 0.107], colour)), vec![], None),
        "ketchup" => (simple(solid_box([0.056, 0.037, 0.146], colour)), vec![], None),
        "salad_dressing" => (simple(solid_box([0.053, 0.036, 0.146], colour)), vec![], None),
        "milk" | "orange_juice" => (simple(solid_box([0.053, 0.053, 0.131], colour)), vec![], None),
        "butter" => (simple(solid_box([0.076, 0.040, 0.017], colour)), vec![], None),
        "cream_cheese" => (simple(solid_box([0.081, 0.043, 0.018], colour)), vec![], None),
        "chocolate_pudding" => (simple(solid_box([0.080, 0.046, 0.027], colour)), vec![], None),
        "cookies" => (simple(solid_box([0.062, 0.083, 0.019], colour)), vec![], None),
        // Scanned tableware.
        "akita_black_bowl" => (simple(bowl(0.0535, 0.050, colour)), vec![], None),
        "glazed_rim_porcelain_ramekin" => (simple(bowl(0.045, 0.042, colour)), vec![], None),
        "plate" => (simple(solid_cylinder(0.069, 0.019, colour)), vec![], None),
        "chefmate_8_frypan" => {
            let mut parts = bowl(0.1, 0.045, colour);
            parts.push(boxed("handle", [0.18, 0.0, 0.04], [0.08, 0.012, 0.008], colour));
            (simple(parts), vec![], None)
        }
        "basket" => (
            simple(open_box([0.0, 0.0], 0.0, [0.17, 0.157, 0.141], 0.008, colour)),
            vec![SiteSpec {
                name: "contain_region",
                link: 0,
                centre: [0.0, 0.0, 0.0718],
                half_size: [0.0611, 0.0611, 0.0695],
            }],
            None,
        ),
        // Turbosquid models.
        "black_book" => (simple(solid_box([0.029, 0.110, 0.134], colour)), vec![], None),
        "moka_pot" => {
            let mut parts = solid_cylinder(0.040, 0.152, colour);
            parts.push(boxed("handle", [0.0, 0.06, 0.11], [0.008, 0.025, 0.02], colour));
            (simple(parts), vec![], None)
        }
        "porcelain_mug" => (simple(mug(0.047, 0.106, colour)), vec![], None),
        "red_coffee_mug" => (simple(mug(0.046, 0.133, colour)), vec![], None),
        "white_yellow_mug" => (simple(mug(0.053, 0.103, colour)), vec![], None),
        "wine_bottle" => {
            let mut parts = solid_cylinder(0.022, 0.115, colour);
            parts.push(part(
                "neck",
                Primitive::Cylinder { radius: 0.009, half_height: 0.021 },
                [0.0, 0.0, 0.136],
                colour,
            ));
            (simple(parts), vec![], None)
        }
        "desk_caddy" => (simple(desk_caddy(colour)), desk_caddy_sites(), None),
        "wine_rack" => (
            simple(wine_rack(colour)),
            vec![SiteSpec {
                name: "top_region",
                link: 0,
                centre: [0.0, -0.08, 0.2174],
                half_size: [0.1009, 0.0124, 0.0184],
            }],
            None,
        ),
        // Articulated fixtures.
        "wooden_cabinet" | "white_cabinet" => {
            (Some(cabinet_links(colour)), cabinet_sites(), Some(ArticulationModel::CabinetDrawers))
        }
        "microwave" => (Some(microwave_links(colour)), microwave_sites(), Some(ArticulationModel::MicrowaveDoor)),
        "flat_stove" => (Some(stove_links(colour)), stove_sites(), Some(ArticulationModel::StoveKnob)),
        _ => return None,
    };
    Some(Model { category: category.to_owned(), links: links?, sites, articulation })
}

/// Desk caddy (0.151 x 0.434 x 0.167): four compartments, the front one shallower.
fn desk_caddy(colour: Rgb) -> Vec<Part> {
    let (w, h) = (0.003, 0.073);
    vec![
        boxed("floor", [0.0, 0.0, 0.0025], [0.0755, 0.217, 0.0025], colour),
        boxed("wall_front", [-0.0725, 0.0, 0.0385], [w, 0.217, 0.0385], colour),
        boxed("wall_back", [0.0725, 0.0, h], [w, 0.217, h], colour),
        boxed("wall_right", [0.0, -0.214, h], [0.0755, w, h], colour),
        boxed("wall_left", [0.0, 0.214, h], [0.0755, w, h], colour),
        boxed("divider_right", [0.0, -0.0785, h], [0.0725, w, h], colour),
        boxed("divider_left", [0.0, 0.0785, h], [0.0725, w, h], colour),
        boxed("divider_middle", [0.0025, 0.0, h], [w, 0.0755, h], colour),
    ]
}

fn desk_caddy_sites() -> Vec<SiteSpec> {
    let site = |name, centre, half_size| SiteSpec { name, link: 0, centre, half_size };
    vec![
        site("right_contain_region", [0.0063, -0.1434, 0.0656], [0.062, 0.0622, 0.0605]),
        site("left_contain_region", [0.0063, 0.1455, 0.0656], [0.062, 0.0622, 0.0605]),
        site("back_contain_region", [0.0336, -0.0006, 0.0856], [0.0278, 0.0622, 0.0605]),
        site("front_contain_region", [-0.031, -0.0006, 0.0405], [0.0278, 0.0622, 0.036]),
    ]
}

/// Wine rack (0.269 x 0.254 x 0.33): a base, two side frames and a cradle of two bars under
/// the `top_region` site. LIBERO's `On` of that site needs the bottle's origin no lower than
/// 5 mm under the site's top face (z = 0.2174 + 0.0184), so the bars' tops are that face: a
/// bottle set on them rests with its origin on it, as on LIBERO's rack (bars 1 cm lower left
/// a resting bottle's origin 2 cm short of the region).
fn wine_rack(colour: Rgb) -> Vec<Part> {
    vec![
        boxed("base", [0.0, 0.0, 0.01], [0.1345, 0.127, 0.01], colour),
        boxed("side_left", [-0.128, 0.0, 0.165], [0.0065, 0.127, 0.155], colour),
        boxed("side_right", [0.128, 0.0, 0.165], [0.0065, 0.127, 0.155], colour),
        boxed("cradle_front", [0.0, -0.097, 0.2258], [0.1215, 0.005, 0.01], colour),
        boxed("cradle_back", [0.0, -0.063, 0.2258], [0.1215, 0.005, 0.01], colour),
        boxed("back_board", [0.0, 0.12, 0.165], [0.1215, 0.007, 0.155], colour),
    ]
}

/// LIBERO's cabinets: a carcass open at the front (-y) and three drawers on slide joints along
/// +y, range [-0.16, 0.01] (negative pulls a drawer out towards the front).
fn cabinet_links(colour: Rgb) -> Vec<Link> {
    let handle = [200, 200, 205];
    let carcass = vec![
        boxed("bottom", [0.0035, 0.0015, 0.005], [0.1275, 0.1105, 0.005], colour),
        boxed("top", [0.0035, 0.0015, 0.2205], [0.1275, 0.1105, 0.0025], colour),
        boxed("side_left", [-0.121, 0.0015, 0.114], [0.003, 0.1105, 0.104], colour),
        boxed("side_right", [0.128, 0.0015, 0.114], [0.003, 0.1105, 0.104], colour),
        boxed("back", [0.0035, 0.109, 0.114], [0.1215, 0.003, 0.104], colour),
    ];
    let mut links = vec![Link { name: "base", joint: None, parts: carcass }];
    for (name, joint, zc) in [
        ("drawer_top", "top_level", 0.1856),
        ("drawer_middle", "middle_level", 0.1169),
        ("drawer_bottom", "bottom_level", 0.047),
    ] {
        // Floor top 2.8 cm below the region centre, so an object resting on it is In the region.
        let floor_top = zc - 0.028;
        let mut parts = open_box([0.0033, 0.0113], floor_top - 0.004, [0.214, 0.175, 0.06], 0.004, colour);
        parts.push(boxed("handle", [0.0033, -0.085, zc], [0.04, 0.008, 0.006], handle));
        let joint = JointSpec {
            name: joint,
            kind: JointKind::Slide,
            axis: [0.0, 1.0, 0.0],
            anchor: [0.0; 3],
            range: [-0.16, 0.01],
        };
        links.push(Link { name, joint: Some(joint), parts });
    }
    links
}

fn cabinet_sites() -> Vec<SiteSpec> {
    let drawer = [0.1022, 0.0756, 0.0299];
    vec![
        SiteSpec { name: "top_side", link: 0, centre: [0.0035, 0.0157, 0.2215], half_size: [0.1253, 0.0944, 0.0015] },
        SiteSpec { name: "top_region", link: 1, centre: [0.0033, 0.0113, 0.1856], half_size: drawer },
        SiteSpec { name: "middle_region", link: 2, centre: [0.0033, 0.0113, 0.1169], half_size: drawer },
        SiteSpec { name: "bottom_region", link: 3, centre: [0.0033, 0.0113, 0.047], half_size: drawer },
    ]
}

/// LIBERO's microwave (0.345 x 0.224 x 0.188): a box open at the front, its door on a hinge at
/// the front-left edge, range [-2.094, 0] (negative opens).
fn microwave_links(colour: Rgb) -> Vec<Link> {
    let carcass = vec![
        boxed("floor", [0.0, 0.006, 0.008], [0.1725, 0.106, 0.008], colour),
        boxed("top", [0.0, 0.006, 0.18], [0.1725, 0.106, 0.008], colour),
        boxed("side_left", [-0.166, 0.006, 0.094], [0.0065, 0.106, 0.078], colour),
        boxed("side_right", [0.166, 0.006, 0.094], [0.0065, 0.106, 0.078], colour),
        boxed("back", [0.0, 0.106, 0.094], [0.1595, 0.006, 0.078], colour),
    ];
    let door = vec![
        boxed("door", [0.0, -0.106, 0.094], [0.1725, 0.006, 0.094], [40, 40, 45]),
        boxed("door_handle", [0.15, -0.121, 0.094], [0.008, 0.009, 0.05], [200, 200, 205]),
    ];
    let hinge = JointSpec {
        name: "microjoint",
        kind: JointKind::Hinge,
        axis: [0.0, 0.0, 1.0],
        anchor: [-0.1725, -0.088, 0.096],
        range: [-2.094, 0.0],
    };
    vec![Link { name: "base", joint: None, parts: carcass }, Link { name: "door", joint: Some(hinge), parts: door }]
}

fn microwave_sites() -> Vec<SiteSpec> {
    vec![
        SiteSpec { name: "heating_region", link: 0, centre: [0.0, 0.01, 0.096], half_size: [0.12, 0.0835, 0.08] },
        SiteSpec { name: "top_side", link: 0, centre: [0.0, 0.01, 0.2], half_size: [0.12, 0.0835, 0.005] },
    ]
}

/// LIBERO's flat stove: a burner block at x = 0.15 and a knob at the origin turning about z,
/// range [-0.005, 2.1]. Shifted up 2 cm so the block's bottom is at z = 0.
fn stove_links(colour: Rgb) -> Vec<Link> {
    let base = vec![
        boxed("burner_block", [0.15, 0.0, 0.02], [0.095, 0.095, 0.02], colour),
        part("burner", Primitive::Cylinder { radius: 0.0625, half_height: 0.0005 }, [0.15, 0.0, 0.0405], [60, 20, 20]),
        part("knob_base", Primitive::Cylinder { radius: 0.045, half_height: 0.004 }, [0.0, 0.0, 0.004], colour),
    ];
    let knob = vec![
        part("knob", Primitive::Cylinder { radius: 0.034, half_height: 0.012 }, [0.0, 0.0, 0.02], [25, 25, 25]),
        boxed("knob_grip", [0.0, 0.0, 0.038], [0.006, 0.03, 0.008], [25, 25, 25]),
    ];
    let joint = JointSpec {
        name: "button",
        kind: JointKind::Hinge,
        axis: [0.0, 0.0, 1.0],
        anchor: [0.0; 3],
        range: [-0.005, 2.1],
    };
    vec![Link { name: "base", joint: None, parts: base }, Link { name: "knob", joint: Some(joint), parts: knob }]
}

fn stove_sites() -> Vec<SiteSpec> {
    vec![SiteSpec { name: "cook_region", link: 0, centre: [0.15, 0.0, 0.02], half_size: [0.075, 0.075, 0.0025] }]
}

// ---------------------------------------------------------------------------------------------
// Workspaces

/// The surface a problem class works on (`workspace_offset` and table size in each problem
/// class of `libero/libero/envs/problems/`). Region rectangles are relative to `offset`.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Workspace {
    pub name: &'static str,
    /// Centre of the top surface (x, y, height).
    pub offset: Vec3,
    /// Full size of the top surface (x, y).
    pub size: [f64; 2],
}

impl Workspace {
    pub fn for_class(class: ProblemClass) -> Self {
        let (offset, size) = match class {
            ProblemClass::Floor => ([0.0, 0.0, 0.0], [3.0, 3.0]),
            ProblemClass::Tabletop | ProblemClass::KitchenTabletop => ([0.0, 0.0, 0.90], [1.0, 1.2]),
            ProblemClass::LivingRoomTabletop => ([0.0, 0.0, 0.41], [0.70, 1.6]),
            ProblemClass::StudyTabletop => ([-0.2, 0.0, 0.867], [1.0, 1.2]),
        };
        Workspace { name: class.workspace(), offset, size }
    }

    /// The workspace's own primitives, shared by the physics world (as fixed colliders) and the
    /// renderer: a 5 cm table top whose upper face is at `offset.z`, on four legs down to the
    /// floor, plus the floor itself (a large thin slab whose top is z = 0). For the floor class
    /// the workspace *is* the floor.
    pub fn prims(&self) -> Vec<VisualPrim> {
        const TOP_HALF_THICKNESS: f64 = 0.025;
        const LEG_HALF_WIDTH: f64 = 0.025;
        let floor = VisualPrim {
            body: "floor".into(),
            primitive: Primitive::Box { half: [3.0, 3.0, 0.05] },
            pose: Pose::at([0.0, 0.0, -0.05]),
            colour: [150, 140, 130],
        };
        if self.offset[2] <= 0.0 {
            return vec![floor];
        }
        let [ox, oy, oz] = self.offset;
        let [hx, hy] = [self.size[0] / 2.0, self.size[1] / 2.0];
        let top = VisualPrim {
            body: self.name.into(),
            primitive: Primitive::Box { half: [hx, hy, TOP_HALF_THICKNESS] },
            pose: Pose::at([ox, oy, oz - TOP_HALF_THICKNESS]),
            colour: [186, 160, 120],
        };
        let leg_half_height = (oz - 2.0 * TOP_HALF_THICKNESS) / 2.0;
        let legs = [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)].map(|(sx, sy)| VisualPrim {
            body: self.name.into(),
            primitive: Primitive::Box { half: [LEG_HALF_WIDTH, LEG_HALF_WIDTH, leg_half_height] },
            pose: Pose::at([ox + sx * (hx - 0.05), oy + sy * (hy - 0.05), leg_half_height]),
            colour: [120, 100, 80],
        });
        let mut out = vec![floor, top];
        out.extend(legs);
        out
    }

    /// A workspace region's site: LIBERO's `TargetZone` (half height 0.007, centred 5 mm below
    /// the surface, as `z_offset = 0.02` on a 5 cm table body puts it).
    pub fn zone(&self, rect: &super::bddl::Rect) -> SiteState {
        let [cx, cy] = rect.center();
        let [hx, hy] = rect.half_size();
        let pos = [self.offset[0] + cx, self.offset[1] + cy, self.offset[2] - 0.005];
        SiteState { pose: Pose::at(pos), half_size: [hx, hy, 0.007], parent: None, joints: vec![] }
    }
}

// ---------------------------------------------------------------------------------------------
// Scenes and layouts

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SceneError {
    #[error("{task}: `{name}` has category `{category}`, which has no stand-in model")]
    UnknownCategory { task: String, name: String, category: String },
    #[error("{task}: {atom}: {message}")]
    Placement { task: String, atom: String, message: String },
}

/// One body of a layout: where it is and what it rests on.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PlacedBody {
    pub name: String,
    pub pose: Pose,
    /// The object, fixture or workspace it was placed on or in.
    pub support: String,
}

/// One primitive as drawn: its body, shape, world pose (cylinders along the pose's local z) and
/// colour. Both the layout ([`Scene::visual_prims`]) and the physics world produce these.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct VisualPrim {
    pub body: String,
    pub primitive: Primitive,
    pub pose: Pose,
    pub colour: Rgb,
}

/// A sampled initial layout: body poses and joint values (keyed `<body>/<joint>`).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Layout {
    pub bodies: BTreeMap<String, PlacedBody>,
    pub joints: BTreeMap<String, f64>,
}

/// A task's scene: its workspace and one model per object and fixture (the workspace excluded).
#[derive(Debug, Clone)]
pub struct Scene {
    pub task: Task,
    pub workspace: Workspace,
    pub models: BTreeMap<String, Model>,
}

/// The joint key used in [`Layout::joints`] and [`WorldState::joints`].
pub fn joint_key(body: &str, joint: &str) -> String {
    format!("{body}/{joint}")
}

impl Scene {
    pub fn for_task(task: &Task) -> Result<Self, SceneError> {
        let workspace = Workspace::for_class(task.problem_class);
        let mut models = BTreeMap::new();
        for d in task.objects.iter().chain(&task.fixtures).filter(|d| d.name != workspace.name) {
            let model = model_for(&d.category).ok_or_else(|| SceneError::UnknownCategory {
                task: task.name.clone(),
                name: d.name.clone(),
                category: d.category.clone(),
            })?;
            models.insert(d.name.clone(), model);
        }
        Ok(Scene { task: task.clone(), workspace, models })
    }

    /// A layout for `seed`: the same seed always gives the same layout.
    pub fn sample_layout(&self, seed: u64) -> Result<Layout, SceneError> {
        let mut rng = SplitMix64::new(seed ^ hash_name(&self.task.name));
        let mut layout = Layout { bodies: BTreeMap::new(), joints: self.initial_joints(&mut rng) };
        // LIBERO's order: workspace placements, then on/in sites, then on objects.
        let placements: Vec<&Atom> = self.task.placements().collect();
        let on_workspace = |a: &&Atom| self.task.region(&a.args[1]).is_some_and(|r| r.target == self.workspace.name);
        let on_object = |a: &&Atom| self.models.contains_key(&a.args[1]);
        for atom in placements.iter().filter(|a| on_workspace(a)) {
            self.place_in_workspace(atom, &mut layout, &mut rng)?;
        }
        for atom in placements.iter().filter(|a| !on_workspace(a) && !on_object(a)) {
            self.place_in_site(atom, &mut layout, &mut rng)?;
        }
        for atom in placements.iter().filter(|a| on_object(a)) {
            self.place_on_object(atom, &mut layout)?;
        }
        if let Some(name) = self.models.keys().find(|n| !layout.bodies.contains_key(*n)) {
            return Err(SceneError::Placement {
                task: self.task.name.clone(),
                atom: name.clone(),
                message: "no (:init ...) placement for it".into(),
            });
        }
        Ok(layout)
    }

    fn fail(&self, atom: &Atom, message: impl Into<String>) -> SceneError {
        SceneError::Placement { task: self.task.name.clone(), atom: atom.to_string(), message: message.into() }
    }

    /// Joint values: `(:init ...)` articulation predicates drawn from LIBERO's default ranges,
    /// every other joint at rest (closed, off).
    fn initial_joints(&self, rng: &mut SplitMix64) -> BTreeMap<String, f64> {
        let mut joints = BTreeMap::new();
        for (name, model) in &self.models {
            let Some(art) = model.articulation else { continue };
            let rest = if art == ArticulationModel::StoveKnob { PredicateKind::TurnOff } else { PredicateKind::Close };
            for j in model.joints() {
                joints.insert(joint_key(name, j.name), art.typical(rest).unwrap_or(0.0));
            }
        }
        for atom in self.task.initial_articulations() {
            let target = &atom.args[0];
            let (body, site) = match self.task.region(target) {
                Some(r) => (r.target.clone(), Some(r.name.clone())),
                None => (target.clone(), None),
            };
            let Some(model) = self.models.get(&body) else { continue };
            let Some(range) = model.articulation.and_then(|a| a.default_range(atom.kind)) else { continue };
            for (link_idx, link) in model.links.iter().enumerate() {
                let Some(j) = &link.joint else { continue };
                // A region predicate moves only the joint of the link carrying that region.
                if site.as_ref().is_some_and(|s| !model.sites.iter().any(|ss| ss.name == s && ss.link == link_idx)) {
                    continue;
                }
                joints.insert(joint_key(&body, j.name), rng.uniform(range[0], range[1]));
            }
        }
        joints
    }

    fn place_in_workspace(&self, atom: &Atom, layout: &mut Layout, rng: &mut SplitMix64) -> Result<(), SceneError> {
        let (what, region_name) = (&atom.args[0], &atom.args[1]);
        let region = self.task.region(region_name).ok_or_else(|| self.fail(atom, "unknown region"))?;
        if region.ranges.is_empty() {
            return Err(self.fail(atom, "workspace region without :ranges"));
        }
        let yaw_range = region.yaw_rotation.unwrap_or([0.0, 0.0]);
        for _ in 0..MAX_ATTEMPTS {
            let rect = region.ranges[rng.index(region.ranges.len())];
            let x = self.workspace.offset[0] + rng.uniform(rect.x_min, rect.x_max);
            let y = self.workspace.offset[1] + rng.uniform(rect.y_min, rect.y_max);
            let yaw = rng.uniform(yaw_range[0], yaw_range[1]);
            let pose = Pose::with_yaw([x, y, self.workspace.offset[2]], yaw);
            if self.fits(what, &pose, layout) {
                layout
                    .bodies
                    .insert(what.clone(), PlacedBody { name: what.clone(), pose, support: self.workspace.name.into() });
                return Ok(());
            }
        }
        Err(self.fail(atom, format!("no free spot in {MAX_ATTEMPTS} draws")))
    }

    /// On/In a model's site: within half the site's footprint (LIBERO's sampler range), shrunk
    /// so the object's footprint stays inside the site, dropped onto the parts of the site's link
    /// that lie under it (a container's walls, higher than the site's top, are left out).
    fn place_in_site(&self, atom: &Atom, layout: &mut Layout, rng: &mut SplitMix64) -> Result<(), SceneError> {
        let (what, region_name) = (&atom.args[0], &atom.args[1]);
        let region = self.task.region(region_name).ok_or_else(|| self.fail(atom, "unknown region"))?;
        let parent = layout
            .bodies
            .get(&region.target)
            .ok_or_else(|| self.fail(atom, format!("`{}` is not placed yet", region.target)))?
            .clone();
        let parent_model = &self.models[&region.target];
        let site = parent_model
            .sites
            .iter()
            .find(|s| s.name == region.name)
            .ok_or_else(|| self.fail(atom, format!("`{}` has no site `{}`", region.target, region.name)))?;
        let parent_joints = self.joints_of(&region.target, layout);
        let link_pose = compose(&parent.pose, &parent_model.link_poses(&parent_joints)[site.link]);
        let top_limit = site.centre[2] + site.half_size[2] + 0.03;
        let supports: Vec<BodyState> = parent_model.links[site.link]
            .parts
            .iter()
            .filter(|p| p.centre[2] + p.primitive.half_extents()[2] <= top_limit)
            .map(|p| BodyState::centred(compose(&link_pose, &p.pose()), p.primitive.half_extents()))
            .collect();
        let (lo, hi) = self.models[what].bounds();
        let reach = [0, 1].map(|i| (site.half_size[i] / 2.0).min((site.half_size[i] - (hi[i] - lo[i]) / 2.0).max(0.0)));
        let yaw = yaw_of(&link_pose);
        for _ in 0..MAX_ATTEMPTS {
            let local = [
                site.centre[0] + rng.uniform(-reach[0], reach[0]),
                site.centre[1] + rng.uniform(-reach[1], reach[1]),
                0.0,
            ];
            let xy = compose(&link_pose, &Pose::at(local)).pos;
            let Some(pose) = self.rest_on(what, [xy[0], xy[1]], yaw, &supports) else {
                return Err(self.fail(atom, "no surface under the region"));
            };
            if self.fits(what, &pose, layout) {
                layout
                    .bodies
                    .insert(what.clone(), PlacedBody { name: what.clone(), pose, support: region.target.clone() });
                return Ok(());
            }
        }
        Err(self.fail(atom, format!("no free spot in {MAX_ATTEMPTS} draws")))
    }

    /// On another object: centred on it (LIBERO's `ObjectBasedSampler`), dropped onto its parts.
    fn place_on_object(&self, atom: &Atom, layout: &mut Layout) -> Result<(), SceneError> {
        let (what, base) = (&atom.args[0], &atom.args[1]);
        let below =
            layout.bodies.get(base).ok_or_else(|| self.fail(atom, format!("`{base}` is not placed yet")))?.clone();
        let supports = self.part_boxes_at(base, &below.pose, &self.joints_of(base, layout));
        let pose = self
            .rest_on(what, [below.pose.pos[0], below.pose.pos[1]], yaw_of(&below.pose), &supports)
            .ok_or_else(|| self.fail(atom, "nothing to rest on"))?;
        layout.bodies.insert(what.clone(), PlacedBody { name: what.clone(), pose, support: base.clone() });
        Ok(())
    }

    /// `what` at (x, y, yaw), lowered from above until one of its parts rests on one of
    /// `supports` (all rotations in a scene are about z, so tops and bottoms are exact).
    fn rest_on(&self, what: &str, xy: [f64; 2], yaw: f64, supports: &[BodyState]) -> Option<Pose> {
        let probe = Pose::with_yaw([xy[0], xy[1], 0.0], yaw);
        let parts = self.part_boxes_at(what, &probe, &BTreeMap::new());
        let mut rest: Option<f64> = None;
        for a in &parts {
            for b in supports {
                if footprints_overlap(a, b) {
                    let z = top_of(b) - bottom_of(a);
                    rest = Some(rest.map_or(z, |r| r.max(z)));
                }
            }
        }
        rest.map(|z| Pose { pos: [xy[0], xy[1], z], ..probe })
    }

    fn joints_of(&self, body: &str, layout: &Layout) -> BTreeMap<String, f64> {
        let prefix = format!("{body}/");
        layout.joints.iter().filter_map(|(k, v)| k.strip_prefix(&prefix).map(|j| (j.to_owned(), *v))).collect()
    }

    /// Whether `what` at `pose` interpenetrates no part already placed (by more than
    /// [`PENETRATION_TOLERANCE`]).
    fn fits(&self, what: &str, pose: &Pose, layout: &Layout) -> bool {
        let mine = self.part_boxes_at(what, pose, &self.joints_of(what, layout));
        layout.bodies.values().all(|other| {
            let theirs = self.part_boxes_at(&other.name, &other.pose, &self.joints_of(&other.name, layout));
            mine.iter().all(|a| theirs.iter().all(|b| !boxes_within(a, b, -PENETRATION_TOLERANCE)))
        })
    }

    /// World boxes of every part of `name` at `pose` (cylinders by their bounding boxes).
    fn part_boxes_at(&self, name: &str, pose: &Pose, q: &BTreeMap<String, f64>) -> Vec<BodyState> {
        let model = &self.models[name];
        let links = model.link_poses(q);
        model
            .links
            .iter()
            .zip(&links)
            .flat_map(|(link, lp)| {
                let world = compose(pose, lp);
                link.parts
                    .iter()
                    .map(move |p| BodyState::centred(compose(&world, &p.pose()), p.primitive.half_extents()))
            })
            .collect()
    }

    /// Every part of every body of a layout as a world-posed primitive with its colour: what
    /// the renderer draws for a layout before any physics has run (`speci render`, contact sheet).
    pub fn visual_prims(&self, layout: &Layout) -> Vec<VisualPrim> {
        let mut out = Vec::new();
        for body in layout.bodies.values() {
            let model = &self.models[&body.name];
            let links = model.link_poses(&self.joints_of(&body.name, layout));
            for (link, lp) in model.links.iter().zip(&links) {
                let world = compose(&body.pose, lp);
                out.extend(link.parts.iter().map(|p| VisualPrim {
                    body: body.name.clone(),
                    primitive: p.primitive,
                    pose: compose(&world, &p.pose()),
                    colour: p.colour,
                }));
            }
        }
        out
    }

    /// Every part of every body of a layout as a world box, labelled `(body, part)`.
    pub fn part_boxes(&self, layout: &Layout) -> Vec<(String, &'static str, BodyState)> {
        let mut out = Vec::new();
        for body in layout.bodies.values() {
            let model = &self.models[&body.name];
            let names = model.links.iter().flat_map(|l| l.parts.iter().map(|p| p.name));
            let boxes = self.part_boxes_at(&body.name, &body.pose, &self.joints_of(&body.name, layout));
            out.extend(names.zip(boxes).map(|(n, b)| (body.name.clone(), n, b)));
        }
        out
    }

    /// The predicates' view of a layout: body boxes, every region as a site (workspace zones
    /// and model sites moved by their joints), joints and articulations. Contacts are inferred
    /// from the part boxes within `contact_tolerance`.
    pub fn world_state(&self, layout: &Layout, contact_tolerance: f64) -> WorldState {
        let mut w = self.world_state_without_contacts(layout);
        w.contacts = self.contacts(layout, contact_tolerance);
        w
    }

    /// [`Scene::world_state`] without the contacts, for a physics backend that has its own
    /// (the box-overlap test of every pair of parts was a fifth of a Rapier control step).
    pub fn world_state_without_contacts(&self, layout: &Layout) -> WorldState {
        let mut w = WorldState { joints: layout.joints.clone(), ..WorldState::default() };
        for body in layout.bodies.values() {
            let model = &self.models[&body.name];
            let (lo, hi) = model.bounds();
            w.bodies.insert(body.name.clone(), BodyState { pose: body.pose, local_min: lo, local_max: hi });
            let links = model.link_poses(&self.joints_of(&body.name, layout));
            for site in &model.sites {
                let link = compose(&body.pose, &links[site.link]);
                let pose = compose(&link, &Pose::at(site.centre));
                let joints = model.links[site.link].joint.iter().map(|j| joint_key(&body.name, j.name)).collect();
                let site_state = SiteState { pose, half_size: site.half_size, parent: Some(body.name.clone()), joints };
                w.sites.insert(format!("{}_{}", body.name, site.name), site_state);
            }
            if let Some(model_kind) = model.articulation {
                let joints = model.joints().map(|j| joint_key(&body.name, j.name)).collect();
                w.articulations.insert(body.name.clone(), Articulation { model: model_kind, joints });
            }
        }
        for region in self.task.regions.iter().filter(|r| r.target == self.workspace.name) {
            if let Some(rect) = region.ranges.first() {
                w.sites.insert(region.full_name(), self.workspace.zone(rect));
            }
        }
        w
    }

    fn contacts(&self, layout: &Layout, tolerance: f64) -> std::collections::BTreeSet<(String, String)> {
        let parts = self.part_boxes(layout);
        let mut out = std::collections::BTreeSet::new();
        for (i, (a, _, ba)) in parts.iter().enumerate() {
            for (b, _, bb) in &parts[i + 1..] {
                if a != b && boxes_within(ba, bb, tolerance) {
                    out.insert(if a < b { (a.clone(), b.clone()) } else { (b.clone(), a.clone()) });
                }
            }
        }
        out
    }
}

fn top_of(b: &BodyState) -> f64 {
    b.world_centre()[2] + b.half_extents()[2]
}

fn bottom_of(b: &BodyState) -> f64 {
    b.world_centre()[2] - b.half_extents()[2]
}

/// Whether two boxes overlap when seen from above (their z extents made unbounded).
fn footprints_overlap(a: &BodyState, b: &BodyState) -> bool {
    let column = |x: &BodyState| {
        let h = x.half_extents();
        let c = x.world_centre();
        BodyState::centred(Pose { pos: [c[0], c[1], 0.0], rot: x.pose.rot }, [h[0], h[1], 1e3])
    };
    boxes_within(&column(a), &column(b), -1e-6)
}

fn yaw_of(pose: &Pose) -> f64 {
    pose.rot[1][0].atan2(pose.rot[0][0])
}
