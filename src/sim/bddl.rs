//! Parser for LIBERO's BDDL problem files (`libero/libero/bddl_files/<suite>/<task>.bddl`).
//!
//! BDDL is an s-expression PDDL dialect. LIBERO reads it with `bddl.parsing.scan_tokens` (comments
//! run from `;` to the end of the line; tokens are `(`, `)` and runs of other non-space
//! characters; everything is lower-cased) and then `libero/libero/envs/bddl_utils.py::
//! robosuite_parse_problem`, which this module follows section by section:
//!
//! ```text
//! (define (problem LIBERO_Tabletop_Manipulation)
//!   (:domain robosuite)
//!   (:language Put the bowl on the plate)
//!   (:regions (plate_region (:target main_table) (:ranges ((x0 y0 x1 y1))) (:yaw_rotation ((a b)))) ...)
//!   (:fixtures main_table - table ...)
//!   (:objects akita_black_bowl_1 akita_black_bowl_2 - akita_black_bowl ...)
//!   (:obj_of_interest akita_black_bowl_1 ...)
//!   (:init (On plate_1 main_table_plate_region) (Open wooden_cabinet_1_top_region) ...)
//!   (:goal (And (On akita_black_bowl_1 plate_1) ...)))
//! ```
//!
//! Differences from LIBERO, all on the strict side: a region's full name is
//! `<target>_<name>` as in LIBERO, but duplicates, untyped names, unknown sections, unknown
//! predicates and wrong arities are errors here (LIBERO overwrites, files them under
//! `object`, prints, or fails later). Names and keywords are lower-cased like LIBERO; the
//! `:language` text keeps its case (LIBERO lower-cases it; the model never embeds it, see
//! reference_spec.md section 7 item 29).
//!
//! Every error names the file, line and column and the construct being read. The parser never
//! panics: nesting is capped (deep inputs would otherwise overflow the stack when the tree is
//! built or dropped) and every access is checked; `tests/sim_bddl_props.rs` fuzzes it.

use std::fmt;
use std::path::Path;

/// Deepest parenthesis nesting accepted. LIBERO's files nest at most 6 levels.
pub const MAX_NESTING: usize = 32;

/// A position in a BDDL file (1-based line and column, columns counted in characters).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Default)]
pub struct Pos {
    pub line: usize,
    pub column: usize,
}

impl fmt::Display for Pos {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}", self.line, self.column)
    }
}

/// Errors from reading or parsing a BDDL file.
#[derive(Debug, thiserror::Error)]
pub enum BddlError {
    #[error("{file}: cannot read: {source}")]
    Io { file: String, source: std::io::Error },
    #[error("{file}:{pos}: in {construct}: {message}")]
    Syntax { file: String, pos: Pos, construct: String, message: String },
}

/// The goal and initial-state predicates LIBERO evaluates
/// (`libero/libero/envs/predicates/__init__.py::VALIDATE_PREDICATE_FN_DICT`), with their arity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
pub enum PredicateKind {
    On,
    In,
    Open,
    Close,
    TurnOn,
    TurnOff,
}

impl PredicateKind {
    pub const ALL: [PredicateKind; 6] = [Self::On, Self::In, Self::Open, Self::Close, Self::TurnOn, Self::TurnOff];

    /// The spelling used in LIBERO's files (they are matched case-insensitively).
    pub fn bddl_name(self) -> &'static str {
        match self {
            Self::On => "On",
            Self::In => "In",
            Self::Open => "Open",
            Self::Close => "Close",
            Self::TurnOn => "Turnon",
            Self::TurnOff => "Turnoff",
        }
    }

    pub fn arity(self) -> usize {
        match self {
            Self::On | Self::In => 2,
            Self::Open | Self::Close | Self::TurnOn | Self::TurnOff => 1,
        }
    }

    fn from_keyword(word: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|p| p.bddl_name().eq_ignore_ascii_case(word))
    }
}

