//! The task registry: LIBERO's four 10-task suites, read from LIBERO's BDDL files.
//!
//! Suite membership and training order follow `libero/libero/benchmark/libero_suite_task_map.py`
//! (task order index 0 is the file's order; the other orders are `task_orders` in
//! `libero/libero/benchmark/__init__.py`). The model's instruction is derived from the file
//! name exactly like `grab_language_from_filename` there (reference_spec.md sections 7 item 29
//! and 8); the bddl `:language` text is kept alongside. The files themselves are fetched by
//! `scripts/setup.sh` into `third_party/libero/` (or wherever `SPECI_LIBERO_DIR` points).

use super::bddl::{Atom, BddlError, Declared, PredicateKind, Problem, Region};
use std::fmt;
use std::path::{Path, PathBuf};

/// Environment variable naming the folder that holds `bddl_files/` (default
/// `<repo>/third_party/libero`, filled by `make setup`).
pub const LIBERO_DIR_VAR: &str = "SPECI_LIBERO_DIR";

/// Errors from locating, reading or validating task files.
#[derive(Debug, thiserror::Error)]
pub enum TaskError {
    #[error(
        "LIBERO's task files are missing: {path} does not exist (set {LIBERO_DIR_VAR} to a folder \
         holding bddl_files/, or run `make setup`, which fetches them into third_party/libero)"
    )]
    FilesMissing { path: PathBuf },
    #[error(transparent)]
    Bddl(#[from] BddlError),
    #[error("unknown suite `{name}`: expected one of libero_object, libero_goal, libero_spatial, libero_10")]
    UnknownSuite { name: String },
    #[error("suite {suite} has tasks 0-9, not {index}")]
    TaskIndex { suite: SuiteId, index: usize },
    #[error("{file}: problem `{name}`: expected one of {expected}")]
    UnknownProblem { file: String, name: String, expected: String },
    #[error("{file}:{pos}: {atom}: {message}")]
    Reference { file: String, pos: super::bddl::Pos, atom: String, message: String },
}

/// The four suites the paper trains on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
pub enum SuiteId {
    LiberoObject,
    LiberoGoal,
    LiberoSpatial,
    Libero10,
}

impl SuiteId {
    pub const ALL: [SuiteId; 4] = [Self::LiberoObject, Self::LiberoGoal, Self::LiberoSpatial, Self::Libero10];

    /// The folder name under `bddl_files/` and LIBERO's benchmark name (lower-cased).
    pub fn name(self) -> &'static str {
        match self {
            Self::LiberoObject => "libero_object",
            Self::LiberoGoal => "libero_goal",
            Self::LiberoSpatial => "libero_spatial",
            Self::Libero10 => "libero_10",
        }
    }

    /// Task file stems in training order (`libero_suite_task_map.py`).
    pub fn task_names(self) -> &'static [&'static str; 10] {
        match self {
            Self::LiberoObject => &LIBERO_OBJECT,
            Self::LiberoGoal => &LIBERO_GOAL,
            Self::LiberoSpatial => &LIBERO_SPATIAL,
            Self::Libero10 => &LIBERO_10,
        }
    }
}

impl fmt::Display for SuiteId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// `--suite` on the command line: the values are the suites' [`SuiteId::name`]s.
impl clap::ValueEnum for SuiteId {
    fn value_variants<'a>() -> &'a [Self] {
        &Self::ALL
    }

    fn to_possible_value(&self) -> Option<clap::builder::PossibleValue> {
        Some(clap::builder::PossibleValue::new(self.name()))
    }
}

impl std::str::FromStr for SuiteId {
    type Err = TaskError;
    /// Accepts `libero_object` as well as LIBERO's class spelling `LIBERO_OBJECT`.
    fn from_str(s: &str) -> Result<Self, TaskError> {
        Self::ALL
            .into_iter()
            .find(|id| id.name().eq_ignore_ascii_case(s))
            .ok_or_else(|| TaskError::UnknownSuite { name: s.to_owned() })
    }
}

