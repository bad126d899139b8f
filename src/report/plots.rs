//! The paper's figures, drawn with plotters as PNG and SVG from the same drawing code:
//! * Fig. 3: success on each task over the whole task sequence, one line per policy;
//! * Fig. 4: the top-10 selected skills per evaluated task, coloured by source subset;
//! * Fig. 5: FWT and AUC of each policy (narrow bars) against the upper bounds (wide bars:
//!   Sequential for FWT, Multitask for AUC, paper Sec. IV-A-3).
//!
//! Text is laid out with ab_glyph from a TrueType file given at run time (default: Debian's
//! `fonts-dejavu-core`, which `scripts/setup.sh` installs), so no system font library is involved
//! and the same inputs give the same bytes.

use super::skill_usage::SkillCount;
use super::ReportError;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// Where the default font lives on Debian (package fonts-dejavu-core).
pub const DEFAULT_FONT: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";
const FAMILY: &str = "sans-serif";

/// Distinct colours for policies and skill subsets (Tableau 10).
const COLOURS: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

pub fn colour(i: usize) -> RGBColor {
    COLOURS[i % COLOURS.len()]
}

static FONT: OnceLock<PathBuf> = OnceLock::new();

/// Registers the TrueType font used for all text, once per process. A second call with another
/// file is an error, since plotters keeps one global font table.
pub fn use_font(path: &Path) -> Result<(), ReportError> {
    let bad = |message: String| ReportError::Plot { name: "font".into(), message };
    if let Some(done) = FONT.get() {
        return if done == path {
            Ok(())
        } else {
            Err(bad(format!("{} requested, {} already in use", path.display(), done.display())))
        };
    }
    let bytes = std::fs::read(path).map_err(|source| ReportError::Io { path: path.to_owned(), source })?;
    // plotters wants 'static font bytes; one font per process, so leaking it is bounded.
    let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
    plotters::style::register_font(FAMILY, FontStyle::Normal, bytes)
        .map_err(|_| bad(format!("{}: not a TrueType/OpenType font", path.display())))?;
    FONT.set(path.to_owned()).ok();
    Ok(())
}

/// A line of one panel: label and (x, y) points.
#[derive(Debug, Clone, PartialEq)]
pub struct Line {
    pub label: String,
    pub colour: usize,
    pub points: Vec<(f64, f64)>,
}

/// Fig. 3: one panel per task.
#[derive(Debug, Clone, PartialEq)]
pub struct SequencePlot {
    pub title: String,
    pub n_tasks: usize,
    /// panels[i]: the lines of task i.
    pub panels: Vec<Vec<Line>>,
}

/// Fig. 5: per suite and policy, a lifelong value and its upper bound, for FWT and AUC.
#[derive(Debug, Clone, PartialEq)]
pub struct BoundPlot {
    pub title: String,
    pub suites: Vec<String>,
    pub policies: Vec<String>,
    /// [metric 0 = FWT, 1 = AUC][suite][policy].
    pub values: [Vec<Vec<BoundBar>>; 2],
}

/// One policy's bar pair of Fig. 5; `None` where no run exists.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoundBar {
    pub value: Option<f64>,
    pub bound: Option<f64>,
}

/// Fig. 4: per evaluated task (panel title), its top skills.
#[derive(Debug, Clone, PartialEq)]
pub struct SkillPlot {
    pub title: String,
    pub panels: Vec<(String, Vec<SkillCount>)>,
}

/// A figure written as `<stem>.png` and `<stem>.svg`; the SVG text is kept for inlining in HTML.
#[derive(Debug, Clone)]
pub struct Figure {
    pub stem: String,
    pub svg: String,
}

type DrawResult<DB> = Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

/// A figure that can draw itself on any plotters backend (so PNG and SVG share the code).
trait Draw {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB>;
}

fn both_formats(dir: &Path, stem: &str, size: (u32, u32), plot: &impl Draw) -> Result<Figure, ReportError> {
    let fail = |e: String| ReportError::Plot { name: stem.to_owned(), message: e };
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        plot.draw(&root).map_err(|e| fail(e.to_string()))?;
        root.present().map_err(|e| fail(e.to_string()))?;
    }
    let png = dir.join(format!("{stem}.png"));
    {
        let root = BitMapBackend::new(&png, size).into_drawing_area();
        plot.draw(&root).map_err(|e| fail(e.to_string()))?;
        root.present().map_err(|e| fail(format!("{}: {e}", png.display())))?;
    }
    let svg_path = dir.join(format!("{stem}.svg"));
    std::fs::write(&svg_path, &svg).map_err(|source| ReportError::Io { path: svg_path, source })?;
    Ok(Figure { stem: stem.to_owned(), svg })
}

/// Fig. 3, written to `dir`.
pub fn sequence_figure(dir: &Path, stem: &str, plot: &SequencePlot) -> Result<Figure, ReportError> {
    let (rows, cols) = plot.grid();
    let size = (260 * cols as u32, 210 * rows as u32 + 80);
    both_formats(dir, stem, size, plot)
}

