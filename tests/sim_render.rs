//! The CPU renderer (`sim::render`) and the cameras (`sim::cameras`), pixel by pixel: projection
//! of a box onto the expected pixel rectangle, occlusion whatever the draw order, silhouettes
//! of random boxes and cylinders against an independent ray-cast reference, near-plane
//! clipping of a floor reaching behind the camera, shading, determinism, image sizes,
//! degenerate input, the eye-in-hand view of an object under the gripper, every body of the
//! 40 tasks visible in agentview, PNG round trip; plus a timing print (not an assertion).

use proptest::prelude::*;
use speci::report::contact_sheet::compose_sheet;
use speci::sim::cameras::{
    agentview, eye_in_hand, gripper_prims, initial_prims, inside_gripper, quat_to_mat, EYE_IN_HAND_OFFSET,
    MAX_FINGER_OPENING,
};
use speci::sim::interface::{home_ee_pose, CameraSpec, FrameRenderer, Image};
use speci::sim::predicates::{Mat3, Pose, Vec3, IDENTITY};
use speci::sim::render::{bench, look_at, write_png, RenderError, RenderOptions, Renderer};
use speci::sim::scene::{Primitive, Rgb, Scene, VisualPrim};
use speci::sim::suites::{LiberoFiles, SuiteId, Task};

const RED: Rgb = [255, 0, 0];
const GREEN: Rgb = [0, 200, 0];

fn renderer() -> Renderer {
    Renderer::new(RenderOptions::default()).unwrap()
}

fn boxed(body: &str, pos: Vec3, rot: Mat3, half: Vec3, colour: Rgb) -> VisualPrim {
    VisualPrim { body: body.into(), primitive: Primitive::Box { half }, pose: Pose { pos, rot }, colour }
}

fn cylinder(body: &str, pos: Vec3, rot: Mat3, radius: f64, half_height: f64, colour: Rgb) -> VisualPrim {
    VisualPrim {
        body: body.into(),
        primitive: Primitive::Cylinder { radius, half_height },
        pose: Pose { pos, rot },
        colour,
    }
}

/// A camera at the origin looking along world -z (identity rotation), square.
fn camera_at_origin(fovy_deg: f64, size: usize) -> CameraSpec {
    CameraSpec { pose: Pose::at([0.0; 3]), fovy_deg, height: size, width: size }
}

fn pixel(img: &Image, i: usize, j: usize) -> Rgb {
    let k = (j * img.width + i) * 3;
    [img.rgb[k], img.rgb[k + 1], img.rgb[k + 2]]
}

/// Pixels whose centres lie in [lo, hi] (pixel k's centre is k + 0.5).
fn centres_within(lo: f64, hi: f64) -> std::ops::RangeInclusive<usize> {
    ((lo - 0.5).ceil() as usize)..=((hi - 0.5).floor() as usize)
}

/// The pixel a world point projects into: camera coordinates R^T (p - eye), then pinhole.
fn project(cam: &CameraSpec, p: Vec3) -> (usize, usize) {
    let rel = [0, 1, 2].map(|k| p[k] - cam.pose.pos[k]);
    let c: Vec3 = [0, 1, 2].map(|k| (0..3).map(|i| cam.pose.rot[i][k] * rel[i]).sum());
    let f = cam.height as f64 / 2.0 / (cam.fovy_deg.to_radians() / 2.0).tan();
    let (u, v) = (cam.width as f64 / 2.0 + f * c[0] / -c[2], cam.height as f64 / 2.0 - f * c[1] / -c[2]);
    (u as usize, v as usize)
}

fn all_tasks() -> Vec<Task> {
    let files = LiberoFiles::locate().unwrap_or_else(|e| panic!("{e}\n(run `make setup`)"));
    SuiteId::ALL.into_iter().flat_map(|s| files.load_suite(s).unwrap_or_else(|e| panic!("{s}: {e}"))).collect()
}

fn rot_z(a: f64) -> Mat3 {
    Pose::with_yaw([0.0; 3], a).rot
}