const LIBERO_OBJECT: [&str; 10] = [
    "pick_up_the_alphabet_soup_and_place_it_in_the_basket",
    "pick_up_the_cream_cheese_and_place_it_in_the_basket",
    "pick_up_the_salad_dressing_and_place_it_in_the_basket",
    "pick_up_the_bbq_sauce_and_place_it_in_the_basket",
    "pick_up_the_ketchup_and_place_it_in_the_basket",
    "pick_up_the_tomato_sauce_and_place_it_in_the_basket",
    "pick_up_the_butter_and_place_it_in_the_basket",
    "pick_up_the_milk_and_place_it_in_the_basket",
    "pick_up_the_chocolate_pudding_and_place_it_in_the_basket",
    "pick_up_the_orange_juice_and_place_it_in_the_basket",
];

const LIBERO_GOAL: [&str; 10] = [
    "open_the_middle_drawer_of_the_cabinet",
    "put_the_bowl_on_the_stove",
    "put_the_wine_bottle_on_top_of_the_cabinet",
    "open_the_top_drawer_and_put_the_bowl_inside",
    "put_the_bowl_on_top_of_the_cabinet",
    "push_the_plate_to_the_front_of_the_stove",
    "put_the_cream_cheese_in_the_bowl",
    "turn_on_the_stove",
    "put_the_bowl_on_the_plate",
    "put_the_wine_bottle_on_the_rack",
];

const LIBERO_SPATIAL: [&str; 10] = [
    "pick_up_the_black_bowl_between_the_plate_and_the_ramekin_and_place_it_on_the_plate",
    "pick_up_the_black_bowl_next_to_the_ramekin_and_place_it_on_the_plate",
    "pick_up_the_black_bowl_from_table_center_and_place_it_on_the_plate",
    "pick_up_the_black_bowl_on_the_cookie_box_and_place_it_on_the_plate",
    "pick_up_the_black_bowl_in_the_top_drawer_of_the_wooden_cabinet_and_place_it_on_the_plate",
    "pick_up_the_black_bowl_on_the_ramekin_and_place_it_on_the_plate",
    "pick_up_the_black_bowl_next_to_the_cookie_box_and_place_it_on_the_plate",
    "pick_up_the_black_bowl_on_the_stove_and_place_it_on_the_plate",
    "pick_up_the_black_bowl_next_to_the_plate_and_place_it_on_the_plate",
    "pick_up_the_black_bowl_on_the_wooden_cabinet_and_place_it_on_the_plate",
];

const LIBERO_10: [&str; 10] = [
    "LIVING_ROOM_SCENE2_put_both_the_alphabet_soup_and_the_tomato_sauce_in_the_basket",
    "LIVING_ROOM_SCENE2_put_both_the_cream_cheese_box_and_the_butter_in_the_basket",
    "KITCHEN_SCENE3_turn_on_the_stove_and_put_the_moka_pot_on_it",
    "KITCHEN_SCENE4_put_the_black_bowl_in_the_bottom_drawer_of_the_cabinet_and_close_it",
    "LIVING_ROOM_SCENE5_put_the_white_mug_on_the_left_plate_and_put_the_yellow_and_white_mug_on_the_right_plate",
    "STUDY_SCENE1_pick_up_the_book_and_place_it_in_the_back_compartment_of_the_caddy",
    "LIVING_ROOM_SCENE6_put_the_white_mug_on_the_plate_and_put_the_chocolate_pudding_to_the_right_of_the_plate",
    "LIVING_ROOM_SCENE1_put_both_the_alphabet_soup_and_the_cream_cheese_box_in_the_basket",
    "KITCHEN_SCENE8_put_both_moka_pots_on_the_stove",
    "KITCHEN_SCENE6_put_the_yellow_and_white_mug_in_the_microwave_and_close_it",
];