impl SequencePlot {
    fn grid(&self) -> (usize, usize) {
        let cols = self.n_tasks.clamp(1, 5);
        (self.n_tasks.div_ceil(cols).max(1), cols)
    }
}

impl Draw for SequencePlot {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        draw_sequence(root, self)
    }
}

fn draw_sequence<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, plot: &SequencePlot) -> DrawResult<DB> {
    let (rows, cols) = plot.grid();
    root.fill(&WHITE)?;
    let (top, body) = root.split_vertically(40);
    top.titled(&plot.title, (FAMILY, 18))?;
    let (body, legend) = body.split_vertically(body.dim_in_pixel().1 as i32 - 40);
    for (i, area) in body.split_evenly((rows, cols)).iter().enumerate().take(plot.n_tasks) {
        let mut chart = ChartBuilder::on(area)
            .caption(format!("Task {}", i + 1), (FAMILY, 14))
            .margin(6)
            .x_label_area_size(22)
            .y_label_area_size(30)
            .build_cartesian_2d(0f64..plot.n_tasks as f64, 0f64..1f64)?;
        chart
            .configure_mesh()
            .x_labels(plot.n_tasks.min(10) + 1)
            .y_labels(6)
            .x_label_formatter(&|x| format!("{x:.0}"))
            .label_style((FAMILY, 10))
            .draw()?;
        for line in plot.panels.get(i).into_iter().flatten() {
            let c = colour(line.colour);
            chart.draw_series(LineSeries::new(line.points.iter().copied(), c.stroke_width(2)))?;
            chart.draw_series(line.points.iter().map(|&p| Circle::new(p, 3, c.filled())))?;
        }
    }
    draw_legend(&legend, plot.panels.iter().flatten().map(|l| (l.label.as_str(), l.colour)))
}

/// One entry per distinct label, left to right.
fn draw_legend<'a, DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: impl Iterator<Item = (&'a str, usize)>,
) -> DrawResult<DB> {
    let mut seen: Vec<(&str, usize)> = Vec::new();
    for e in entries {
        if !seen.iter().any(|s| s.0 == e.0) {
            seen.push(e);
        }
    }
    let mut x = 20;
    for (label, c) in seen {
        area.draw(&Rectangle::new([(x, 14), (x + 14, 28)], colour(c).filled()))?;
        area.draw(&Text::new(label.to_owned(), (x + 20, 14), (FAMILY, 13)))?;
        x += 30 + 8 * label.len() as i32;
    }
    Ok(())
}

/// Fig. 5, written to `dir`.
pub fn bound_figure(dir: &Path, stem: &str, plot: &BoundPlot) -> Result<Figure, ReportError> {
    let size = (900, 640);
    both_formats(dir, stem, size, plot)
}

impl Draw for BoundPlot {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        draw_bounds(root, self)
    }
}

fn draw_bounds<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, plot: &BoundPlot) -> DrawResult<DB> {
    root.fill(&WHITE)?;
    let (top, body) = root.split_vertically(40);
    top.titled(&plot.title, (FAMILY, 18))?;
    let (body, legend) = body.split_vertically(body.dim_in_pixel().1 as i32 - 40);
    let n_pol = plot.policies.len().max(1) as f64;
    for (m, area) in body.split_evenly((2, 1)).iter().enumerate() {
        let name = ["FWT", "AUC"][m];
        let mut chart = ChartBuilder::on(area)
            .caption(
                format!("{name}: ours (narrow) vs upper bound (wide: {})", ["Sequential", "Multitask"][m]),
                (FAMILY, 14),
            )
            .margin(8)
            .x_label_area_size(24)
            .y_label_area_size(34)
            .build_cartesian_2d(0f64..plot.suites.len().max(1) as f64, 0f64..1f64)?;
        let suites = plot.suites.clone();
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(suites.len() * 2 + 1)
            .x_label_formatter(&|x| {
                let i = x.floor() as usize;
                if (x - i as f64 - 0.5).abs() < 1e-6 {
                    suites.get(i).cloned().unwrap_or_default()
                } else {
                    String::new()
                }
            })
            .label_style((FAMILY, 11))
            .draw()?;
        for (s, per_policy) in plot.values[m].iter().enumerate() {
            for (p, BoundBar { value, bound }) in per_policy.iter().enumerate() {
                let left = s as f64 + 0.1 + 0.8 * p as f64 / n_pol;
                let width = 0.8 / n_pol;
                let c = colour(p);
                if let Some(b) = bound {
                    chart.draw_series(std::iter::once(Rectangle::new(
                        [(left, 0.0), (left + width * 0.95, *b)],
                        c.mix(0.35).filled(),
                    )))?;
                }
                if let Some(v) = value {
                    let (l, r) = (left + width * 0.3, left + width * 0.65);
                    chart.draw_series(std::iter::once(Rectangle::new([(l, 0.0), (r, *v)], c.filled())))?;
                }
            }
        }
    }
    draw_legend(&legend, plot.policies.iter().enumerate().map(|(i, p)| (p.as_str(), i)))
}

