//! The CPU renderer behind both cameras: a z-buffer scanline rasterizer over
//! the scene's primitives (`scene::VisualPrim`: boxes and z-axis capped cylinders), with
//! Lambert + ambient shading from one fixed directional light and optional hard shadows.
//!
//! Why a rasterizer and not the analytic ray caster of `research/sim_scope.md` §4 (567
//! frames/s per CPU-s at 128x128): a primitive covers few pixels and most of a frame is the
//! table and the floor, so visiting each pixel once per *covering face* (exact spans per row,
//! no per-pixel edge tests) costs far less than intersecting every pixel's ray with every
//! primitive whose bounding sphere it crosses. `tests/sim_render.rs` prints the frame rate.
//!
//! How a frame is drawn:
//! 1. every primitive is checked (finite pose, orthonormal rotation, positive sizes: anything
//!    else is *skipped* and counted in [`FrameStats::skipped`], never a panic) and culled
//!    against the view frustum by its bounding sphere;
//! 2. its front faces, in camera space, are clipped against the near plane ([`NEAR_PLANE`])
//!    and scan-converted: for each pixel row, the span between the polygon's left and right
//!    edges (pixel centres on an edge belong to both neighbours, so shared edges never crack);
//!    a fragment is kept if its 1/depth, exact from the face's plane, is larger (nearer) than
//!    the stored one (ties: the primitive drawn first wins, so output is deterministic);
//! 3. each pixel is then shaded once from the surface that won it: flat faces by their normal,
//!    cylinder sides by the exact cylinder normal at the reconstructed point (the silhouette is
//!    a 24-gon of the same area as the circle, off by at most 0.6 % of the radius); with
//!    [`RenderOptions::shadows`] a lit pixel casts one ray towards the light against every
//!    other primitive (analytic box slab and capped-cylinder tests, bounding sphere first).
//!
//! Back faces are never drawn, so a camera inside a primitive sees out of it. A pixel nothing
//! covers gets [`RenderOptions::background`]. Cameras follow MuJoCo (look along local -z, +y
//! up); pixel (i, j) samples the ray through its centre (i + 0.5, j + 0.5). Everything runs on
//! the calling thread in a fixed order, so the same input gives bit-identical images.

use super::interface::{CameraSpec, FrameRenderer, Image};
use super::math::{add, column, cross, dot, mat_t_vec, mat_vec, norm, normalise, scale, sub};
use super::predicates::{Mat3, Pose, Vec3};
use super::scene::{Primitive, Rgb, VisualPrim};
use std::path::{Path, PathBuf};

/// Distance of the near clipping plane in front of the camera (metres).
pub const NEAR_PLANE: f64 = 1e-3;
/// Side facets of a tessellated cylinder.
pub const CYLINDER_SEGMENTS: usize = 24;
/// Largest accepted image side (pixels).
pub const MAX_IMAGE_SIDE: usize = 8192;
/// How far a rotation may be from orthonormal (max |R^T R - I| entry) and still be used.
pub const ROTATION_TOLERANCE: f64 = 1e-6;
/// Shadow rays start this far off the surface (metres), along its normal.
const SHADOW_BIAS: f64 = 1e-4;
const NO_SURFACE: u32 = u32::MAX;

/// Light, colours and switches of a [`Renderer`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct RenderOptions {
    /// Colour of pixels no primitive covers.
    pub background: Rgb,
    /// Direction *towards* the light, world frame (normalised on use).
    pub light_dir: Vec3,
    /// Intensity every lit or unlit face gets.
    pub ambient: f64,
    /// Intensity added at normal incidence (times cos of the angle to the light).
    pub diffuse: f64,
    /// Hard shadows: a point another primitive hides from the light gets ambient only.
    pub shadows: bool,
}