/// LIBERO's task permutations for the 10-task suites (`benchmark/__init__.py::task_orders`);
/// `TASK_ORDERS[i][k]` is the file-order index of the k-th task trained under order `i`.
pub const TASK_ORDERS: [[usize; 10]; 21] = [
    [0, 1, 2, 3, 4, 5, 6, 7, 8, 9],
    [4, 6, 8, 7, 3, 1, 2, 0, 9, 5],
    [6, 3, 5, 0, 4, 2, 9, 1, 8, 7],
    [7, 4, 3, 0, 8, 1, 2, 5, 9, 6],
    [4, 5, 6, 3, 8, 0, 2, 7, 1, 9],
    [1, 2, 3, 0, 6, 9, 5, 7, 4, 8],
    [3, 7, 8, 1, 6, 2, 9, 4, 0, 5],
    [4, 2, 9, 7, 6, 8, 5, 1, 3, 0],
    [1, 8, 5, 4, 0, 9, 6, 7, 2, 3],
    [8, 3, 6, 4, 9, 5, 1, 2, 0, 7],
    [6, 9, 0, 5, 7, 1, 2, 8, 3, 4],
    [6, 8, 3, 1, 0, 2, 5, 9, 7, 4],
    [8, 0, 6, 9, 4, 1, 7, 3, 2, 5],
    [3, 8, 6, 4, 2, 5, 0, 7, 1, 9],
    [7, 1, 5, 6, 3, 2, 8, 9, 4, 0],
    [2, 0, 9, 5, 3, 6, 8, 7, 1, 4],
    [3, 5, 9, 6, 2, 4, 8, 7, 1, 0],
    [7, 6, 5, 9, 0, 3, 4, 2, 8, 1],
    [2, 5, 0, 9, 3, 1, 6, 4, 8, 7],
    [3, 5, 1, 2, 7, 8, 6, 0, 4, 9],
    [3, 4, 1, 9, 7, 6, 8, 2, 0, 5],
];

/// The instruction the model embeds, derived from a task's file name exactly like LIBERO's
/// `grab_language_from_filename`: LIBERO-100 names (upper-case scene prefix) drop
/// `<SCENE>N_` (two digits for SCENE10), underscores become spaces, and the text ends before
/// `.bddl` (LIBERO's only caller appends `.bddl`; we do too when it is missing). Python's
/// `str.find` returning -1 is mirrored as well. File names are ASCII, so byte and character
/// indices agree.
pub fn instruction_from_filename(file_name: &str) -> String {
    let with_ext = if file_name.contains(".bddl") { file_name.to_owned() } else { format!("{file_name}.bddl") };
    let body = if with_ext.starts_with(|c: char| c.is_uppercase()) {
        let skip = if with_ext.contains("SCENE10") { 8 } else { 7 };
        // Python's find gives -1 when "SCENE" is missing; slicing past the end gives "".
        let start = with_ext.find("SCENE").map_or(skip - 1, |i| i + skip);
        with_ext.get(start..).unwrap_or("")
    } else {
        with_ext.as_str()
    };
    let language = body.split('_').collect::<Vec<_>>().join(" ");
    match language.find(".bddl") {
        Some(end) => language[..end].to_owned(),
        // `language[:-1]` in Python: drop the last character.
        None => {
            let mut chars = language.chars();
            chars.next_back();
            chars.as_str().to_owned()
        }
    }
}

impl Task {
    /// The text the model embeds for this task under switch `instruction_text` (§7.29): the
    /// file-name instruction (the code's) or the BDDL `(:language ...)` string.
    pub fn model_text(&self, which: crate::config::InstructionText) -> &str {
        match which {
            crate::config::InstructionText::Filename => &self.instruction,
            crate::config::InstructionText::Bddl => &self.language,
        }
    }
}

/// LIBERO's problem classes (`libero/libero/envs/problems/`): the arena and the workspace
/// fixture whose named regions carry `:ranges`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
pub enum ProblemClass {
    /// `LIBERO_Floor_Manipulation`: objects on the floor (libero_object).
    Floor,
    /// `LIBERO_Tabletop_Manipulation`: the plain table scene (libero_goal, libero_spatial).
    Tabletop,
    /// `LIBERO_Kitchen_Tabletop_Manipulation`.
    KitchenTabletop,
    /// `LIBERO_Living_Room_Tabletop_Manipulation`.
    LivingRoomTabletop,
    /// `LIBERO_Study_Tabletop_Manipulation`.
    StudyTabletop,
}

impl ProblemClass {
    pub const ALL: [ProblemClass; 5] =
        [Self::Floor, Self::Tabletop, Self::KitchenTabletop, Self::LivingRoomTabletop, Self::StudyTabletop];