/// One ground predicate, e.g. `(On akita_black_bowl_1 plate_1)`: `args[0]` is the thing placed
/// or actuated, `args[1]` (binary predicates) the support or container.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Atom {
    pub kind: PredicateKind,
    pub args: Vec<String>,
    #[serde(skip)]
    pub pos: Pos,
}

impl fmt::Display for Atom {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "({}", self.kind.bddl_name())?;
        for a in &self.args {
            write!(f, " {a}")?;
        }
        write!(f, ")")
    }
}

/// An axis-aligned rectangle `(x_min y_min x_max y_max)` in the target's frame (metres).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Rect {
    pub x_min: f64,
    pub y_min: f64,
    pub x_max: f64,
    pub y_max: f64,
}

impl Rect {
    pub fn center(&self) -> [f64; 2] {
        [(self.x_min + self.x_max) / 2.0, (self.y_min + self.y_max) / 2.0]
    }
    /// Half extents along x and y (LIBERO's `zone_size`).
    pub fn half_size(&self) -> [f64; 2] {
        [(self.x_max - self.x_min) / 2.0, (self.y_max - self.y_min) / 2.0]
    }
}

/// A `(:regions ...)` entry. Regions on the workspace (table or floor) carry `ranges`; regions on
/// objects and fixtures (`top_region` of a cabinet, `contain_region` of a basket) only name their
/// target: their geometry is a site of the target's model.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Region {
    /// The name as written, e.g. `plate_region`.
    pub name: String,
    /// The object, fixture or workspace the region belongs to, e.g. `main_table`.
    pub target: String,
    pub ranges: Vec<Rect>,
    /// Yaw range `(min max)` in radians for whatever is placed here; LIBERO's default is (0, 0).
    pub yaw_rotation: Option<[f64; 2]>,
    pub rgba: Option<[f64; 4]>,
    #[serde(skip)]
    pub pos: Pos,
}

impl Region {
    /// The name init and goal predicates use: `<target>_<name>` (LIBERO's `get_regions`).
    pub fn full_name(&self) -> String {
        format!("{}_{}", self.target, self.name)
    }
}

/// A typed name from `(:objects ...)` or `(:fixtures ...)`: `plate_1 - plate`.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct Declared {
    pub name: String,
    pub category: String,
    #[serde(skip)]
    pub pos: Pos,
}

/// A parsed BDDL problem, sections in file order.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Problem {
    /// As written, e.g. `LIBERO_Tabletop_Manipulation` (LIBERO matches it case-insensitively).
    pub problem_name: String,
    pub domain: String,
    pub language: String,
    pub regions: Vec<Region>,
    pub fixtures: Vec<Declared>,
    pub objects: Vec<Declared>,
    pub obj_of_interest: Vec<String>,
    pub init: Vec<Atom>,
    pub goal: Vec<Atom>,
}

impl Problem {
    /// Reads and parses a file; errors name the path.
    pub fn from_file(path: &Path) -> Result<Self, BddlError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| BddlError::Io { file: file.clone(), source })?;
        Self::parse(&text, &file)
    }

    /// Parses BDDL text; `file` is only used in error messages.
    pub fn parse(text: &str, file: &str) -> Result<Self, BddlError> {
        let tree = read_tree(text, file)?;
        ProblemReader { file }.problem(&tree)
    }

    pub fn region(&self, full_name: &str) -> Option<&Region> {
        self.regions.iter().find(|r| r.full_name() == full_name)
    }
}

// ---------------------------------------------------------------------------------------------
// Tokens and s-expressions

#[derive(Debug, Clone, PartialEq)]
enum Token {
    Open,
    Close,
    Word(String),
}