impl Default for RenderOptions {
    /// Light from above, a little towards +x (the agentview camera's side) and -y, so the three
    /// face directions a camera sees of a box get three clearly different intensities.
    fn default() -> Self {
        RenderOptions {
            background: [196, 206, 218],
            light_dir: [0.45, -0.3, 1.0],
            ambient: 0.4,
            diffuse: 0.6,
            shadows: false,
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RenderError {
    #[error("camera {field} is {value}: expected {expected}")]
    BadCamera { field: &'static str, value: String, expected: &'static str },
    #[error("render options: {field} is {value}: expected {expected}")]
    BadOptions { field: &'static str, value: String, expected: &'static str },
    #[error("{path}: {message}")]
    Io { path: PathBuf, message: String },
}

/// What the last frame did with its primitives.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FrameStats {
    /// Primitives at least partly inside the view frustum.
    pub drawn: usize,
    /// Primitives entirely outside it.
    pub culled: usize,
    /// Primitives that cannot be drawn: non-finite or non-orthonormal pose, size <= 0 or NaN.
    pub skipped: usize,
}

/// The renderer: options plus buffers reused from frame to frame.
pub struct Renderer {
    options: RenderOptions,
    light: Vec3,
    /// cos/sin of the cylinder vertex angles, and of the facet mid-angles.
    ring: Vec<[f64; 2]>,
    ring_mid: Vec<[f64; 2]>,
    /// 1/depth of the nearest fragment per pixel (0 = nothing).
    inv_depth: Vec<f32>,
    surface_of: Vec<u32>,
    surfaces: Vec<Surface>,
    casters: Vec<Caster>,
    shadow_grid: ShadowGrid,
    scratch: Scratch,
    stats: FrameStats,
}

/// A primitive in world space, checked drawable.
#[derive(Debug, Clone, Copy)]
struct Caster {
    /// Position in the caller's primitive list.
    index: usize,
    pos: Vec3,
    rot: Mat3,
    primitive: Primitive,
    colour: Rgb,
    radius: f64,
}

/// How a surface that won a pixel is shaded.
#[derive(Debug, Clone, Copy)]
enum Shade {
    /// A plane with this world normal; `lit` and `unlit` are its final colours.
    Flat { normal: Vec3, lit: Rgb, unlit: Rgb },
    /// The side of a cylinder with this world axis through this point.
    CylinderSide { point: Vec3, axis: Vec3 },
}

#[derive(Debug, Clone, Copy)]
struct Surface {
    colour: [f64; 3],
    caster: usize,
    shade: Shade,
}

/// The camera as the rasterizer uses it.
struct View {
    /// World-from-camera rotation and the camera position.
    cam_rot: Mat3,
    eye: Vec3,
    focal: f64,
    cx: f64,
    cy: f64,
    width: usize,
    height: usize,
    /// tan of the half field of view, horizontally and vertically.
    tan_half: [f64; 2],
}

impl View {
    fn new(camera: &CameraSpec) -> Self {
        let tan_y = (camera.fovy_deg.to_radians() / 2.0).tan();
        let (w, h) = (camera.width as f64, camera.height as f64);
        View {
            cam_rot: camera.pose.rot,
            eye: camera.pose.pos,
            focal: h / 2.0 / tan_y,
            cx: w / 2.0,
            cy: h / 2.0,
            width: camera.width,
            height: camera.height,
            tan_half: [tan_y * w / h, tan_y],
        }
    }

    /// A world point in camera coordinates.
    fn to_camera(&self, p: Vec3) -> Vec3 {
        mat_t_vec(&self.cam_rot, sub(p, self.eye))
    }

    /// A world direction in camera coordinates.
    fn dir_to_camera(&self, d: Vec3) -> Vec3 {
        mat_t_vec(&self.cam_rot, d)
    }

    fn project(&self, p: Vec3) -> [f64; 2] {
        let t = -p[2];
        [self.cx + self.focal * p[0] / t, self.cy - self.focal * p[1] / t]
    }

    /// The world point seen at pixel (i, j) with 1/depth `inv_depth`.
    fn world_point(&self, i: usize, j: usize, inv_depth: f32) -> Vec3 {
        let t = 1.0 / inv_depth as f64;
        let dir = [(i as f64 + 0.5 - self.cx) / self.focal, -(j as f64 + 0.5 - self.cy) / self.focal, -1.0];
        add(self.eye, mat_vec(&self.cam_rot, scale(dir, t)))
    }

    /// Whether a sphere (camera-space centre) can touch the view frustum.
    fn sees_sphere(&self, c: Vec3, r: f64) -> bool {
        let t = -c[2];
        if t + r < NEAR_PLANE {
            return false;
        }
        // Side planes through the eye: |x| <= t tan_x, |y| <= t tan_y.
        (0..2).all(|k| {
            let tan = self.tan_half[k];
            let norm = (1.0 + tan * tan).sqrt();
            (c[k].abs() - tan * t) / norm <= r
        })
    }
}

/// Buffers for one polygon: clipping ping-pong, screen vertices and edges.
#[derive(Default)]
struct Scratch {
    clip_in: Vec<Vec3>,
    clip_out: Vec<Vec3>,
    screen: Vec<[f64; 2]>,
    edges: Vec<Edge>,
    corners: Vec<Vec3>,
}

/// A polygon edge as a left or right bound of each row's span.
#[derive(Debug, Clone, Copy)]
struct Edge {
    /// The upper endpoint (smaller v) and du/dv; computed from the endpoints in a fixed order,
    /// so the two polygons sharing an edge get the same crossing, bit for bit.
    u0: f64,
    v0: f64,
    slope: f64,
    left: bool,
}

impl Renderer {
    pub fn new(options: RenderOptions) -> Result<Self, RenderError> {
        let light = normalise(options.light_dir).ok_or_else(|| RenderError::BadOptions {
            field: "light_dir",
            value: format!("{:?}", options.light_dir),
            expected: "a finite non-zero vector",
        })?;
        for (field, v) in [("ambient", options.ambient), ("diffuse", options.diffuse)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(RenderError::BadOptions { field, value: v.to_string(), expected: "a finite value >= 0" });
            }
        }
        let angle = |k: f64| {
            let a = std::f64::consts::TAU * k / CYLINDER_SEGMENTS as f64;
            [a.cos(), a.sin()]
        };
        Ok(Renderer {
            options,
            light,
            ring: (0..CYLINDER_SEGMENTS).map(|k| angle(k as f64)).collect(),
            ring_mid: (0..CYLINDER_SEGMENTS).map(|k| angle(k as f64 + 0.5)).collect(),
            inv_depth: Vec::new(),
            surface_of: Vec::new(),
            surfaces: Vec::new(),
            casters: Vec::new(),
            shadow_grid: ShadowGrid::default(),
            scratch: Scratch::default(),
            stats: FrameStats::default(),
        })
    }

    pub fn options(&self) -> &RenderOptions {
        &self.options
    }

    /// What the last frame did with its primitives.
    pub fn last_stats(&self) -> FrameStats {
        self.stats
    }

    /// For each pixel of the last frame (row-major), the index in its `prims` of the primitive
    /// seen there, `None` for background: a segmentation mask.
    pub fn last_segmentation(&self) -> Vec<Option<usize>> {
        self.surface_of
            .iter()
            .map(|&id| (id != NO_SURFACE).then(|| self.casters[self.surfaces[id as usize].caster].index))
            .collect()
    }

    /// Draws `prims` from `camera`, or says why the camera cannot be used. Undrawable
    /// primitives are skipped (see [`FrameStats::skipped`]).
    pub fn try_render(&mut self, prims: &[VisualPrim], camera: &CameraSpec) -> Result<Image, RenderError> {
        validate_camera(camera)?;
        let view = View::new(camera);
        let n = camera.width * camera.height;
        self.inv_depth.clear();
        self.inv_depth.resize(n, 0.0);
        self.surface_of.clear();
        self.surface_of.resize(n, NO_SURFACE);
        self.surfaces.clear();
        self.stats = FrameStats::default();
        self.collect_casters(prims);
        if self.options.shadows {
            self.shadow_grid.build(&self.casters, self.light);
        }
        for idx in 0..self.casters.len() {
            let caster = self.casters[idx];
            let centre = view.to_camera(caster.pos);
            if !view.sees_sphere(centre, caster.radius) {
                self.stats.culled += 1;
                continue;
            }
            self.stats.drawn += 1;
            let axes = [0, 1, 2].map(|k| view.dir_to_camera(column(&caster.rot, k)));
            match caster.primitive {
                Primitive::Box { half } => self.draw_box(&view, idx, centre, axes, half),
                Primitive::Cylinder { radius, half_height } => {
                    self.draw_cylinder(&view, idx, centre, axes, radius, half_height)
                }
            }
        }
        let mut image = Image::new(camera.height, camera.width);
        self.resolve(&view, &mut image);
        Ok(image)
    }

    /// The drawable primitives, in input order, in world space.
    fn collect_casters(&mut self, prims: &[VisualPrim]) {
        self.casters.clear();
        for (index, p) in prims.iter().enumerate() {
            match caster_of(index, p) {
                Some(c) => self.casters.push(c),
                None => self.stats.skipped += 1,
            }
        }
    }

    fn push_flat_surface(&mut self, caster: usize, normal_world: Vec3) -> u32 {
        let colour = self.casters[caster].colour.map(f64::from);
        let lambert = dot(normal_world, self.light).max(0.0);
        let lit = self.shade(colour, lambert);
        let unlit = self.shade(colour, 0.0);
        self.push_surface(Surface { colour, caster, shade: Shade::Flat { normal: normal_world, lit, unlit } })
    }

    fn push_surface(&mut self, s: Surface) -> u32 {
        self.surfaces.push(s);
        (self.surfaces.len() - 1) as u32
    }

    fn draw_box(&mut self, view: &View, caster: usize, centre: Vec3, axes: [Vec3; 3], half: Vec3) {
        // Corner k has sign + on axis a where bit a of k is set; faces list corners in order
        // around the face. Corners are computed once, so neighbouring faces share them exactly.
        const FACES: [(usize, f64, [usize; 4]); 6] = [
            (0, 1.0, [1, 3, 7, 5]),
            (0, -1.0, [0, 2, 6, 4]),
            (1, 1.0, [2, 3, 7, 6]),
            (1, -1.0, [0, 1, 5, 4]),
            (2, 1.0, [4, 5, 7, 6]),
            (2, -1.0, [0, 1, 3, 2]),
        ];
        let mut corners = std::mem::take(&mut self.scratch.corners);
        corners.clear();
        corners.extend((0..8).map(|k| {
            let s = |a: usize| if k >> a & 1 == 1 { half[a] } else { -half[a] };
            add(add(add(centre, scale(axes[0], s(0))), scale(axes[1], s(1))), scale(axes[2], s(2)))
        }));
        for (axis, sign, idx) in FACES {
            let normal = scale(axes[axis], sign);
            let offset = dot(normal, corners[idx[0]]);
            if !(offset < 0.0) {
                continue; // back-facing or edge-on
            }
            let world_normal = scale(column(&self.casters[caster].rot, axis), sign);
            let id = self.push_flat_surface(caster, world_normal);
            self.scratch.clip_in.clear();
            self.scratch.clip_in.extend(idx.iter().map(|&k| corners[k]));
            self.raster_polygon(view, normal, offset, id);
        }
        self.scratch.corners = corners;
    }

    fn draw_cylinder(
        &mut self,
        view: &View,
        caster: usize,
        centre: Vec3,
        axes: [Vec3; 3],
        radius: f64,
        half_height: f64,
    ) {
        let n = CYLINDER_SEGMENTS;
        // Radius of the n-gon with the circle's area, so silhouettes are unbiased.
        let polygon_radius =
            radius * (std::f64::consts::TAU / (n as f64 * (std::f64::consts::TAU / n as f64).sin())).sqrt();
        let bottom_centre = sub(centre, scale(axes[2], half_height));
        let top_centre = add(centre, scale(axes[2], half_height));
        let mut corners = std::mem::take(&mut self.scratch.corners);
        corners.clear();
        for c in [bottom_centre, top_centre] {
            corners.extend(self.ring.iter().map(|&[cos, sin]| {
                add(add(c, scale(axes[0], polygon_radius * cos)), scale(axes[1], polygon_radius * sin))
            }));
        }
        let world = self.casters[caster];
        let side_id = self.push_surface(Surface {
            colour: world.colour.map(f64::from),
            caster,
            shade: Shade::CylinderSide { point: world.pos, axis: column(&world.rot, 2) },
        });
        for k in 0..n {
            let [cos, sin] = self.ring_mid[k];
            let normal = add(scale(axes[0], cos), scale(axes[1], sin));
            let next = (k + 1) % n;
            let offset = dot(normal, corners[k]);
            if !(offset < 0.0) {
                continue;
            }
            self.scratch.clip_in.clear();
            self.scratch.clip_in.extend([corners[k], corners[next], corners[n + next], corners[n + k]]);
            self.raster_polygon(view, normal, offset, side_id);
        }
        for (sign, ring_start) in [(1.0, n), (-1.0, 0)] {
            let normal = scale(axes[2], sign);
            let offset = dot(normal, corners[ring_start]);
            if !(offset < 0.0) {
                continue;
            }
            let id = self.push_flat_surface(caster, scale(column(&world.rot, 2), sign));
            self.scratch.clip_in.clear();
            self.scratch.clip_in.extend_from_slice(&corners[ring_start..ring_start + n]);
            self.raster_polygon(view, normal, offset, id);
        }
        self.scratch.corners = corners;
    }

    /// Scan-converts the convex planar polygon in `scratch.clip_in` (camera space, front-facing:
    /// its plane is `normal . p = offset` with `offset < 0`) into the depth and surface buffers.
    fn raster_polygon(&mut self, view: &View, normal: Vec3, offset: f64, id: u32) {
        let s = &mut self.scratch;
        clip_near(&s.clip_in, &mut s.clip_out);
        if s.clip_out.len() < 3 {
            return;
        }
        s.screen.clear();
        s.screen.extend(s.clip_out.iter().map(|&p| view.project(p)));
        let Some(bounds) = polygon_edges(&s.screen, &mut s.edges) else { return };
        let (w, h) = (view.width, view.height);
        let Some((j0, j1)) = pixel_range(bounds.v_min, bounds.v_max, h) else { return };
        // 1/depth is affine in the pixel coordinates over a plane: n . (t dir(u, v)) = offset.
        let au = normal[0] / (view.focal * offset);
        let av = -normal[1] / (view.focal * offset);
        let c0 = (-normal[0] * view.cx / view.focal + normal[1] * view.cy / view.focal - normal[2]) / offset;
        for j in j0..=j1 {
            let yc = j as f64 + 0.5;
            let (mut xl, mut xr) = (bounds.u_min, bounds.u_max);
            for e in &s.edges {
                let x = e.u0 + (yc - e.v0) * e.slope;
                if e.left {
                    xl = xl.max(x);
                } else {
                    xr = xr.min(x);
                }
            }
            let Some((i0, i1)) = pixel_range(xl, xr, w) else { continue };
            let step = au as f32;
            let mut z = (c0 + av * yc + au * (i0 as f64 + 0.5)) as f32;
            let row = j * w;
            let depth = &mut self.inv_depth[row + i0..=row + i1];
            let surf = &mut self.surface_of[row + i0..=row + i1];
            for (d, sf) in depth.iter_mut().zip(surf.iter_mut()) {
                if z > *d {
                    *d = z;
                    *sf = id;
                }
                z += step;
            }
        }
    }

    /// Shades every pixel from the surface that won it.
    fn resolve(&self, view: &View, image: &mut Image) {
        let bg = self.options.background;
        let shadows = self.options.shadows;
        let mut pixels = image.rgb.chunks_exact_mut(3);
        for j in 0..view.height {
            for i in 0..view.width {
                let idx = j * view.width + i;
                let id = self.surface_of[idx];
                let rgb = if id == NO_SURFACE {
                    bg
                } else {
                    let s = &self.surfaces[id as usize];
                    match s.shade {
                        Shade::Flat { lit, .. } if !shadows => lit,
                        Shade::Flat { normal, lit, unlit } => {
                            let p = view.world_point(i, j, self.inv_depth[idx]);
                            if dot(normal, self.light) > 0.0 && !self.in_shadow(p, normal, s.caster) {
                                lit
                            } else {
                                unlit
                            }
                        }
                        Shade::CylinderSide { point, axis } => {
                            let p = view.world_point(i, j, self.inv_depth[idx]);
                            let normal = cylinder_normal(p, point, axis);
                            let mut lambert = dot(normal, self.light).max(0.0);
                            if shadows && lambert > 0.0 && self.in_shadow(p, normal, s.caster) {
                                lambert = 0.0;
                            }
                            self.shade(s.colour, lambert)
                        }
                    }
                };
                if let Some(px) = pixels.next() {
                    px[0] = rgb[0];
                    px[1] = rgb[1];
                    px[2] = rgb[2];
                }
            }
        }
    }

    fn shade(&self, colour: [f64; 3], lambert: f64) -> Rgb {
        let k = self.options.ambient + self.options.diffuse * lambert;
        colour.map(|c| (c * k).round().clamp(0.0, 255.0) as u8)
    }

    /// Whether any primitive but `own` (convex, so it cannot shadow its own lit side) blocks
    /// the ray from `p` towards the light.
    fn in_shadow(&self, p: Vec3, normal: Vec3, own: usize) -> bool {
        let origin = add(p, scale(normal, SHADOW_BIAS));
        let g = &self.shadow_grid;
        let [a, b] = g.light_coords(origin);
        g.candidates(a, b).any(|k| k != own && g.covers(k, a, b) && ray_hits(&self.casters[k], origin, self.light))
    }
}

/// Shadow-ray culling: every caster's bounding sphere seen along the light is a circle in the
/// plane perpendicular to it; small circles are bucketed in a uniform grid of that plane, so a
/// shadow ray tests the large casters (table, floor, legs) and the few small ones in its cell.
#[derive(Debug, Default)]
struct ShadowGrid {
    axes: [Vec3; 2],
    /// Per caster: centre in light-plane coordinates and radius.
    circles: Vec<[f64; 3]>,
    large: Vec<usize>,
    origin: [f64; 2],
    cell: f64,
    dims: [usize; 2],
    /// Cell c's casters are `items[starts[c]..starts[c + 1]]` (compressed rows).
    starts: Vec<usize>,
    items: Vec<usize>,
}

impl ShadowGrid {
    /// Casters with a bounding radius above this are tested by every shadow ray.
    const LARGE_RADIUS: f64 = 0.3;
    const CELL: f64 = 0.04;
    const MAX_CELLS_PER_SIDE: usize = 64;