    pub fn problem_name(self) -> &'static str {
        match self {
            Self::Floor => "LIBERO_Floor_Manipulation",
            Self::Tabletop => "LIBERO_Tabletop_Manipulation",
            Self::KitchenTabletop => "LIBERO_Kitchen_Tabletop_Manipulation",
            Self::LivingRoomTabletop => "LIBERO_Living_Room_Tabletop_Manipulation",
            Self::StudyTabletop => "LIBERO_Study_Tabletop_Manipulation",
        }
    }

    /// The workspace fixture (`self.workspace_name` in each problem class).
    pub fn workspace(self) -> &'static str {
        match self {
            Self::Floor => "floor",
            Self::Tabletop => "main_table",
            Self::KitchenTabletop => "kitchen_table",
            Self::LivingRoomTabletop => "living_room_table",
            Self::StudyTabletop => "study_table",
        }
    }

    fn from_problem_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|c| c.problem_name().eq_ignore_ascii_case(name))
    }
}

/// What a name in an init or goal predicate refers to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum EntityKind {
    /// A movable object from `(:objects ...)`.
    Object,
    /// A fixture from `(:fixtures ...)` other than the workspace.
    Fixture,
    /// The table or floor the problem class works on.
    Workspace,
    /// A region, by its full name `<target>_<name>`.
    Region,
}

/// One task: what the BDDL file says, checked for consistency.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Task {
    pub suite: SuiteId,
    /// Position in training order 0.
    pub index: usize,
    /// The file stem, e.g. `put_the_bowl_on_the_plate`.
    pub name: String,
    /// The model's instruction (from the file name).
    pub instruction: String,
    /// The bddl `(:language ...)` text, as written.
    pub language: String,
    pub problem_class: ProblemClass,
    pub objects: Vec<Declared>,
    pub fixtures: Vec<Declared>,
    pub regions: Vec<Region>,
    pub obj_of_interest: Vec<String>,
    /// `(:init ...)`: placements (On/In) and articulation states (Open/Close/Turnon/Turnoff).
    pub init: Vec<Atom>,
    /// The conjunction `(:goal (And ...))`.
    pub goal: Vec<Atom>,
    pub bddl_path: PathBuf,
}

impl Task {
    /// Builds a task from a parsed problem, checking that every init and goal argument names
    /// something the file declares and that each predicate's arguments have fitting kinds.
    pub fn from_problem(
        suite: SuiteId,
        index: usize,
        name: &str,
        problem: Problem,
        bddl_path: PathBuf,
    ) -> Result<Self, TaskError> {
        let file = bddl_path.display().to_string();
        let problem_class =
            ProblemClass::from_problem_name(&problem.problem_name).ok_or_else(|| TaskError::UnknownProblem {
                file: file.clone(),
                name: problem.problem_name.clone(),
                expected: ProblemClass::ALL.map(|c| c.problem_name()).join(", "),
            })?;
        let task = Task {
            suite,
            index,
            name: name.to_owned(),
            instruction: instruction_from_filename(name),
            language: problem.language,
            problem_class,
            objects: problem.objects,
            fixtures: problem.fixtures,
            regions: problem.regions,
            obj_of_interest: problem.obj_of_interest,
            init: problem.init,
            goal: problem.goal,
            bddl_path,
        };
        for atom in task.init.iter().chain(&task.goal) {
            task.check_atom(atom, &file)?;
        }
        Ok(task)
    }

    /// What `name` refers to in this task, if anything.
    pub fn entity_kind(&self, name: &str) -> Option<EntityKind> {
        if self.objects.iter().any(|d| d.name == name) {
            Some(EntityKind::Object)
        } else if name == self.problem_class.workspace() && self.fixtures.iter().any(|d| d.name == name) {
            Some(EntityKind::Workspace)
        } else if self.fixtures.iter().any(|d| d.name == name) {
            Some(EntityKind::Fixture)
        } else if self.region(name).is_some() {
            Some(EntityKind::Region)
        } else {
            None
        }
    }

    pub fn region(&self, full_name: &str) -> Option<&Region> {
        self.regions.iter().find(|r| r.full_name() == full_name)
    }

    /// The category of an object or fixture, e.g. `akita_black_bowl` for `akita_black_bowl_1`.
    pub fn category(&self, name: &str) -> Option<&str> {
        self.objects.iter().chain(&self.fixtures).find(|d| d.name == name).map(|d| d.category.as_str())
    }

