//! The contact sheet of `speci render --contact-sheet`: one agentview frame per task of the four
//! suites (each drawn by [`crate::sim::initial_view::render_initial`]) in a grid labelled by suite
//! (rows) and task index (columns).

use super::ReportError;
use crate::sim::initial_view::render_initial;
use crate::sim::interface::Image;
use crate::sim::render::{write_png, RenderError, Renderer};
use crate::sim::scene::SceneError;
use crate::sim::suites::{LiberoFiles, SuiteId, TaskError};
use plotters::prelude::*;
use std::path::Path;

/// Gaps and label sizes of the contact sheet (pixels).
const GAP: usize = 4;
const HEADER_HEIGHT: usize = 22;
const ROW_LABEL_WIDTH: usize = 118;
const FONT_PX: u32 = 14;

#[derive(Debug, thiserror::Error)]
pub enum SheetError {
    #[error(transparent)]
    Scene(#[from] SceneError),
    #[error(transparent)]
    Task(#[from] TaskError),
    #[error(transparent)]
    Render(#[from] RenderError),
    #[error("{suite} task {index}, seed {seed}: {source}")]
    Frame { suite: SuiteId, index: usize, seed: u64, source: SceneError },
    #[error(transparent)]
    Report(#[from] ReportError),
    #[error("contact sheet: {0}")]
    Draw(String),
    #[error("contact sheet: row {row} has a {got_h}x{got_w} frame, expected {want}x{want}")]
    FrameSize { row: String, got_h: usize, got_w: usize, want: usize },
}

/// Every task's first agentview frame at layout `seed`, `size` pixels square, one row per suite,
/// labelled in the font at `font`, written to `out` as PNG; a progress bar counts the tasks.
pub fn write_contact_sheet(
    files: &LiberoFiles,
    renderer: &mut Renderer,
    seed: u64,
    size: usize,
    font: &Path,
    out: &Path,
) -> Result<(), SheetError> {
    let bar = indicatif::ProgressBar::new(SuiteId::ALL.len() as u64 * 10).with_style(
        indicatif::ProgressStyle::with_template("{msg:>18} [{bar:40}] {pos}/{len} tasks")
            .expect("static template")
            .progress_chars("=> "),
    );
    let mut rows = Vec::new();
    for suite in SuiteId::ALL {
        let mut frames = Vec::new();
        for task in files.load_suite(suite)? {
            bar.set_message(format!("{suite} {}", task.index));
            let f = render_initial(&task, seed, size, renderer).map_err(|source| SheetError::Frame {
                suite,
                index: task.index,
                seed,
                source,
            })?;
            frames.push(f.agentview);
            bar.inc(1);
        }
        rows.push((suite.to_string(), frames));
    }
    bar.finish_and_clear();
    let sheet = compose_sheet(&rows, size, font)?;
    Ok(write_png(&sheet, out)?)
}

/// A grid of square frames: one row per `(label, frames)`, columns headed "task 0", "task 1",
/// ...; text in the TrueType font at `font` (see [`super::plots::use_font`]).
pub fn compose_sheet(rows: &[(String, Vec<Image>)], size: usize, font: &Path) -> Result<Image, SheetError> {
    super::plots::use_font(font)?;
    for (label, frames) in rows {
        if let Some(f) = frames.iter().find(|f| f.height != size || f.width != size) {
            return Err(SheetError::FrameSize { row: label.clone(), got_h: f.height, got_w: f.width, want: size });
        }
    }
    let columns = rows.iter().map(|(_, f)| f.len()).max().unwrap_or(0);
    let width = ROW_LABEL_WIDTH + columns * (size + GAP) + GAP;
    let height = HEADER_HEIGHT + rows.len() * (size + GAP) + GAP;
    let mut sheet = Image::new(height, width);
    draw_labels(&mut sheet, rows, columns, size)?;
    for (r, (_, frames)) in rows.iter().enumerate() {
        for (c, frame) in frames.iter().enumerate() {
            blit(&mut sheet, frame, ROW_LABEL_WIDTH + c * (size + GAP), HEADER_HEIGHT + r * (size + GAP));
        }
    }
    Ok(sheet)
}

fn draw_labels(
    sheet: &mut Image,
    rows: &[(String, Vec<Image>)],
    columns: usize,
    size: usize,
) -> Result<(), SheetError> {
    let draw_err = |e: String| SheetError::Draw(e);
    let (w, h) = (sheet.width as u32, sheet.height as u32);
    let root = BitMapBackend::with_buffer(&mut sheet.rgb, (w, h)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| draw_err(e.to_string()))?;
    let style = TextStyle::from(("sans-serif", FONT_PX).into_font()).color(&BLACK);
    for c in 0..columns {
        let x = (ROW_LABEL_WIDTH + c * (size + GAP) + size / 2 - 20) as i32;
        root.draw_text(&format!("task {c}"), &style, (x, 4)).map_err(|e| draw_err(e.to_string()))?;
    }
    for (r, (label, _)) in rows.iter().enumerate() {
        let y = (HEADER_HEIGHT + r * (size + GAP) + size / 2 - FONT_PX as usize / 2) as i32;
        root.draw_text(label, &style, (6, y)).map_err(|e| draw_err(e.to_string()))?;
    }
    root.present().map_err(|e| draw_err(e.to_string()))
}

fn blit(dst: &mut Image, src: &Image, x0: usize, y0: usize) {
    for y in 0..src.height {
        let from = &src.rgb[y * src.width * 3..(y + 1) * src.width * 3];
        let start = ((y0 + y) * dst.width + x0) * 3;
        dst.rgb[start..start + from.len()].copy_from_slice(from);
    }
}