    fn build(&mut self, casters: &[Caster], light: Vec3) {
        let e1 = normalise(cross(light, [0.0, 0.0, 1.0]))
            .or_else(|| normalise(cross(light, [1.0, 0.0, 0.0])))
            .unwrap_or([1.0, 0.0, 0.0]);
        self.axes = [e1, cross(light, e1)];
        let axes = self.axes;
        self.circles.clear();
        self.circles.extend(casters.iter().map(|c| [dot(c.pos, axes[0]), dot(c.pos, axes[1]), c.radius]));
        self.large.clear();
        self.large.extend((0..casters.len()).filter(|&k| casters[k].radius > Self::LARGE_RADIUS));
        let small = || (0..casters.len()).filter(|&k| casters[k].radius <= Self::LARGE_RADIUS);
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for k in small() {
            let [a, b, r] = self.circles[k];
            lo = [lo[0].min(a - r), lo[1].min(b - r)];
            hi = [hi[0].max(a + r), hi[1].max(b + r)];
        }
        self.starts.clear();
        self.items.clear();
        if !(lo[0] <= hi[0]) {
            self.dims = [0, 0];
            self.starts.push(0);
            return;
        }
        let extent = (hi[0] - lo[0]).max(hi[1] - lo[1]);
        self.cell = Self::CELL.max(extent / Self::MAX_CELLS_PER_SIDE as f64);
        self.origin = lo;
        self.dims = [0, 1].map(|i| (((hi[i] - lo[i]) / self.cell).floor() as usize + 1).min(Self::MAX_CELLS_PER_SIDE));
        let cells = self.dims[0] * self.dims[1];
        // Counting pass, prefix sums, filling pass: deterministic order within each cell.
        let mut counts = vec![0usize; cells + 1];
        for k in small() {
            self.for_cells_of(k, |c| counts[c + 1] += 1);
        }
        for c in 0..cells {
            counts[c + 1] += counts[c];
        }
        self.starts = counts.clone();
        let mut items = std::mem::take(&mut self.items);
        items.resize(counts[cells], 0);
        for k in small() {
            self.for_cells_of(k, |c| {
                items[counts[c]] = k;
                counts[c] += 1;
            });
        }
        self.items = items;
    }