    /// The init predicates that place things (On/In), in file order.
    pub fn placements(&self) -> impl Iterator<Item = &Atom> {
        self.init.iter().filter(|a| matches!(a.kind, PredicateKind::On | PredicateKind::In))
    }

    /// The init predicates that set articulations (Open/Close/Turnon/Turnoff).
    pub fn initial_articulations(&self) -> impl Iterator<Item = &Atom> {
        self.init.iter().filter(|a| !matches!(a.kind, PredicateKind::On | PredicateKind::In))
    }

    fn check_atom(&self, atom: &Atom, file: &str) -> Result<(), TaskError> {
        let fail = |message: String| TaskError::Reference {
            file: file.to_owned(),
            pos: atom.pos,
            atom: atom.to_string(),
            message,
        };
        let mut kinds = Vec::with_capacity(atom.args.len());
        for arg in &atom.args {
            let kind = self
                .entity_kind(arg)
                .ok_or_else(|| fail(format!("`{arg}` is neither an object, a fixture nor a region of this file")))?;
            kinds.push(kind);
        }
        use EntityKind::*;
        match (atom.kind, kinds.as_slice()) {
            // LIBERO's In asks the container for `in_box`, which only region sites have.
            (PredicateKind::In, [Object | Fixture, Region]) => Ok(()),
            (PredicateKind::In, _) => Err(fail("expected (In OBJECT REGION)".into())),
            (PredicateKind::On, [Object | Fixture, Object | Fixture | Region]) => self.check_region_target(atom, file),
            (PredicateKind::On, _) => Err(fail("expected (On OBJECT REGION-OR-OBJECT)".into())),
            (_, [Object | Fixture | Region]) => self.check_region_target(atom, file),
            _ => Err(fail(format!("expected ({} OBJECT-FIXTURE-OR-REGION)", atom.kind.bddl_name()))),
        }
    }

    /// A region used by a predicate must belong to something this file declares.
    fn check_region_target(&self, atom: &Atom, file: &str) -> Result<(), TaskError> {
        for region in atom.args.iter().filter_map(|a| self.region(a)) {
            if self.category(&region.target).is_none() {
                return Err(TaskError::Reference {
                    file: file.to_owned(),
                    pos: atom.pos,
                    atom: atom.to_string(),
                    message: format!(
                        "region `{}` belongs to `{}`, which the file does not declare",
                        region.full_name(),
                        region.target
                    ),
                });
            }
        }
        Ok(())
    }
}

/// Where LIBERO's files live: `$SPECI_LIBERO_DIR`, else `<repo>/third_party/libero`.
#[derive(Debug, Clone)]
pub struct LiberoFiles {
    pub root: PathBuf,
}