/// Fig. 4, written to `dir`.
pub fn skill_figure(dir: &Path, stem: &str, plot: &SkillPlot) -> Result<Figure, ReportError> {
    let n = plot.panels.len().max(1);
    let size = (300 * n.min(4) as u32, 260 * n.div_ceil(4) as u32 + 80);
    both_formats(dir, stem, size, plot)
}

impl Draw for SkillPlot {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        draw_skills(root, self)
    }
}

fn draw_skills<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, plot: &SkillPlot) -> DrawResult<DB> {
    root.fill(&WHITE)?;
    let (top, body) = root.split_vertically(40);
    top.titled(&plot.title, (FAMILY, 18))?;
    let (body, legend) = body.split_vertically(body.dim_in_pixel().1 as i32 - 40);
    let n = plot.panels.len().max(1);
    let cols = n.min(4);
    let mut subsets: Vec<u32> = plot.panels.iter().flat_map(|(_, s)| s.iter().map(|x| x.subset)).collect();
    subsets.sort_unstable();
    subsets.dedup();
    for ((title, skills), area) in plot.panels.iter().zip(body.split_evenly((n.div_ceil(cols), cols)).iter()) {
        let max = skills.iter().map(|s| s.count).max().unwrap_or(1).max(1) as f64;
        let mut chart = ChartBuilder::on(area)
            .caption(title, (FAMILY, 14))
            .margin(8)
            .x_label_area_size(10)
            .y_label_area_size(40)
            .build_cartesian_2d(0f64..skills.len().max(1) as f64, 0f64..max * 1.15)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(0)
            .y_labels(5)
            .y_label_formatter(&|y| format!("{y:.0}"))
            .label_style((FAMILY, 10))
            .draw()?;
        for (i, SkillCount { skill, subset, count }) in skills.iter().enumerate() {
            let (c, x, y) = (colour(*subset as usize), i as f64, *count as f64);
            chart.draw_series(std::iter::once(Rectangle::new([(x + 0.1, 0.0), (x + 0.9, y)], c.filled())))?;
            chart.draw_series(std::iter::once(Text::new(
                format!("{skill}"),
                (x + 0.2, y + max * 0.1),
                (FAMILY, 10),
            )))?;
        }
    }
    let labels: Vec<String> = subsets.iter().map(|s| format!("subset of task {}", s + 1)).collect();
    draw_legend(&legend, labels.iter().zip(&subsets).map(|(l, s)| (l.as_str(), *s as usize)))
}

/// A run's learning curves: training loss and success rate against the run's epoch count, one
/// line per stage (written by `speci train` into its run directory).
#[derive(Debug, Clone, PartialEq)]
pub struct CurvePlot {
    pub title: String,
    pub loss: Vec<Line>,
    pub success: Vec<Line>,
}

/// The learning curves, written to `dir` as `<stem>.png` / `.svg`.
pub fn curve_figure(dir: &Path, stem: &str, plot: &CurvePlot) -> Result<Figure, ReportError> {
    both_formats(dir, stem, (900, 620), plot)
}

impl Draw for CurvePlot {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        root.fill(&WHITE)?;
        let (top, body) = root.split_vertically(36);
        top.titled(&self.title, (FAMILY, 16))?;
        let (upper, lower) = body.split_vertically(body.dim_in_pixel().1 as i32 / 2);
        let x_max =
            self.loss.iter().chain(&self.success).flat_map(|l| l.points.iter().map(|p| p.0)).fold(1.0f64, f64::max);
        let losses: Vec<f64> =
            self.loss.iter().flat_map(|l| l.points.iter().map(|p| p.1)).filter(|y| y.is_finite()).collect();
        let (lo, hi) = losses.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &y| (a.min(y), b.max(y)));
        let (lo, hi) = if lo.is_finite() && hi > lo {
            (lo - 0.05 * (hi - lo), hi + 0.05 * (hi - lo))
        } else {
            (lo.min(0.0) - 1.0, hi.max(0.0) + 1.0)
        };
        for (area, lines, y_range, label) in
            [(&upper, &self.loss, lo..hi, "training loss"), (&lower, &self.success, -0.02..1.02, "success rate")]
        {
            let mut chart = ChartBuilder::on(area)
                .margin(8)
                .x_label_area_size(28)
                .y_label_area_size(50)
                .build_cartesian_2d(0f64..x_max, y_range)?;
            chart.configure_mesh().x_desc("epoch (all stages)").y_desc(label).label_style((FAMILY, 11)).draw()?;
            for line in lines {
                let c = colour(line.colour);
                chart.draw_series(LineSeries::new(line.points.iter().copied(), c.stroke_width(2)))?;
                chart.draw_series(line.points.iter().map(|&p| Circle::new(p, 2, c.filled())))?;
            }
        }
        Ok(())
    }
}