    fn light_coords(&self, p: Vec3) -> [f64; 2] {
        [dot(p, self.axes[0]), dot(p, self.axes[1])]
    }

    fn cell_index(&self, a: f64, b: f64) -> Option<usize> {
        let i = ((a - self.origin[0]) / self.cell).floor();
        let j = ((b - self.origin[1]) / self.cell).floor();
        let inside = i >= 0.0 && j >= 0.0 && (i as usize) < self.dims[0] && (j as usize) < self.dims[1];
        inside.then(|| j as usize * self.dims[0] + i as usize)
    }

    fn for_cells_of(&self, k: usize, mut f: impl FnMut(usize)) {
        let [a, b, r] = self.circles[k];
        let clamp = |v: f64, n: usize| (v.floor().max(0.0) as usize).min(n - 1);
        let (i0, i1) = (
            clamp((a - r - self.origin[0]) / self.cell, self.dims[0]),
            clamp((a + r - self.origin[0]) / self.cell, self.dims[0]),
        );
        let (j0, j1) = (
            clamp((b - r - self.origin[1]) / self.cell, self.dims[1]),
            clamp((b + r - self.origin[1]) / self.cell, self.dims[1]),
        );
        for j in j0..=j1 {
            for i in i0..=i1 {
                f(j * self.dims[0] + i);
            }
        }
    }

