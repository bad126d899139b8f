//! Driving a [`DatasetWriter`] from a step source: what `speci demo` calls once the scripted
//! experts exist. A source is any `FnMut() -> Option<(Observation, action)>` that yields the
//! observation an action was chosen from and that action, and `None` when the episode ends.

use super::lerobot::{DatasetWriter, EpisodeSummary};
use super::Result;
use crate::sim::interface::{Observation, ACTION_DIM};
use indicatif::{ProgressBar, ProgressStyle};

/// Records one episode of `task` from `source`. A failed frame (bad image size, non-finite value)
/// discards the whole episode and returns the error; an empty episode is discarded too.
pub fn record_episode<S>(
    writer: &mut DatasetWriter,
    task: &str,
    mut source: S,
    progress: &ProgressBar,
) -> Result<EpisodeSummary>
where
    S: FnMut() -> Option<(Observation, [f64; ACTION_DIM])>,
{
    writer.begin_episode(task)?;
    while let Some((obs, action)) = source() {
        if let Err(e) = writer.push_frame(&obs, &action) {
            writer.discard_episode()?;
            return Err(e);
        }
    }
    match writer.end_episode() {
        Ok(summary) => {
            progress.inc(1);
            progress.set_message(format!("{} frames", writer.total_frames()));
            Ok(summary)
        }
        Err(e) => {
            writer.discard_episode()?;
            Err(e)
        }
    }
}

/// The progress bar for recording `episodes` episodes (hidden when stderr is not a terminal).
pub fn episode_progress(episodes: u64) -> ProgressBar {
    let bar = ProgressBar::new(episodes);
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} episodes, {msg} ({elapsed}, eta {eta})")
            .expect("static template")
            .progress_chars("=> "),
    );
    bar.set_prefix("demo");
    bar
}
