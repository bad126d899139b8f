//! Paired comparison of two sets of evaluation episodes: the same initial-state seeds under two
//! checkpoints, algorithms or action rules. Each side's success rate with its 95 % Wilson
//! interval, and the exact McNemar test on the seeds both sides have ([`crate::metrics::mcnemar_exact`]):
//! an episode outcome depends on its layout, so the paired test is the one that can tell two
//! policies apart on 50 episodes where unpaired intervals overlap.
//!
//! The inputs are JSON-lines files of episode records (`seed`, `success`, any other fields): a
//! run's `episodes.jsonl` (fields `stage`, `task`, `kind`, `epoch`), or `speci eval --episodes-out`.
//! A selection (`kind=curve,epoch=100`) keeps the records whose fields have those values.

use super::eval::wilson_interval;
use super::LifelongError;
use crate::metrics::mcnemar_exact;
use std::collections::BTreeMap;
use std::path::Path;

/// `field=value` pairs a record must match (values compared as their JSON text, strings unquoted).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Selection(pub Vec<(String, String)>);

impl std::str::FromStr for Selection {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let pairs = s
            .split(',')
            .filter(|p| !p.trim().is_empty())
            .map(|p| match p.split_once('=') {
                Some((k, v)) if !k.trim().is_empty() => Ok((k.trim().to_owned(), v.trim().to_owned())),
                _ => Err(format!("`{p}`: expected field=value (e.g. kind=curve,epoch=100)")),
            })
            .collect::<Result<_, _>>()?;
        Ok(Selection(pairs))
    }
}

/// One side: success by seed.
#[derive(Debug, Clone, PartialEq)]
pub struct Side {
    pub outcomes: BTreeMap<u64, bool>,
}

/// The paired comparison of two sides on their common seeds.
#[derive(Debug, Clone, PartialEq)]
pub struct Comparison {
    /// Seeds both sides have.
    pub paired: usize,
    pub a_successes: usize,
    pub b_successes: usize,
    /// Episodes only A / only B succeeded in (the discordant pairs).
    pub a_only: usize,
    pub b_only: usize,
    /// Exact two-sided McNemar p-value.
    pub p_value: f64,
}

impl Comparison {
    /// (rate, low, high) of each side on the paired seeds.
    pub fn intervals(&self) -> [(f64, f64, f64); 2] {
        [wilson_interval(self.a_successes, self.paired), wilson_interval(self.b_successes, self.paired)]
    }
}

/// The records of `path` that match `select`, one per seed.
pub fn read_side(path: &Path, select: &Selection) -> Result<Side, LifelongError> {
    let text = std::fs::read_to_string(path).map_err(|e| LifelongError::io(path, e))?;
    let bad = |line: usize, m: String| LifelongError::Config(format!("{}: line {line}: {m}", path.display()));
    let mut outcomes = BTreeMap::new();
    for (i, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let record: serde_json::Value =
            serde_json::from_str(line).map_err(|e| bad(i + 1, format!("not a JSON object: {e}")))?;
        let matches = select.0.iter().all(|(k, v)| match &record[k.as_str()] {
            serde_json::Value::String(s) => s == v,
            serde_json::Value::Null => false,
            other => v.as_str() == other.to_string().as_str(),
        });
        if !matches {
            continue;
        }
        let seed =
            record["seed"].as_u64().ok_or_else(|| bad(i + 1, "field `seed`: expected an unsigned integer".into()))?;
        let success =
            record["success"].as_bool().ok_or_else(|| bad(i + 1, "field `success`: expected true or false".into()))?;
        if outcomes.insert(seed, success).is_some() {
            return Err(bad(
                i + 1,
                format!("seed {seed} appears twice in the selection; narrow it (e.g. kind=curve,epoch=100)"),
            ));
        }
    }
    if outcomes.is_empty() {
        return Err(LifelongError::Config(format!(
            "{}: no episode record matches the selection {select:?}",
            path.display()
        )));
    }
    Ok(Side { outcomes })
}

/// Compare `a` and `b` on the seeds both have.
pub fn compare(a: &Side, b: &Side) -> Result<Comparison, LifelongError> {
    let pairs: Vec<(bool, bool)> = a.outcomes.iter().filter_map(|(s, &x)| b.outcomes.get(s).map(|&y| (x, y))).collect();
    if pairs.is_empty() {
        return Err(LifelongError::Config("the two sides have no seed in common: nothing to pair".into()));
    }
    let count = |f: &dyn Fn(&(bool, bool)) -> bool| pairs.iter().filter(|p| f(p)).count();
    let (a_only, b_only) = (count(&|p| p.0 && !p.1), count(&|p| !p.0 && p.1));
    Ok(Comparison {
        paired: pairs.len(),
        a_successes: count(&|p| p.0),
        b_successes: count(&|p| p.1),
        a_only,
        b_only,
        p_value: mcnemar_exact(a_only, b_only),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn side(bits: &[(u64, bool)]) -> Side {
        Side { outcomes: bits.iter().copied().collect() }
    }

    #[test]
    fn pairs_on_common_seeds_only() {
        let a = side(&[(1, true), (2, true), (3, false), (9, true)]);
        let b = side(&[(1, false), (2, true), (3, true), (4, true)]);
        let c = compare(&a, &b).unwrap();
        assert_eq!((c.paired, c.a_successes, c.b_successes, c.a_only, c.b_only), (3, 2, 2, 1, 1));
        assert_eq!(c.p_value, 1.0);
    }

    #[test]
    fn selections_parse_and_reject_garbage() {
        let s: Selection = "kind=curve, epoch=100".parse().unwrap();
        assert_eq!(s.0, vec![("kind".into(), "curve".into()), ("epoch".into(), "100".into())]);
        assert!("kind".parse::<Selection>().is_err());
        assert!("=3".parse::<Selection>().is_err());
    }

    #[test]
    fn a_selection_that_leaves_a_seed_twice_is_refused() {
        let dir = std::env::temp_dir().join(format!("speci-compare-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("episodes.jsonl");
        std::fs::write(
            &f,
            "{\"kind\":\"curve\",\"epoch\":0,\"seed\":5,\"success\":false}\n{\"kind\":\"curve\",\"epoch\":20,\"seed\":5,\"success\":true}\n",
        )
        .unwrap();
        let e = read_side(&f, &Selection::default()).unwrap_err().to_string();
        assert!(e.contains("seed 5 appears twice") && e.contains("episodes.jsonl"), "{e}");
        let one = read_side(&f, &"epoch=20".parse().unwrap()).unwrap();
        assert_eq!(one.outcomes.get(&5), Some(&true));
        assert!(read_side(&f, &"epoch=40".parse().unwrap()).unwrap_err().to_string().contains("no episode record"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