    /// The casters a shadow ray through light-plane point (a, b) may meet, in caster order
    /// within each of the two groups.
    fn candidates(&self, a: f64, b: f64) -> impl Iterator<Item = usize> + '_ {
        let cell: &[usize] = match self.cell_index(a, b) {
            Some(c) => &self.items[self.starts[c]..self.starts[c + 1]],
            None => &[],
        };
        self.large.iter().copied().chain(cell.iter().copied())
    }

    fn covers(&self, k: usize, a: f64, b: f64) -> bool {
        let [ca, cb, r] = self.circles[k];
        (a - ca) * (a - ca) + (b - cb) * (b - cb) <= r * r
    }
}

impl FrameRenderer for Renderer {
    /// [`Renderer::try_render`]; a camera it rejects gives a background-filled image of the
    /// requested size (an empty one if the size itself is out of range), so a bad camera in a
    /// long rollout shows up in the frames instead of aborting it.
    fn render(&mut self, prims: &[VisualPrim], camera: &CameraSpec) -> Image {
        self.try_render(prims, camera).unwrap_or_else(|_| {
            if camera.width <= MAX_IMAGE_SIDE && camera.height <= MAX_IMAGE_SIDE {
                let mut image = Image::new(camera.height, camera.width);
                for px in image.rgb.chunks_exact_mut(3) {
                    px.copy_from_slice(&self.options.background);
                }
                image
            } else {
                Image::new(0, 0)
            }
        })
    }
}

