//! The skill-selection log behind Fig. 4 ("skill vector cross-task reuse ... top-10 most frequently
//! selected skills, color indicating their source skill subset", paper Sec. IV-B).
//!
//! Format: JSON lines, one object per (run, stage, evaluated task, skill), for example
//! `{"run_id":"r1","suite":"libero_goal","after_task":3,"eval_task":1,"skill":12,"subset":1,"count":37}`:
//! during evaluation rollouts of task `eval_task` (0-based) with the model obtained after learning
//! task `after_task`, skill vector `skill` (its index in the codebook) was among the top-C selected
//! `count` times; `subset` is the task whose codebook subset the skill was added with (paper Eq. 4-6:
//! M skills per task, so usually `skill / M`, recorded explicitly so that the plot does not assume M).
//! Unknown fields are rejected; blank lines are allowed.

use super::ReportError;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One line of the log.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SkillSelection {
    pub run_id: String,
    pub suite: String,
    pub after_task: u32,
    pub eval_task: u32,
    pub skill: u32,
    pub subset: u32,
    pub count: u64,
}

/// Parses a log; errors name the line.
pub fn parse_log(path: &Path, text: &str) -> Result<Vec<SkillSelection>, ReportError> {
    text.lines()
        .enumerate()
        .filter(|(_, line)| !line.trim().is_empty())
        .map(|(n, line)| {
            serde_json::from_str(line).map_err(|e| ReportError::Parse {
                path: path.to_owned(),
                line: n + 1,
                message: e.to_string(),
            })
        })
        .collect()
}

/// Reads a log file.
pub fn read_log(path: &Path) -> Result<Vec<SkillSelection>, ReportError> {
    let text = std::fs::read_to_string(path).map_err(|source| ReportError::Io { path: path.to_owned(), source })?;
    parse_log(path, &text)
}

/// The log lines of `records`, in order, each ending with a newline.
pub fn to_json_lines(records: &[SkillSelection]) -> String {
    records.iter().map(|r| serde_json::to_string(r).expect("plain struct serialises") + "\n").collect()
}

/// How often one skill vector was selected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SkillCount {
    pub skill: u32,
    pub subset: u32,
    pub count: u64,
}

/// The `top` most selected skills of one (run, after_task, eval_task), most frequent first, ties by
/// skill index; counts of a skill appearing on several lines are summed.
pub fn top_skills(
    records: &[SkillSelection],
    run_id: &str,
    after_task: u32,
    eval_task: u32,
    top: usize,
) -> Vec<SkillCount> {
    let mut totals: std::collections::BTreeMap<(u32, u32), u64> = std::collections::BTreeMap::new();
    for r in records.iter().filter(|r| r.run_id == run_id && r.after_task == after_task && r.eval_task == eval_task) {
        *totals.entry((r.skill, r.subset)).or_default() += r.count;
    }
    let mut ranked: Vec<SkillCount> =
        totals.into_iter().map(|((skill, subset), count)| SkillCount { skill, subset, count }).collect();
    ranked.sort_by(|a, b| b.count.cmp(&a.count).then(a.skill.cmp(&b.skill)));
    ranked.truncate(top);
    ranked
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_errors_name_the_line() {
        let rec = SkillSelection {
            run_id: "r".into(),
            suite: "libero_goal".into(),
            after_task: 3,
            eval_task: 1,
            skill: 12,
            subset: 1,
            count: 37,
        };
        let text = to_json_lines(&[rec.clone(), rec.clone()]);
        assert_eq!(parse_log(Path::new("x.jsonl"), &text).unwrap(), vec![rec.clone(), rec.clone()]);
        assert_eq!(
            top_skills(&[rec.clone(), rec], "r", 3, 1, 10),
            vec![SkillCount { skill: 12, subset: 1, count: 74 }]
        );
        let e = parse_log(Path::new("x.jsonl"), "\n{\"run_id\":1}\n").unwrap_err().to_string();
        assert!(e.starts_with("x.jsonl:2:"), "{e}");
    }
}