impl LiberoFiles {
    /// Locates the files; fails with a message telling the user to run `make setup`.
    pub fn locate() -> Result<Self, TaskError> {
        let root = std::env::var_os(LIBERO_DIR_VAR)
            .map(PathBuf::from)
            .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("third_party").join("libero"));
        Self::at(root)
    }

    pub fn at(root: PathBuf) -> Result<Self, TaskError> {
        let bddl = root.join("bddl_files");
        if !bddl.is_dir() {
            return Err(TaskError::FilesMissing { path: bddl });
        }
        Ok(Self { root })
    }

    pub fn bddl_path(&self, suite: SuiteId, name: &str) -> PathBuf {
        self.root.join("bddl_files").join(suite.name()).join(format!("{name}.bddl"))
    }

    /// Task `index` (training order 0) of `suite`.
    pub fn load_task(&self, suite: SuiteId, index: usize) -> Result<Task, TaskError> {
        let name = suite.task_names().get(index).ok_or(TaskError::TaskIndex { suite, index })?;
        let path = self.bddl_path(suite, name);
        if !path.is_file() {
            return Err(TaskError::FilesMissing { path });
        }
        let problem = Problem::from_file(&path)?;
        Task::from_problem(suite, index, name, problem, path)
    }

    /// All ten tasks of a suite in training order 0.
    pub fn load_suite(&self, suite: SuiteId) -> Result<Vec<Task>, TaskError> {
        (0..suite.task_names().len()).map(|i| self.load_task(suite, i)).collect()
    }

    /// Task `index` of each of `suites`, or without an index every task of them, suite by suite.
    pub fn load_tasks(&self, suites: &[SuiteId], index: Option<usize>) -> Result<Vec<Task>, TaskError> {
        let mut tasks = Vec::new();
        for &suite in suites {
            match index {
                Some(i) => tasks.push(self.load_task(suite, i)?),
                None => tasks.extend(self.load_suite(suite)?),
            }
        }
        Ok(tasks)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn instruction_follows_grab_language_from_filename() {
        assert_eq!(instruction_from_filename("put_the_bowl_on_the_plate.bddl"), "put the bowl on the plate");
        assert_eq!(instruction_from_filename("put_the_bowl_on_the_plate"), "put the bowl on the plate");
        assert_eq!(instruction_from_filename("KITCHEN_SCENE3_turn_on_the_stove"), "turn on the stove");
        assert_eq!(
            instruction_from_filename("KITCHEN_SCENE10_close_the_top_drawer_of_the_cabinet.bddl"),
            "close the top drawer of the cabinet"
        );
        assert_eq!(instruction_from_filename("LIVING_ROOM_SCENE2_put_both"), "put both");
        // Upper-case names without SCENE: Python's find gives -1, so the slice starts at index 6;
        // when the slice cuts into ".bddl", `[:-1]` drops the last character.
        assert_eq!(instruction_from_filename("ABCDEFGHIJ"), "GHIJ");
        assert_eq!(instruction_from_filename("ABC_x"), "bdd");
        assert_eq!(instruction_from_filename("X"), "");
    }

    #[test]
    fn suite_names_round_trip() {
        for id in SuiteId::ALL {
            assert_eq!(id.name().parse::<SuiteId>().unwrap(), id);
            assert_eq!(id.name().to_uppercase().parse::<SuiteId>().unwrap(), id);
        }
        assert!(matches!("libero_90".parse::<SuiteId>(), Err(TaskError::UnknownSuite { .. })));
    }

    #[test]
    fn task_orders_are_permutations() {
        for order in TASK_ORDERS {
            let mut sorted = order;
            sorted.sort();
            assert_eq!(sorted, [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]);
        }
    }

    #[test]
    fn missing_files_tell_the_user_to_run_make_setup() {
        let err = LiberoFiles::at(PathBuf::from("/nonexistent/libero")).unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("make setup") && msg.contains("/nonexistent/libero/bddl_files"), "{msg}");
    }

    const TINY: &str = "(define (problem LIBERO_Tabletop_Manipulation) (:domain robosuite) (:language x)
      (:regions (r (:target main_table) (:ranges ((0 0 1 1)))) (cook_region (:target flat_stove_1)))
      (:fixtures main_table - table flat_stove_1 - flat_stove) (:objects bowl_1 - bowl)
      (:init (On bowl_1 main_table_r)) (:goal (And GOAL)))";

    fn check_goal(goal: &str) -> Result<Task, TaskError> {
        let problem = Problem::parse(&TINY.replace("GOAL", goal), "t.bddl").unwrap();
        Task::from_problem(SuiteId::LiberoGoal, 0, "t", problem, PathBuf::from("t.bddl"))
    }

    #[test]
    fn references_are_checked() {
        assert!(check_goal("(On bowl_1 flat_stove_1_cook_region)").is_ok());
        assert!(check_goal("(Turnon flat_stove_1)").is_ok());
        let task = check_goal("(On bowl_1 main_table_r)").unwrap();
        assert_eq!(task.entity_kind("main_table"), Some(EntityKind::Workspace));
        assert_eq!(task.entity_kind("flat_stove_1"), Some(EntityKind::Fixture));
        assert_eq!(task.category("bowl_1"), Some("bowl"));
        for (goal, expect) in [
            ("(On bowl_2 main_table_r)", "`bowl_2` is neither"),
            ("(In bowl_1 flat_stove_1)", "expected (In OBJECT REGION)"),
            ("(On main_table_r bowl_1)", "expected (On OBJECT"),
        ] {
            let msg = check_goal(goal).unwrap_err().to_string();
            assert!(msg.contains(expect) && msg.starts_with("t.bddl:4:"), "{goal}: {msg}");
        }
    }
}