/// Checks a camera: finite orthonormal pose, field of view in (0, 180) degrees, image sides at
/// most [`MAX_IMAGE_SIDE`] (zero is allowed and gives an empty image).
pub fn validate_camera(camera: &CameraSpec) -> Result<(), RenderError> {
    let bad = |field, value: String, expected| Err(RenderError::BadCamera { field, value, expected });
    if !camera.pose.pos.iter().all(|v| v.is_finite()) {
        return bad("pose.pos", format!("{:?}", camera.pose.pos), "finite coordinates");
    }
    if !is_rotation(&camera.pose.rot) {
        return bad("pose.rot", format!("{:?}", camera.pose.rot), "a rotation matrix (orthonormal, det +1)");
    }
    if !(camera.fovy_deg > 0.0 && camera.fovy_deg < 180.0) {
        return bad("fovy_deg", camera.fovy_deg.to_string(), "a value in (0, 180)");
    }
    for (field, v) in [("height", camera.height), ("width", camera.width)] {
        if v > MAX_IMAGE_SIDE {
            return bad(field, v.to_string(), "at most 8192 pixels");
        }
    }
    Ok(())
}

/// The world-space caster of a primitive, or `None` if it cannot be drawn.
fn caster_of(index: usize, p: &VisualPrim) -> Option<Caster> {
    if !p.pose.pos.iter().all(|v| v.is_finite()) || !is_rotation(&p.pose.rot) {
        return None;
    }
    let positive = |v: f64| v.is_finite() && v > 0.0;
    let radius = match p.primitive {
        Primitive::Box { half } if half.iter().all(|&h| positive(h)) => norm(half),
        Primitive::Cylinder { radius, half_height } if positive(radius) && positive(half_height) => {
            // The drawn 24-gon reaches slightly past the circle.
            (radius * radius * 1.02 + half_height * half_height).sqrt()
        }
        _ => return None,
    };
    Some(Caster { index, pos: p.pose.pos, rot: p.pose.rot, primitive: p.primitive, colour: p.colour, radius })
}

fn is_rotation(r: &Mat3) -> bool {
    if !r.iter().flatten().all(|v| v.is_finite()) {
        return false;
    }
    let orthonormal = (0..3).all(|a| {
        (0..3).all(|b| {
            let d = dot(column(r, a), column(r, b));
            (d - if a == b { 1.0 } else { 0.0 }).abs() <= ROTATION_TOLERANCE
        })
    });
    orthonormal && dot(cross(column(r, 0), column(r, 1)), column(r, 2)) > 0.0
}