/// Splits `text` like `bddl.parsing.scan_tokens`: `;` comments, parentheses, words.
fn tokenize(text: &str) -> Vec<(Token, Pos)> {
    let mut tokens = Vec::new();
    let mut word = String::new();
    let mut word_pos = Pos::default();
    for (line_idx, line) in text.split('\n').enumerate() {
        let mut in_comment = false;
        for (col_idx, ch) in line.chars().enumerate() {
            let pos = Pos { line: line_idx + 1, column: col_idx + 1 };
            if in_comment {
                continue;
            }
            if ch == ';' || ch == '(' || ch == ')' || ch.is_whitespace() {
                if !word.is_empty() {
                    tokens.push((Token::Word(std::mem::take(&mut word)), word_pos));
                }
                match ch {
                    ';' => in_comment = true,
                    '(' => tokens.push((Token::Open, pos)),
                    ')' => tokens.push((Token::Close, pos)),
                    _ => {}
                }
                continue;
            }
            if word.is_empty() {
                word_pos = pos;
            }
            word.push(ch);
        }
        if !word.is_empty() {
            tokens.push((Token::Word(std::mem::take(&mut word)), word_pos));
        }
    }
    tokens
}

/// One node of the s-expression tree.
#[derive(Debug, Clone, PartialEq)]
enum Sexp {
    Word(String, Pos),
    List(Vec<Sexp>, Pos),
}

impl Sexp {
    fn pos(&self) -> Pos {
        match self {
            Sexp::Word(_, p) | Sexp::List(_, p) => *p,
        }
    }
}

/// Builds the tree iteratively (no recursion, so arbitrary inputs cannot overflow the stack).
fn read_tree(text: &str, file: &str) -> Result<Sexp, BddlError> {
    let err =
        |pos, message: String| BddlError::Syntax { file: file.to_owned(), pos, construct: "file".into(), message };
    let mut stack: Vec<(Vec<Sexp>, Pos)> = Vec::new();
    let mut top: Vec<Sexp> = Vec::new();
    let mut last = Pos { line: 1, column: 1 };
    for (token, pos) in tokenize(text) {
        last = pos;
        match token {
            Token::Open => {
                if stack.len() >= MAX_NESTING {
                    return Err(err(pos, format!("parentheses nest deeper than {MAX_NESTING} levels")));
                }
                stack.push((std::mem::take(&mut top), pos));
            }
            Token::Close => {
                let Some((mut parent, open_pos)) = stack.pop() else {
                    return Err(err(pos, "`)` without a matching `(`".into()));
                };
                parent.push(Sexp::List(std::mem::take(&mut top), open_pos));
                top = parent;
            }
            Token::Word(w) => {
                if stack.is_empty() {
                    return Err(err(pos, format!("`{w}` outside the top-level `(define ...)`")));
                }
                top.push(Sexp::Word(w, pos));
            }
        }
    }
    if let Some((_, open_pos)) = stack.last() {
        return Err(err(*open_pos, format!("`(` is never closed (input ends at {last})")));
    }
    match top.len() {
        1 => Ok(top.pop().expect("length checked")),
        0 => Err(err(last, "empty file: expected `(define (problem NAME) ...)`".into())),
        _ => Err(err(top[1].pos(), "more than one top-level expression: expected only `(define ...)`".into())),
    }
}

// ---------------------------------------------------------------------------------------------
// Sections

struct ProblemReader<'a> {
    file: &'a str,
}

/// The sections `robosuite_parse_problem` reads (`:requirements` and `:scene_properties` are
/// accepted and ignored, as there).
const SECTIONS: &str = ":domain, :language, :regions, :fixtures, :objects, :obj_of_interest, :init, :goal";