fn mat_mul(a: &Mat3, b: &Mat3) -> Mat3 {
    let mut out = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            out[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    out
}

fn rot_x(a: f64) -> Mat3 {
    let (s, c) = a.sin_cos();
    [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]
}

#[test]
fn a_box_in_front_of_the_camera_covers_exactly_the_projected_rectangle() {
    // fovy 90 at 64 px: focal length 32 px, principal point (32, 32). The box's front face is
    // at depth 1.9; its corners project to u = 32 + 32 x / 1.9, v = 32 - 32 y / 1.9.
    let cam = camera_at_origin(90.0, 64);
    let prims = [boxed("red", [0.1, -0.2, -2.0], IDENTITY, [0.5, 0.25, 0.1], RED)];
    let mut r = renderer();
    let img = r.try_render(&prims, &cam).unwrap();
    let f = 32.0 / 1.9;
    let us = centres_within(32.0 + f * (0.1 - 0.5), 32.0 + f * (0.1 + 0.5));
    let vs = centres_within(32.0 - f * (-0.2 + 0.25), 32.0 - f * (-0.2 - 0.25));
    assert_eq!((us.clone(), vs.clone()), (25..=41, 31..=39), "expected rectangle (test arithmetic)");
    let bg = RenderOptions::default().background;
    for j in 0..64 {
        for i in 0..64 {
            let p = pixel(&img, i, j);
            if us.contains(&i) && vs.contains(&j) {
                assert!(p[0] > 200 && p[1] == 0 && p[2] == 0, "({i}, {j}) = {p:?}: expected red");
            } else {
                assert_eq!(p, bg, "({i}, {j}): expected background");
            }
        }
    }
    assert_eq!(r.last_stats().drawn, 1);
}

#[test]
fn the_nearer_box_hides_the_farther_one_whatever_the_draw_order() {
    let cam = camera_at_origin(60.0, 48);
    let near = boxed("near", [0.0, 0.0, -2.0], rot_z(0.3), [0.2, 0.2, 0.2], RED);
    let far = boxed("far", [0.0, 0.0, -3.0], IDENTITY, [1.0, 1.0, 0.2], GREEN);
    let mut r = renderer();
    let a = r.try_render(&[near.clone(), far.clone()], &cam).unwrap();
    let b = r.try_render(&[far, near], &cam).unwrap();
    assert_eq!(a, b, "draw order changed the image");
    let centre = pixel(&a, 24, 24);
    assert!(centre[0] > 200 && centre[1] == 0, "centre {centre:?}: the near red box");
    let edge = pixel(&a, 24, 10);
    assert!(edge[0] == 0 && edge[1] > 100, "(24, 10) {edge:?}: the far green box around it");
}

#[test]
fn a_floor_reaching_behind_the_camera_is_clipped_and_ends_at_its_far_edge() {
    // Camera 1 m above a 6 m x 6 m slab (top at z = 0) at its centre, looking horizontally
    // along +x. The top face spans behind the camera (near-plane clipping); its far edge, 3 m
    // ahead, is 1/3 below the horizon: rows below v = 32 + 32/3 show floor, rows above none.
    let pose = look_at([0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, 0.0, 1.0]).unwrap();
    let cam = CameraSpec { pose, fovy_deg: 90.0, height: 64, width: 64 };
    let floor = boxed("floor", [0.0, 0.0, -0.05], IDENTITY, [3.0, 3.0, 0.05], GREEN);
    let mut r = renderer();
    let img = r.try_render(&[floor], &cam).unwrap();
    let edge = 32.0 + 32.0 / 3.0;
    let bg = RenderOptions::default().background;
    for j in 0..64 {
        // Columns near the image sides look past the slab's side edges (y = +-3) sooner; the
        // central column does not.
        let p = pixel(&img, 32, j);
        if j as f64 + 0.5 > edge {
            assert!(p != bg && p[1] > 100, "row {j}: expected floor, got {p:?}");
        } else {
            assert_eq!(p, bg, "row {j}: expected background");
        }
    }
}

#[test]
fn a_cylinder_seen_along_its_axis_is_a_disc() {
    // Camera 1 m above the top cap (radius 0.2): silhouette radius 32 * 0.2 / 1 = 6.4 px.
    let cam = camera_at_origin(90.0, 64);
    let prims = [cylinder("can", [0.0, 0.0, -1.1], IDENTITY, 0.2, 0.1, RED)];
    let mut r = renderer();
    r.try_render(&prims, &cam).unwrap();
    let seg = r.last_segmentation();
    let radius_px = 6.4;
    for j in 0..64 {
        for i in 0..64 {
            let d = ((i as f64 + 0.5 - 32.0).powi(2) + (j as f64 + 0.5 - 32.0).powi(2)).sqrt();
            let covered = seg[j * 64 + i].is_some();
            // The 24-gon of equal area lies within [0.997, 1.006] of the radius.
            if d < radius_px * 0.995 {
                assert!(covered, "({i}, {j}) at {d:.2} px should be inside the disc");
            } else if d > radius_px * 1.007 {
                assert!(!covered, "({i}, {j}) at {d:.2} px should be outside the disc");
            }
        }
    }
}

#[test]
fn faces_turned_away_from_the_light_are_darker() {
    // A grey box seen from above +x, -y, with the light straight above: the top face gets
    // ambient + diffuse, the sides (perpendicular to the light) ambient only.
    let opts = RenderOptions { light_dir: [0.0, 0.0, 1.0], ambient: 0.3, diffuse: 0.7, ..RenderOptions::default() };
    let mut r = Renderer::new(opts).unwrap();
    let grey = [200, 200, 200];
    let pose = look_at([1.5, -1.5, 1.5], [0.0; 3], [0.0, 0.0, 1.0]).unwrap();
    let cam = CameraSpec { pose, fovy_deg: 40.0, height: 64, width: 64 };
    let img = r.try_render(&[boxed("box", [0.0; 3], IDENTITY, [0.3; 3], grey)], &cam).unwrap();
    let seg = r.last_segmentation();
    let mut seen: Vec<Rgb> = (0..64 * 64).filter(|&k| seg[k].is_some()).map(|k| pixel(&img, k % 64, k / 64)).collect();
    seen.sort();
    seen.dedup();
    assert_eq!(seen, vec![[60, 60, 60], [200, 200, 200]], "ambient-only sides and a fully lit top");
    let at = |p: Vec3| {
        let (i, j) = project(&cam, p);
        pixel(&img, i, j)
    };
    assert_eq!(at([0.0, 0.0, 0.3]), [200, 200, 200], "top face centre");
    assert_eq!(at([0.3, 0.0, 0.0]), [60, 60, 60], "+x face centre");
    assert_eq!(at([0.0, -0.3, 0.0]), [60, 60, 60], "-y face centre");

    // A vertical cylinder lit from +x: its +x side is brighter than its -x side.
    let opts = RenderOptions { light_dir: [1.0, 0.0, 0.0], ..RenderOptions::default() };
    let mut r = Renderer::new(opts).unwrap();
    let pose = look_at([0.0, -2.0, 0.0], [0.0; 3], [0.0, 0.0, 1.0]).unwrap();
    let cam = CameraSpec { pose, fovy_deg: 40.0, height: 64, width: 64 };
    let img = r.try_render(&[cylinder("can", [0.0; 3], IDENTITY, 0.3, 0.3, grey)], &cam).unwrap();
    // Image right is world +x here.
    let (lit, dark) = (pixel(&img, 40, 32), pixel(&img, 24, 32));
    assert!(lit[0] > dark[0] + 50, "lit side {lit:?} vs dark side {dark:?}");
    let ambient_only = (200.0 * RenderOptions::default().ambient).round() as u8;
    assert_eq!(dark, [ambient_only; 3], "the side facing away gets ambient only");
}

#[test]
fn shadows_darken_what_is_under_a_lifted_box_only_when_asked() {
    let pose = look_at([0.0, -1.5, 2.0], [0.0; 3], [0.0, 0.0, 1.0]).unwrap();
    let cam = CameraSpec { pose, fovy_deg: 50.0, height: 64, width: 64 };
    let light = [0.0, 0.0, 1.0];
    let prims = [
        boxed("ground", [0.0, 0.0, -0.05], IDENTITY, [1.0, 1.0, 0.05], [200, 200, 200]),
        boxed("lid", [0.0, 0.0, 0.5], IDENTITY, [0.1, 0.1, 0.01], RED),
    ];
    let render = |shadows| {
        Renderer::new(RenderOptions { light_dir: light, shadows, ..RenderOptions::default() })
            .unwrap()
            .try_render(&prims, &cam)
            .unwrap()
    };
    let (plain, shadowed) = (render(false), render(true));
    let mut r = renderer();
    r.try_render(&prims, &cam).unwrap();
    let seg = r.last_segmentation();
    // Ground pixels under the lid (|x|, |y| < 0.1 at z = 0) are darker with shadows only.
    let darker: usize = (0..64 * 64)
        .filter(|&k| seg[k] == Some(0) && pixel(&shadowed, k % 64, k / 64) != pixel(&plain, k % 64, k / 64))
        .count();
    assert!(darker > 10, "{darker} shadowed ground pixels");
    let dark_value = (200.0 * RenderOptions::default().ambient).round() as u8;
    for k in (0..64 * 64).filter(|&k| seg[k] == Some(0)) {
        let (a, b) = (pixel(&plain, k % 64, k / 64), pixel(&shadowed, k % 64, k / 64));
        assert!(a == b || b == [dark_value; 3], "pixel {k}: {a:?} -> {b:?}");
    }
    // The lid itself is lit either way (it does not shadow its own top).
    let lid: Vec<usize> = (0..64 * 64).filter(|&k| seg[k] == Some(1)).collect();
    assert!(lid.len() > 10);
    assert!(lid.iter().all(|&k| pixel(&plain, k % 64, k / 64) == pixel(&shadowed, k % 64, k / 64)));
}

#[test]
fn the_same_input_gives_the_same_bytes() {
    let tasks = all_tasks();
    let task = &tasks[30]; // libero_10 task 0: a two-room kitchen scene
    let scene = Scene::for_task(task).unwrap();
    let prims = initial_prims(&scene, 3).unwrap();
    let cams = [agentview(task.problem_class, 64), eye_in_hand(&home_ee_pose(&scene.workspace), 64)];
    for shadows in [false, true] {
        let opts = RenderOptions { shadows, ..RenderOptions::default() };
        let (mut a, mut b) = (Renderer::new(opts).unwrap(), Renderer::new(opts).unwrap());
        for cam in &cams {
            let first = a.try_render(&prims, cam).unwrap();
            // A renderer that drew something else in between gives the same bytes too.
            b.try_render(&prims[..3], &cams[1]).unwrap();
            assert_eq!(first, b.try_render(&prims, cam).unwrap(), "shadows {shadows}");
            assert_eq!(first, a.try_render(&prims, cam).unwrap(), "shadows {shadows}, second frame");
        }
    }
}

#[test]
fn images_have_the_requested_size() {
    let prims = [boxed("red", [0.0, 0.0, -2.0], IDENTITY, [0.5, 0.5, 0.5], RED)];
    let mut r = renderer();
    for (h, w) in [(48, 80), (80, 48), (1, 1), (128, 128)] {
        let cam = CameraSpec { pose: Pose::at([0.0; 3]), fovy_deg: 45.0, height: h, width: w };
        let img = r.try_render(&prims, &cam).unwrap();
        assert_eq!((img.height, img.width, img.rgb.len()), (h, w, h * w * 3));
    }
    // Non-square: the field of view is vertical, so a wider image sees more sideways. A box at
    // x = 2.5 +- 0.2, depth 2 +- 0.2 (tan >= 1.04) is outside a square 90-degree view, inside a 3:1 one (tan 3).
    let side = [boxed("side", [2.5, 0.0, -2.0], IDENTITY, [0.2; 3], RED)];
    let square = CameraSpec { pose: Pose::at([0.0; 3]), fovy_deg: 90.0, height: 32, width: 32 };
    r.try_render(&side, &square).unwrap();
    assert!(r.last_segmentation().iter().all(Option::is_none));
    let wide = CameraSpec { width: 96, ..square };
    r.try_render(&side, &wide).unwrap();
    assert!(r.last_segmentation().iter().any(Option::is_some));
    let empty = CameraSpec { height: 0, width: 0, ..square };
    assert_eq!(r.try_render(&side, &empty).unwrap(), Image::new(0, 0));
}

#[test]
fn degenerate_input_is_skipped_or_refused_without_panicking() {
    let cam = camera_at_origin(60.0, 32);
    let good = boxed("good", [0.0, 0.0, -2.0], IDENTITY, [0.3; 3], RED);
    let nan = f64::NAN;
    let bad = vec![
        boxed("nan_pos", [nan, 0.0, -2.0], IDENTITY, [0.3; 3], GREEN),
        boxed("nan_rot", [0.0, 0.0, -1.0], [[nan; 3]; 3], [0.3; 3], GREEN),
        boxed("scaled_rot", [0.0, 0.0, -1.0], [[2.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], [0.3; 3], GREEN),
        boxed("mirrored", [0.0, 0.0, -1.0], [[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], [0.3; 3], GREEN),
        boxed("zero", [0.0, 0.0, -1.0], IDENTITY, [0.0, 0.3, 0.3], GREEN),
        boxed("negative", [0.0, 0.0, -1.0], IDENTITY, [-0.3, 0.3, 0.3], GREEN),
        boxed("infinite", [0.0, 0.0, -1.0], IDENTITY, [f64::INFINITY, 0.3, 0.3], GREEN),
        cylinder("zero_radius", [0.0, 0.0, -1.0], IDENTITY, 0.0, 0.3, GREEN),
        cylinder("nan_height", [0.0, 0.0, -1.0], IDENTITY, 0.2, nan, GREEN),
    ];
    let mut r = renderer();
    let reference = r.try_render(std::slice::from_ref(&good), &cam).unwrap();
    let mut prims = bad.clone();
    prims.push(good.clone());
    assert_eq!(r.try_render(&prims, &cam).unwrap(), reference);
    assert_eq!(r.last_stats().skipped, bad.len());
    assert!(r.last_segmentation().iter().flatten().all(|&k| k == bad.len()), "only the good box is drawn");

    // A camera inside a box sees out of it (back faces are not drawn).
    let shell = boxed("shell", [0.0; 3], IDENTITY, [0.5; 3], GREEN);
    assert_eq!(r.try_render(&[shell, good.clone()], &cam).unwrap(), reference);

    // Bad cameras: an error from try_render, a background image from render.
    let bg = RenderOptions::default().background;
    for (field, cam) in [
        ("pose.pos", CameraSpec { pose: Pose::at([nan, 0.0, 0.0]), ..cam }),
        ("pose.rot", CameraSpec { pose: Pose { pos: [0.0; 3], rot: [[0.0; 3]; 3] }, ..cam }),
        ("fovy_deg", CameraSpec { fovy_deg: 0.0, ..cam }),
        ("fovy_deg", CameraSpec { fovy_deg: 180.0, ..cam }),
        ("fovy_deg", CameraSpec { fovy_deg: nan, ..cam }),
        ("width", CameraSpec { width: 100_000, ..cam }),
    ] {
        match r.try_render(std::slice::from_ref(&good), &cam) {
            Err(RenderError::BadCamera { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{field}: expected BadCamera, got {other:?}"),
        }
        let img = r.render(std::slice::from_ref(&good), &cam);
        assert!(img.rgb.chunks(3).all(|p| p == bg), "{field}: background only");
    }
    for (field, opts) in [
        ("light_dir", RenderOptions { light_dir: [0.0; 3], ..RenderOptions::default() }),
        ("ambient", RenderOptions { ambient: nan, ..RenderOptions::default() }),
        ("diffuse", RenderOptions { diffuse: -1.0, ..RenderOptions::default() }),
    ] {
        assert!(matches!(Renderer::new(opts), Err(RenderError::BadOptions { field: f, .. }) if f == field), "{field}");
    }
}

/// Independent reference: the ray parameter where `o + s d` enters a box or capped cylinder
/// (primitive frame), with the box grown by `grow` metres and the radius scaled by `radius_scale`.
fn reference_hit(p: &VisualPrim, o: Vec3, d: Vec3, grow: f64, radius_scale: f64) -> Option<f64> {
    let to_local = |v: Vec3| [0, 1, 2].map(|k| (0..3).map(|i| p.pose.rot[i][k] * v[i]).sum::<f64>());
    let lo = to_local([o[0] - p.pose.pos[0], o[1] - p.pose.pos[1], o[2] - p.pose.pos[2]]);
    let ld = to_local(d);
    let (half, radius) = match p.primitive {
        Primitive::Box { half } => (half.map(|h| h + grow), None),
        Primitive::Cylinder { radius, half_height } => {
            ([f64::INFINITY, f64::INFINITY, half_height + grow], Some(radius * radius_scale))
        }
    };
    let (mut near, mut far) = (0.0f64, f64::INFINITY);
    for a in 0..3 {
        if half[a].is_infinite() {
            continue;
        }
        let (t1, t2) = ((-half[a] - lo[a]) / ld[a], (half[a] - lo[a]) / ld[a]);
        near = near.max(t1.min(t2));
        far = far.min(t1.max(t2));
    }
    if let Some(r) = radius {
        let qa = ld[0] * ld[0] + ld[1] * ld[1];
        let qb = lo[0] * ld[0] + lo[1] * ld[1];
        let disc = qb * qb - qa * (lo[0] * lo[0] + lo[1] * lo[1] - r * r);
        if disc < 0.0 {
            return None;
        }
        near = near.max((-qb - disc.sqrt()) / qa);
        far = far.min((-qb + disc.sqrt()) / qa);
    }
    (near <= far).then_some(near)
}

fn pixel_ray(cam: &CameraSpec, i: usize, j: usize) -> Vec3 {
    let f = cam.height as f64 / 2.0 / (cam.fovy_deg.to_radians() / 2.0).tan();
    let c = [(i as f64 + 0.5 - cam.width as f64 / 2.0) / f, -(j as f64 + 0.5 - cam.height as f64 / 2.0) / f, -1.0];
    [0, 1, 2].map(|r| (0..3).map(|k| cam.pose.rot[r][k] * c[k]).sum())
}

fn random_rotation(a: f64, b: f64, c: f64) -> Mat3 {
    mat_mul(&mat_mul(&rot_z(a), &rot_x(b)), &rot_z(c))
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    /// Random boxes and cylinders in front of a random camera: every pixel the slightly shrunk
    /// reference surely hits is covered, every pixel the slightly grown one misses is not, and
    /// where two primitives are both hit and clearly apart in depth, the nearer one wins.
    #[test]
    fn silhouettes_and_depth_order_match_a_ray_cast_reference(
        shapes in proptest::collection::vec((any::<bool>(), -0.6f64..0.6, -0.6f64..0.6, -3.0f64..-1.2, 0.05f64..0.5, 0.05f64..0.5, 0.05f64..0.5, 0.0f64..6.3, 0.0f64..3.1, 0.0f64..6.3), 1..4),
        cam_yaw in -0.2f64..0.2, cam_pitch in -0.2f64..0.2,
    ) {
        let prims: Vec<VisualPrim> = shapes.iter().enumerate().map(|(k, &(is_box, x, y, z, a, b, c, r1, r2, r3))| {
            let rot = random_rotation(r1, r2, r3);
            if is_box { boxed(&format!("b{k}"), [x, y, z], rot, [a, b, c], RED) } else { cylinder(&format!("c{k}"), [x, y, z], rot, a, b, RED) }
        }).collect();
        let cam = CameraSpec { pose: Pose { pos: [0.0; 3], rot: mat_mul(&rot_z(cam_yaw), &rot_x(cam_pitch)) }, fovy_deg: 70.0, height: 40, width: 40 };
        let mut r = renderer();
        r.try_render(&prims, &cam).unwrap();
        let seg = r.last_segmentation();
        for j in 0..40 {
            for i in 0..40 {
                let d = pixel_ray(&cam, i, j);
                let inner: Vec<Option<f64>> = prims.iter().map(|p| reference_hit(p, [0.0; 3], d, -1e-6, 0.995)).collect();
                let outer: Vec<Option<f64>> = prims.iter().map(|p| reference_hit(p, [0.0; 3], d, 1e-6, 1.007)).collect();
                let got = seg[j * 40 + i];
                if inner.iter().any(Option::is_some) {
                    prop_assert!(got.is_some(), "pixel ({}, {}) should be covered", i, j);
                }
                if outer.iter().all(Option::is_none) {
                    prop_assert!(got.is_none(), "pixel ({}, {}) should be empty", i, j);
                }
                // Depth order where it is unambiguous: the winner's grown hit is the nearest
                // of all grown hits, unless another's shrunk hit comes within 1 cm of it.
                if let Some(k) = got {
                    let mine = outer[k].expect("a covered pixel is inside the grown primitive");
                    for (m, t) in inner.iter().enumerate() {
                        if let Some(t) = t {
                            prop_assert!(m == k || *t > mine - 0.01 * (1.0 + mine), "pixel ({}, {}): {} at {} hides {} at {}", i, j, m, t, k, mine);
                        }
                    }
                }
            }
        }
    }
}

#[test]
fn the_eye_in_hand_camera_sees_the_object_under_the_gripper_and_the_fingers() {
    let tasks = all_tasks();
    let task = &tasks[10]; // libero_goal: the plain table
    let scene = Scene::for_task(task).unwrap();
    let ee = home_ee_pose(&scene.workspace);
    let cam = eye_in_hand(&ee, 128);
    assert!(!inside_gripper(&ee, MAX_FINGER_OPENING, cam.pose.pos), "camera inside the gripper");
    assert!(!inside_gripper(&ee, 0.0, cam.pose.pos), "camera inside the closed gripper");
    // The camera is EYE_IN_HAND_OFFSET from the grasp point and looks along the approach (down).
    let down = [-cam.pose.rot[0][2], -cam.pose.rot[1][2], -cam.pose.rot[2][2]];
    assert!((down[2] + 1.0).abs() < 1e-12, "looks along the approach direction: {down:?}");
    let behind = (cam.pose.pos[2] - ee.pos[2]) - (-EYE_IN_HAND_OFFSET[2]);
    assert!(behind.abs() < 1e-12);

    // A red box on the table right under the grasp point.
    let [x, y, z] = [ee.pos[0], ee.pos[1], scene.workspace.offset[2]];
    let target = boxed("target", [x, y, z + 0.02], IDENTITY, [0.02, 0.02, 0.02], RED);
    let mut prims = scene.workspace.prims();
    prims.push(target);
    prims.extend(gripper_prims(&ee, MAX_FINGER_OPENING));
    let mut r = renderer();
    let img = r.try_render(&prims, &cam).unwrap();
    let seg = r.last_segmentation();
    let (i, j) = project(&cam, [x, y, z + 0.04]);
    assert_eq!(seg[j * 128 + i], Some(prims.len() - 4), "pixel ({i}, {j}) should show the box");
    let p = pixel(&img, i, j);
    assert!(p[0] > 200 && p[1] < 20 && p[2] < 20, "{p:?}");
    // The fingers show in the bottom quarter of the image, the palm at its bottom edge.
    let n = prims.len();
    let bottom: Vec<Option<usize>> = seg[96 * 128..].to_vec();
    for (name, k) in [("palm", n - 3), ("left finger", n - 2), ("right finger", n - 1)] {
        assert!(bottom.contains(&Some(k)), "{name} not seen in the bottom quarter");
        assert!(!seg[..64 * 128].contains(&Some(k)), "{name} in the top half");
    }
}

#[test]
fn every_body_of_every_task_is_visible_in_agentview() {
    // At 128 px every object and fixture covers some pixels of the first frame, and the
    // gripper shows too. Exceptions: objects inside a closed drawer, cabinet or microwave.
    let mut r = renderer();
    let mut report = Vec::new();
    for task in all_tasks() {
        let scene = Scene::for_task(&task).unwrap();
        let layout = scene.sample_layout(0).unwrap();
        let prims = initial_prims(&scene, 0).unwrap();
        r.try_render(&prims, &agentview(task.problem_class, 128)).unwrap();
        let mut counts = std::collections::BTreeMap::<&str, usize>::new();
        for k in r.last_segmentation().into_iter().flatten() {
            *counts.entry(prims[k].body.as_str()).or_default() += 1;
        }
        for body in layout.bodies.keys().map(String::as_str).chain(["gripper_palm"]) {
            let seen = counts.get(body).copied().unwrap_or(0);
            if seen < 6 {
                report.push(format!("{} task {}: {body} covers {seen} pixels", task.suite, task.index));
            }
        }
    }
    assert!(report.is_empty(), "{}", report.join("\n"));
}

#[test]
fn agentview_follows_libero() {
    // libero_tabletop_manipulation.py: pos (0.6586, 0, 1.6104), looking back towards -x and
    // down, image right = +y.
    let cam = agentview(speci::sim::suites::ProblemClass::Tabletop, 128);
    assert_eq!(cam.pose.pos, [0.6586131746834771, 0.0, 1.6103500240372423]);
    let forward = [0, 1, 2].map(|i| -cam.pose.rot[i][2]);
    let right = [0, 1, 2].map(|i| cam.pose.rot[i][0]);
    let pitch = (-forward[2]).atan2(-forward[0]).to_degrees();
    assert!((pitch - 38.9).abs() < 0.2 && forward[1].abs() < 1e-6, "forward {forward:?}, {pitch:.2} deg down");
    assert!((right[1] - 1.0).abs() < 1e-6, "right {right:?}");
    let q = quat_to_mat([1.0, 0.0, 0.0, 0.0]);
    assert_eq!(q, IDENTITY);
}

#[test]
fn png_round_trip_and_contact_sheet_layout() {
    let dir = tempfile::tempdir().unwrap();
    let mut img = Image::new(3, 5);
    for (k, b) in img.rgb.iter_mut().enumerate() {
        *b = (k * 7 % 256) as u8;
    }
    let path = dir.path().join("sub").join("x.png");
    write_png(&img, &path).unwrap();
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&path).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!((info.width, info.height, info.color_type), (5, 3, png::ColorType::Rgb));
    assert_eq!(&buf[..info.buffer_size()], &img.rgb[..]);
    let left: Vec<_> = std::fs::read_dir(dir.path().join("sub")).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(left, vec![std::ffi::OsString::from("x.png")], "no temporary left beside the PNG");
    assert!(write_png(&Image::new(0, 0), &path).is_err());

    let frame = |v: u8| Image { height: 16, width: 16, rgb: vec![v; 16 * 16 * 3] };
    let rows = vec![("row a".to_owned(), vec![frame(10), frame(20)]), ("row b".to_owned(), vec![frame(30)])];
    let font = std::path::Path::new(speci::report::plots::DEFAULT_FONT);
    let sheet = compose_sheet(&rows, 16, font).unwrap();
    assert_eq!((sheet.width, sheet.height), (118 + 2 * 20 + 4, 22 + 2 * 20 + 4));
    assert_eq!(pixel(&sheet, 118 + 20 + 8, 22 + 8), [20; 3], "row a, column 1");
    assert_eq!(pixel(&sheet, 118 + 20 + 8, 22 + 20 + 8), [255; 3], "row b has no column 1");
    let label_ink = (0..22 * sheet.width).filter(|&k| pixel(&sheet, k % sheet.width, k / sheet.width)[0] < 128).count();
    assert!(label_ink > 20, "column headers drawn ({label_ink} dark pixels)");
    let wrong = vec![("bad".to_owned(), vec![frame(0), Image::new(8, 16)])];
    assert!(compose_sheet(&wrong, 16, font).is_err());
}

/// The busiest scene of the 40 tasks (most primitives), with both cameras at 128 x 128.
fn busiest_scene() -> (Task, Vec<VisualPrim>, [CameraSpec; 2]) {
    let (task, scene, prims) = all_tasks()
        .into_iter()
        .map(|t| {
            let scene = Scene::for_task(&t).unwrap();
            let prims = initial_prims(&scene, 0).unwrap();
            (t, scene, prims)
        })
        .max_by_key(|(_, _, p)| p.len())
        .unwrap();
    let cams = [agentview(task.problem_class, 128), eye_in_hand(&home_ee_pose(&scene.workspace), 128)];
    (task, prims, cams)
}

fn print_timing(shadows: bool, rounds: usize) {
    let (task, prims, cams) = busiest_scene();
    let mut r = Renderer::new(RenderOptions { shadows, ..RenderOptions::default() }).unwrap();
    let b = bench(&mut r, &prims, &cams, rounds).unwrap();
    let per_cpu = b.frames_per_cpu_s().map_or("n/a".into(), |f| format!("{f:.0}"));
    println!(
        "render timing: {} task {} ({} primitives), both cameras 128x128, shadows {shadows}: {} frames, {:.0} frames/s wall, {per_cpu} frames per CPU-second",
        task.suite,
        task.index,
        prims.len(),
        b.frames,
        b.frames_per_s()
    );
}

/// A print, not an assertion (`cargo test --test sim_render timing -- --nocapture`).
#[test]
fn timing_both_cameras_on_a_real_scene() {
    print_timing(false, 200);
}

#[test]
fn timing_both_cameras_with_shadows() {
    print_timing(true, 20);
}