/// Sutherland-Hodgman against the near plane z = -NEAR_PLANE (camera looks along -z).
fn clip_near(input: &[Vec3], out: &mut Vec<Vec3>) {
    out.clear();
    let inside = |p: &Vec3| p[2] <= -NEAR_PLANE;
    if input.iter().all(inside) {
        out.extend_from_slice(input);
        return;
    }
    for (k, a) in input.iter().enumerate() {
        let b = &input[(k + 1) % input.len()];
        if inside(a) {
            out.push(*a);
        }
        if inside(a) != inside(b) {
            // From the inside endpoint, whichever way the edge is traversed: the polygon on the
            // other side of this edge computes the same point.
            let (i, o) = if inside(a) { (a, b) } else { (b, a) };
            let s = (-NEAR_PLANE - i[2]) / (o[2] - i[2]);
            out.push([i[0] + (o[0] - i[0]) * s, i[1] + (o[1] - i[1]) * s, -NEAR_PLANE]);
        }
    }
}

struct Bounds {
    u_min: f64,
    u_max: f64,
    v_min: f64,
    v_max: f64,
}

/// The left/right edges of a convex screen polygon, or `None` if it has no area.
fn polygon_edges(screen: &[[f64; 2]], edges: &mut Vec<Edge>) -> Option<Bounds> {
    let mut area2 = 0.0;
    let mut b =
        Bounds { u_min: f64::INFINITY, u_max: f64::NEG_INFINITY, v_min: f64::INFINITY, v_max: f64::NEG_INFINITY };
    for (k, p) in screen.iter().enumerate() {
        let q = screen[(k + 1) % screen.len()];
        area2 += p[0] * q[1] - q[0] * p[1];
        b.u_min = b.u_min.min(p[0]);
        b.u_max = b.u_max.max(p[0]);
        b.v_min = b.v_min.min(p[1]);
        b.v_max = b.v_max.max(p[1]);
    }
    if !(area2.abs() > 1e-12) {
        return None;
    }
    edges.clear();
    for (k, &a) in screen.iter().enumerate() {
        let b = screen[(k + 1) % screen.len()];
        if (b[1] - a[1]).abs() < 1e-9 {
            continue; // horizontal: the row range bounds it
        }
        let down = b[1] > a[1];
        let (top, bottom) = if down { (a, b) } else { (b, a) };
        // With v pointing down, a positive shoelace sum means downward edges bound on the right.
        edges.push(Edge {
            u0: top[0],
            v0: top[1],
            slope: (bottom[0] - top[0]) / (bottom[1] - top[1]),
            left: down != (area2 > 0.0),
        });
    }
    Some(b)
}

/// The pixels whose centres lie in [lo, hi], clamped to 0..n, or `None` if there are none.
fn pixel_range(lo: f64, hi: f64, n: usize) -> Option<(usize, usize)> {
    let first = (lo - 0.5).ceil().max(0.0);
    let last = (hi - 0.5).floor().min(n as f64 - 1.0);
    (first <= last).then_some((first as usize, last as usize))
}

fn cylinder_normal(p: Vec3, point: Vec3, axis: Vec3) -> Vec3 {
    let d = sub(p, point);
    let radial = sub(d, scale(axis, dot(d, axis)));
    normalise(radial).unwrap_or(axis)
}

/// Whether the ray `origin + s dir`, s > 0, meets the primitive.
fn ray_hits(c: &Caster, origin: Vec3, dir: Vec3) -> bool {
    // Bounding sphere first.
    let to_centre = sub(c.pos, origin);
    let along = dot(to_centre, dir);
    if along < -c.radius || dot(to_centre, to_centre) - along * along > c.radius * c.radius {
        return false;
    }
    let o = mat_t_vec(&c.rot, sub(origin, c.pos));
    let d = mat_t_vec(&c.rot, dir);
    let (mut near, mut far) = (0.0_f64, f64::INFINITY);
    let (half, radial) = match c.primitive {
        Primitive::Box { half } => (half, None),
        Primitive::Cylinder { radius, half_height } => ([f64::INFINITY, f64::INFINITY, half_height], Some(radius)),
    };
    for a in 0..3 {
        if half[a].is_infinite() {
            continue;
        }
        if d[a].abs() < 1e-12 {
            if o[a].abs() > half[a] {
                return false;
            }
            continue;
        }
        let (t1, t2) = ((-half[a] - o[a]) / d[a], (half[a] - o[a]) / d[a]);
        near = near.max(t1.min(t2));
        far = far.min(t1.max(t2));
    }
    if let Some(r) = radial {
        // |o_xy + s d_xy|^2 <= r^2
        let qa = d[0] * d[0] + d[1] * d[1];
        let qb = o[0] * d[0] + o[1] * d[1];
        let qc = o[0] * o[0] + o[1] * o[1] - r * r;
        if qa < 1e-18 {
            if qc > 0.0 {
                return false;
            }
        } else {
            let disc = qb * qb - qa * qc;
            if disc < 0.0 {
                return false;
            }
            let root = disc.sqrt();
            near = near.max((-qb - root) / qa);
            far = far.min((-qb + root) / qa);
        }
    }
    near <= far && far > 0.0
}