impl ProblemReader<'_> {
    fn err<T>(&self, pos: Pos, construct: &str, message: impl Into<String>) -> Result<T, BddlError> {
        Err(BddlError::Syntax {
            file: self.file.to_owned(),
            pos,
            construct: construct.to_owned(),
            message: message.into(),
        })
    }

    fn word<'s>(&self, node: &'s Sexp, construct: &str, expected: &str) -> Result<&'s str, BddlError> {
        match node {
            Sexp::Word(w, _) => Ok(w),
            Sexp::List(_, p) => self.err(*p, construct, format!("expected {expected}, found a list")),
        }
    }

    fn list<'s>(&self, node: &'s Sexp, construct: &str, expected: &str) -> Result<&'s [Sexp], BddlError> {
        match node {
            Sexp::List(items, _) => Ok(items),
            Sexp::Word(w, p) => self.err(*p, construct, format!("expected {expected}, found `{w}`")),
        }
    }

    /// A lower-cased identifier (LIBERO lower-cases the whole file).
    fn name(&self, node: &Sexp, construct: &str, expected: &str) -> Result<String, BddlError> {
        self.word(node, construct, expected).map(str::to_ascii_lowercase)
    }

    fn number(&self, node: &Sexp, construct: &str) -> Result<f64, BddlError> {
        let w = self.word(node, construct, "a number")?;
        match w.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => self.err(node.pos(), construct, format!("expected a finite number, found `{w}`")),
        }
    }

    fn numbers<const N: usize>(&self, node: &Sexp, construct: &str) -> Result<[f64; N], BddlError> {
        let items = self.list(node, construct, &format!("a list of {N} numbers"))?;
        if items.len() != N {
            return self.err(node.pos(), construct, format!("expected {N} numbers, found {}", items.len()));
        }
        let mut out = [0.0; N];
        for (slot, item) in out.iter_mut().zip(items) {
            *slot = self.number(item, construct)?;
        }
        Ok(out)
    }

    fn problem(&self, tree: &Sexp) -> Result<Problem, BddlError> {
        let top = self.list(tree, "define", "`(define ...)`")?;
        let Some(head) = top.first() else {
            return self.err(tree.pos(), "define", "empty list: expected `(define (problem NAME) ...)`");
        };
        if !self.word(head, "define", "`define`")?.eq_ignore_ascii_case("define") {
            return self.err(
                head.pos(),
                "define",
                format!("expected `define`, found `{}`", self.word(head, "define", "")?),
            );
        }
        let mut problem = Problem {
            problem_name: String::new(),
            domain: String::new(),
            language: String::new(),
            regions: Vec::new(),
            fixtures: Vec::new(),
            objects: Vec::new(),
            obj_of_interest: Vec::new(),
            init: Vec::new(),
            goal: Vec::new(),
        };
        let mut seen: Vec<String> = Vec::new();
        for section in &top[1..] {
            let items = self.list(section, "define", "a section such as `(:objects ...)`")?;
            let Some(key) = items.first() else {
                return self.err(
                    section.pos(),
                    "define",
                    format!("empty section: expected one of (problem NAME), {SECTIONS}"),
                );
            };
            let key = self.name(key, "define", "a section keyword")?;
            if seen.contains(&key) {
                return self.err(section.pos(), &key, "section appears twice");
            }
            seen.push(key.clone());
            let body = &items[1..];
            match key.as_str() {
                "problem" => {
                    problem.problem_name = self.single_word(section.pos(), body, "problem", "the problem name")?
                }
                ":domain" => {
                    problem.domain =
                        self.single_word(section.pos(), body, ":domain", "the domain name")?.to_ascii_lowercase()
                }
                ":language" => problem.language = self.language(section.pos(), body)?,
                ":regions" => problem.regions = self.regions(body)?,
                ":fixtures" => problem.fixtures = self.typed_names(body, ":fixtures")?,
                ":objects" => problem.objects = self.typed_names(body, ":objects")?,
                ":obj_of_interest" => {
                    problem.obj_of_interest =
                        body.iter().map(|n| self.name(n, ":obj_of_interest", "a name")).collect::<Result<_, _>>()?
                }
                ":init" => problem.init = body.iter().map(|a| self.atom(a, ":init")).collect::<Result<_, _>>()?,
                ":goal" => problem.goal = self.goal(section.pos(), body)?,
                ":requirements" | ":scene_properties" => {}
                other => {
                    return self.err(
                        section.pos(),
                        "define",
                        format!("unknown section `{other}`: expected (problem NAME), {SECTIONS}"),
                    )
                }
            }
        }
        self.require_sections(&seen, tree.pos())?;
        Ok(problem)
    }

    fn require_sections(&self, seen: &[String], pos: Pos) -> Result<(), BddlError> {
        for required in ["problem", ":language", ":objects", ":init", ":goal"] {
            if !seen.iter().any(|s| s == required) {
                return self.err(pos, "define", format!("missing section `({required} ...)`"));
            }
        }
        Ok(())
    }

    fn single_word(&self, pos: Pos, body: &[Sexp], construct: &str, expected: &str) -> Result<String, BddlError> {
        match body {
            [one] => Ok(self.word(one, construct, expected)?.to_owned()),
            _ => {
                self.err(pos, construct, format!("expected exactly one word ({expected}), found {} items", body.len()))
            }
        }
    }

    /// `(:language Put the bowl on the plate)`: the words joined by single spaces, as LIBERO does.
    fn language(&self, pos: Pos, body: &[Sexp]) -> Result<String, BddlError> {
        let words = body
            .iter()
            .map(|w| self.word(w, ":language", "words of the instruction"))
            .collect::<Result<Vec<_>, _>>()?;
        if words.is_empty() {
            return self.err(pos, ":language", "empty instruction");
        }
        Ok(words.join(" "))
    }

    /// `a b - category c - other`: names before `-` get the category after it.
    fn typed_names(&self, body: &[Sexp], construct: &str) -> Result<Vec<Declared>, BddlError> {
        let mut out = Vec::new();
        let mut pending: Vec<(String, Pos)> = Vec::new();
        let mut i = 0;
        while i < body.len() {
            let w = self.name(&body[i], construct, "`NAME ... - CATEGORY`")?;
            if w != "-" {
                pending.push((w, body[i].pos()));
                i += 1;
                continue;
            }
            let Some(cat_node) = body.get(i + 1) else {
                return self.err(body[i].pos(), construct, "`-` at the end: expected a category after it");
            };
            let category = self.name(cat_node, construct, "a category after `-`")?;
            if pending.is_empty() || category == "-" {
                return self.err(body[i].pos(), construct, "expected `NAME ... - CATEGORY`");
            }
            for (name, pos) in pending.drain(..) {
                if out.iter().any(|d: &Declared| d.name == name) {
                    return self.err(pos, construct, format!("`{name}` declared twice"));
                }
                out.push(Declared { name, category: category.clone(), pos });
            }
            i += 2;
        }
        if let Some((name, pos)) = pending.first() {
            return self.err(*pos, construct, format!("`{name}` has no category: expected `{name} - CATEGORY`"));
        }
        Ok(out)
    }

    fn regions(&self, body: &[Sexp]) -> Result<Vec<Region>, BddlError> {
        let mut out: Vec<Region> = Vec::new();
        for node in body {
            let region = self.region(node)?;
            if out.iter().any(|r| r.full_name() == region.full_name()) {
                return self.err(region.pos, ":regions", format!("region `{}` defined twice", region.full_name()));
            }
            out.push(region);
        }
        Ok(out)
    }

    /// `(NAME (:target T) (:ranges ((x0 y0 x1 y1) ...)) (:yaw_rotation ((a b))) (:rgba (r g b a)))`.
    fn region(&self, node: &Sexp) -> Result<Region, BddlError> {
        let items = self.list(node, ":regions", "`(REGION_NAME (:target ...) ...)`")?;
        let Some(name_node) = items.first() else {
            return self.err(node.pos(), ":regions", "empty region: expected `(REGION_NAME (:target ...) ...)`");
        };
        let name = self.name(name_node, ":regions", "a region name")?;
        let construct = format!("region `{name}`");
        let mut region =
            Region { name, target: String::new(), ranges: Vec::new(), yaw_rotation: None, rgba: None, pos: node.pos() };
        for attr in &items[1..] {
            self.region_attribute(attr, &construct, &mut region)?;
        }
        if region.target.is_empty() {
            return self.err(node.pos(), &construct, "missing `(:target NAME)`");
        }
        Ok(region)
    }

    fn region_attribute(&self, attr: &Sexp, construct: &str, region: &mut Region) -> Result<(), BddlError> {
        let parts = self.list(attr, construct, "an attribute such as `(:target NAME)`")?;
        let (Some(key), [value]) = (parts.first(), parts.get(1..).unwrap_or(&[])) else {
            return self.err(attr.pos(), construct, "expected `(:ATTRIBUTE VALUE)` with exactly one value");
        };
        let key = self.name(key, construct, "an attribute keyword")?;
        let construct = format!("{construct} {key}");
        match key.as_str() {
            ":target" => region.target = self.name(value, &construct, "the target's name")?,
            ":ranges" => region.ranges = self.ranges(value, &construct)?,
            ":yaw_rotation" => region.yaw_rotation = Some(self.yaw(value, &construct)?),
            ":rgba" => region.rgba = Some(self.numbers::<4>(value, &construct)?),
            other => {
                return self.err(
                    attr.pos(),
                    &construct,
                    format!("unknown attribute `{other}`: expected :target, :ranges, :yaw_rotation or :rgba"),
                )
            }
        }
        Ok(())
    }

    fn ranges(&self, value: &Sexp, construct: &str) -> Result<Vec<Rect>, BddlError> {
        let rects = self.list(value, construct, "a list of `(x_min y_min x_max y_max)`")?;
        if rects.is_empty() {
            return self.err(value.pos(), construct, "no rectangle: expected `((x_min y_min x_max y_max))`");
        }
        rects
            .iter()
            .map(|r| {
                let [x_min, y_min, x_max, y_max] = self.numbers::<4>(r, construct)?;
                if x_min > x_max || y_min > y_max {
                    return self.err(r.pos(), construct, format!("empty rectangle: expected x_min <= x_max and y_min <= y_max, found ({x_min} {y_min} {x_max} {y_max})"));
                }
                Ok(Rect { x_min, y_min, x_max, y_max })
            })
            .collect()
    }

    /// `((min max))`: exactly one pair (LIBERO keeps the last of several; none of its files has two).
    fn yaw(&self, value: &Sexp, construct: &str) -> Result<[f64; 2], BddlError> {
        match self.list(value, construct, "`((min max))`")? {
            [pair] => self.numbers::<2>(pair, construct),
            other => self.err(value.pos(), construct, format!("expected one `(min max)` pair, found {}", other.len())),
        }
    }

    /// `(And atom ...)` or a single atom (`bddl.parsing.package_predicates`).
    fn goal(&self, pos: Pos, body: &[Sexp]) -> Result<Vec<Atom>, BddlError> {
        let [expr] = body else {
            return self.err(pos, ":goal", format!("expected one expression `(And ...)`, found {}", body.len()));
        };
        let items = self.list(expr, ":goal", "`(And ...)` or a predicate")?;
        let head = match items.first() {
            Some(h) => self.name(h, ":goal", "`And` or a predicate name")?,
            None => return self.err(expr.pos(), ":goal", "empty expression: expected `(And ...)`"),
        };
        let atoms = if head == "and" {
            items[1..].iter().map(|a| self.atom(a, ":goal")).collect::<Result<Vec<_>, _>>()?
        } else {
            vec![self.atom(expr, ":goal")?]
        };
        if atoms.is_empty() {
            return self.err(expr.pos(), ":goal", "`(And)` with no predicates");
        }
        Ok(atoms)
    }

    fn atom(&self, node: &Sexp, construct: &str) -> Result<Atom, BddlError> {
        let items = self.list(node, construct, "a predicate such as `(On A B)`")?;
        let Some(head) = items.first() else {
            return self.err(node.pos(), construct, "empty predicate");
        };
        let word = self.word(head, construct, "a predicate name")?;
        let Some(kind) = PredicateKind::from_keyword(word) else {
            let known: Vec<_> = PredicateKind::ALL.iter().map(|p| p.bddl_name()).collect();
            return self.err(
                head.pos(),
                construct,
                format!("unknown predicate `{word}`: expected one of {}", known.join(", ")),
            );
        };
        let args = items[1..].iter().map(|a| self.name(a, construct, "a name")).collect::<Result<Vec<_>, _>>()?;
        if args.len() != kind.arity() {
            return self.err(
                node.pos(),
                construct,
                format!("`{}` takes {} argument(s), found {}", kind.bddl_name(), kind.arity(), args.len()),
            );
        }
        Ok(Atom { kind, args, pos: node.pos() })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SMALL: &str = "\
; a comment line
(define (problem LIBERO_Tabletop_Manipulation)
  (:domain robosuite)
  (:language Put the bowl on the plate) ; trailing comment
  (:regions
    (plate_region (:target main_table) (:ranges ((0.04 -0.03 0.06 -0.01))))
    (cabinet_region (:target main_table) (:ranges ((0.02 -0.25 0.04 -0.23)))
        (:yaw_rotation ((3.141592653589793 3.141592653589793))))
    (top_region (:target wooden_cabinet_1)))
  (:fixtures main_table - table wooden_cabinet_1 - wooden_cabinet)
  (:objects akita_black_bowl_1 akita_black_bowl_2 - akita_black_bowl plate_1 - plate)
  (:obj_of_interest akita_black_bowl_1 plate_1)
  (:init (On plate_1 main_table_plate_region) (Open wooden_cabinet_1_top_region))
  (:goal (And (On akita_black_bowl_1 plate_1) (Turnon flat_stove_1))))
";

    fn parse_err(text: &str) -> (Pos, String, String) {
        match Problem::parse(text, "t.bddl") {
            Err(BddlError::Syntax { pos, construct, message, .. }) => (pos, construct, message),
            other => panic!("expected a syntax error, got {other:?}"),
        }
    }

    #[test]
    fn parses_every_section() {
        let p = Problem::parse(SMALL, "t.bddl").unwrap();
        assert_eq!(p.problem_name, "LIBERO_Tabletop_Manipulation");
        assert_eq!(p.domain, "robosuite");
        assert_eq!(p.language, "Put the bowl on the plate");
        assert_eq!(p.regions.len(), 3);
        assert_eq!(p.regions[0].full_name(), "main_table_plate_region");
        assert_eq!(p.regions[0].ranges, vec![Rect { x_min: 0.04, y_min: -0.03, x_max: 0.06, y_max: -0.01 }]);
        assert_eq!(p.regions[1].yaw_rotation, Some([std::f64::consts::PI; 2]));
        assert!(p.regions[2].ranges.is_empty());
        let cats: Vec<_> = p.objects.iter().map(|d| (d.name.as_str(), d.category.as_str())).collect();
        assert_eq!(
            cats,
            [
                ("akita_black_bowl_1", "akita_black_bowl"),
                ("akita_black_bowl_2", "akita_black_bowl"),
                ("plate_1", "plate")
            ]
        );
        assert_eq!(p.fixtures[1].category, "wooden_cabinet");
        assert_eq!(p.obj_of_interest, ["akita_black_bowl_1", "plate_1"]);
        assert_eq!(p.init[1].kind, PredicateKind::Open);
        assert_eq!(p.goal.len(), 2);
        assert_eq!(p.goal[1].kind, PredicateKind::TurnOn);
        assert_eq!(p.goal[0].to_string(), "(On akita_black_bowl_1 plate_1)");
        assert_eq!(p.goal[0].pos, Pos { line: 14, column: 15 });
    }

    #[test]
    fn goal_without_and_is_a_single_atom() {
        let text = SMALL.replace("(And (On akita_black_bowl_1 plate_1) (Turnon flat_stove_1))", "(close microwave_1)");
        let p = Problem::parse(&text, "t.bddl").unwrap();
        assert_eq!(p.goal.len(), 1);
        assert_eq!(p.goal[0].kind, PredicateKind::Close);
    }

    #[test]
    fn unbalanced_parentheses_name_the_position() {
        let (pos, _, msg) = parse_err("(define (problem x)\n  (:domain robosuite)");
        assert_eq!(pos, Pos { line: 1, column: 1 });
        assert!(msg.contains("never closed"), "{msg}");
        let (pos, _, msg) = parse_err("(define (problem x)))");
        assert_eq!(pos, Pos { line: 1, column: 21 });
        assert!(msg.contains("without a matching"), "{msg}");
    }

    #[test]
    fn errors_name_line_column_and_construct() {
        let text = SMALL.replace("(On akita_black_bowl_1 plate_1)", "(Onn akita_black_bowl_1 plate_1)");
        let (pos, construct, msg) = parse_err(&text);
        assert_eq!((pos, construct.as_str()), (Pos { line: 14, column: 16 }, ":goal"));
        assert!(msg.contains("unknown predicate `Onn`"), "{msg}");

        let text = SMALL.replace("0.04 -0.03 0.06 -0.01", "0.04 -0.03 0.06");
        let (pos, construct, msg) = parse_err(&text);
        assert_eq!(pos.line, 6);
        assert_eq!(construct, "region `plate_region` :ranges");
        assert!(msg.contains("expected 4 numbers, found 3"), "{msg}");

        let text = SMALL.replace("0.04 -0.03 0.06 -0.01", "0.04 -0.03 nan -0.01");
        assert!(parse_err(&text).2.contains("finite number"));
        let text = SMALL.replace("0.04 -0.03 0.06 -0.01", "0.06 -0.03 0.04 -0.01");
        assert!(parse_err(&text).2.contains("empty rectangle"));
    }

    #[test]
    fn rejects_arity_types_duplicates_and_missing_sections() {
        let text = SMALL.replace("(Turnon flat_stove_1)", "(Turnon flat_stove_1 extra)");
        assert!(parse_err(&text).2.contains("takes 1 argument(s), found 2"));
        let text = SMALL.replace("plate_1 - plate)", "plate_1)");
        assert!(parse_err(&text).2.contains("`plate_1` has no category"));
        let text = SMALL.replace("(top_region (:target wooden_cabinet_1))", "(plate_region (:target main_table))");
        assert!(parse_err(&text).2.contains("defined twice"));
        let text = SMALL.replace("(:obj_of_interest akita_black_bowl_1 plate_1)", "(:init)");
        assert!(parse_err(&text).2.contains("section appears twice"));
        let text = SMALL.replace("(:obj_of_interest akita_black_bowl_1 plate_1)", "(:colour red)");
        assert!(parse_err(&text).2.contains("unknown section `:colour`"));
        let text = SMALL.replace("(:language Put the bowl on the plate)", "");
        assert!(parse_err(&text).2.contains("missing section `(:language ...)`"));
        let text = SMALL.replace("(:target wooden_cabinet_1)", "");
        assert!(parse_err(&text).2.contains("missing `(:target NAME)`"));
    }

    #[test]
    fn nesting_is_capped() {
        let deep = format!("(define {}{})", "(".repeat(10_000), ")".repeat(10_000));
        assert!(parse_err(&deep).2.contains("nest deeper"));
    }

    #[test]
    fn tokenizer_tracks_lines_and_skips_comments() {
        let toks = tokenize("(a ; (b\n  cd)");
        let words: Vec<_> = toks.iter().map(|(t, p)| (t.clone(), p.line, p.column)).collect();
        assert_eq!(
            words,
            [
                (Token::Open, 1, 1),
                (Token::Word("a".into()), 1, 2),
                (Token::Word("cd".into()), 2, 3),
                (Token::Close, 2, 5)
            ]
        );
    }
}