/// Writes an image as an 8-bit RGB PNG, atomically ([`crate::util::fs::write_atomic`]).
pub fn write_png(image: &Image, path: &Path) -> Result<(), RenderError> {
    let io = |message: String| RenderError::Io { path: path.to_owned(), message };
    if image.width == 0 || image.height == 0 || image.rgb.len() != image.width * image.height * 3 {
        return Err(io(format!(
            "cannot encode a {}x{} image with {} bytes",
            image.width,
            image.height,
            image.rgb.len()
        )));
    }
    let mut bytes = Vec::new();
    let mut encoder = png::Encoder::new(&mut bytes, image.width as u32, image.height as u32);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let encode = || -> Result<(), png::EncodingError> {
        let mut writer = encoder.write_header()?;
        writer.write_image_data(&image.rgb)?;
        writer.finish()
    };
    encode().map_err(|e| io(format!("encoding: {e}")))?;
    crate::util::fs::write_atomic(path, bytes).map_err(|e| io(format!("writing: {e}")))
}

/// The pose of a camera at `eye` looking at `target` with world `up` roughly up in the image
/// (MuJoCo convention: local -z forward, local +y up). `None` if `up` is parallel to the view.
pub fn look_at(eye: Vec3, target: Vec3, up: Vec3) -> Option<Pose> {
    let back = normalise(sub(eye, target))?;
    let right = normalise(cross(up, back))?;
    let cam_up = cross(back, right);
    Some(Pose { pos: eye, rot: [0, 1, 2].map(|i| [right[i], cam_up[i], back[i]]) })
}

/// Timing of repeated frames: wall-clock and this thread's CPU time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BenchResult {
    pub frames: usize,
    pub wall_s: f64,
    /// `None` where the OS does not report per-thread CPU time (Linux's
    /// `/proc/thread-self/schedstat` is read).
    pub cpu_s: Option<f64>,
}

impl BenchResult {
    pub fn frames_per_s(&self) -> f64 {
        self.frames as f64 / self.wall_s
    }

    pub fn frames_per_cpu_s(&self) -> Option<f64> {
        self.cpu_s.map(|c| self.frames as f64 / c)
    }
}

/// Renders every camera `rounds` times on this thread and times it (`speci render --bench`,
/// the timing print of `tests/sim_render.rs`).
pub fn bench(
    renderer: &mut Renderer,
    prims: &[VisualPrim],
    cameras: &[CameraSpec],
    rounds: usize,
) -> Result<BenchResult, RenderError> {
    let cpu0 = thread_cpu_seconds();
    let wall = std::time::Instant::now();
    for _ in 0..rounds {
        for camera in cameras {
            std::hint::black_box(renderer.try_render(prims, camera)?);
        }
    }
    let wall_s = wall.elapsed().as_secs_f64();
    let cpu_s = cpu0.zip(thread_cpu_seconds()).map(|(a, b)| b - a);
    Ok(BenchResult { frames: rounds * cameras.len(), wall_s, cpu_s })
}

fn thread_cpu_seconds() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let ns: f64 = text.split_whitespace().next()?.parse().ok()?;
    Some(ns * 1e-9)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::cameras::{agentview, eye_in_hand, initial_prims};
    use crate::sim::interface::home_ee_pose;
    use crate::sim::scene::Scene;
    use crate::sim::suites::{LiberoFiles, SuiteId};

    /// The shadow grid only culls: every shadow ray it answers, testing all casters answers
    /// the same, on real scenes seen by both cameras.
    #[test]
    fn shadow_grid_agrees_with_testing_every_caster() {
        let files = LiberoFiles::locate().unwrap();
        for (suite, index) in [(SuiteId::LiberoSpatial, 9), (SuiteId::Libero10, 3), (SuiteId::LiberoObject, 0)] {
            let task = files.load_task(suite, index).unwrap();
            let scene = Scene::for_task(&task).unwrap();
            let prims = initial_prims(&scene, 1).unwrap();
            let mut r = Renderer::new(RenderOptions { shadows: true, ..RenderOptions::default() }).unwrap();
            for cam in [agentview(task.problem_class, 64), eye_in_hand(&home_ee_pose(&scene.workspace), 64)] {
                r.try_render(&prims, &cam).unwrap();
                let view = View::new(&cam);
                let mut shadowed = 0;
                for j in 0..64 {
                    for i in 0..64 {
                        let id = r.surface_of[j * 64 + i];
                        if id == NO_SURFACE {
                            continue;
                        }
                        let s = r.surfaces[id as usize];
                        let p = view.world_point(i, j, r.inv_depth[j * 64 + i]);
                        let normal = match s.shade {
                            Shade::Flat { normal, .. } => normal,
                            Shade::CylinderSide { point, axis } => cylinder_normal(p, point, axis),
                        };
                        let origin = add(p, scale(normal, SHADOW_BIAS));
                        let all =
                            r.casters.iter().enumerate().any(|(k, c)| k != s.caster && ray_hits(c, origin, r.light));
                        assert_eq!(r.in_shadow(p, normal, s.caster), all, "{suite} {index}: pixel ({i}, {j})");
                        shadowed += all as usize;
                    }
                }
                assert!(shadowed > 0, "{suite} {index}: some pixels are in shadow");
            }
        }
    }
}
