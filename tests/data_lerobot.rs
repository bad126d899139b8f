//! LeRobot v3.0 datasets (src/data/): the writer and reader round trip bit-exactly, writes are
//! atomic (a dropped or killed writer leaves nothing that reads as a dataset), bad input is refused
//! with errors naming file and field, and stock lerobot 0.4.4 (PyPI, offline) opens what we write
//! while our reader opens what lerobot writes (scripts/lerobot_check.py, one Python process).

use proptest::prelude::*;
use serde_json::{json, Value};
use speci::data::lerobot::{DatasetReader, DatasetSpec, DatasetWriter, FeatureNames};
use speci::data::DataError;
use speci::sim::interface::{Image, Observation};
use std::path::{Path, PathBuf};
use std::process::Command;

/// A deterministic, well-formed frame: images with a pattern per (episode, frame, camera),
/// states and actions that vary smoothly and are not exactly representable in f32.
fn frame(size: (usize, usize), episode: usize, t: usize) -> (Observation, [f64; 7]) {
    let image = |camera: usize| {
        let mut img = Image::new(size.0, size.1);
        for (i, v) in img.rgb.iter_mut().enumerate() {
            *v = ((i * 7 + episode * 31 + t * 13 + camera * 101) % 256) as u8;
        }
        img
    };
    let x = |k: usize| ((episode * 10 + t) as f64 * 0.1 + k as f64 * 0.37).sin();
    let obs = Observation {
        agentview_rgb: image(0),
        eye_in_hand_rgb: image(1),
        joint_states: std::array::from_fn(|k| x(k) * 2.0),
        gripper_states: [0.04 * x(20), -0.04 * x(20)],
        ee_states: std::array::from_fn(|k| x(k + 10) * 0.5),
    };
    (obs, std::array::from_fn(|k| x(k + 30)))
}

fn f32s(values: &[f64]) -> Vec<f32> {
    values.iter().map(|&v| v as f32).collect()
}

/// What a frame must read back as: the observation's state (ee 6 + gripper 2), joints and action,
/// narrowed to float32 as stored.
fn stored(obs: &Observation, action: &[f64; 7]) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let state: Vec<f64> = obs.ee_states.iter().chain(&obs.gripper_states).copied().collect();
    (f32s(&state), f32s(&obs.joint_states), f32s(action))
}

/// One written episode: its task and every frame (observation, action).
type WrittenEpisode = (String, Vec<(Observation, [f64; 7])>);

/// Writes `lengths.len()` episodes cycling through `tasks`; returns every frame written.
fn write_dataset(root: &Path, spec: DatasetSpec, tasks: &[&str], lengths: &[usize]) -> Vec<WrittenEpisode> {
    let size = (spec.image_height, spec.image_width);
    let mut writer = DatasetWriter::create(root, spec).unwrap();
    let mut episodes = Vec::new();
    for (e, &len) in lengths.iter().enumerate() {
        let task = tasks[e % tasks.len()];
        writer.begin_episode(task).unwrap();
        let frames: Vec<_> = (0..len).map(|t| frame(size, e, t)).collect();
        for (obs, action) in &frames {
            writer.push_frame(obs, action).unwrap();
        }
        let summary = writer.end_episode().unwrap();
        assert_eq!((summary.episode_index, summary.length), (e, len));
        episodes.push((task.to_string(), frames));
    }
    assert_eq!(writer.finish().unwrap(), root);
    episodes
}

fn assert_reads_back(root: &Path, written: &[WrittenEpisode]) {
    let reader = DatasetReader::open(root, FeatureNames::speci()).unwrap();
    assert_eq!(reader.num_episodes(), written.len());
    assert_eq!(reader.total_frames(), written.iter().map(|(_, f)| f.len()).sum::<usize>());
    let all = reader.read_all().unwrap();
    for (e, ((task, frames), episode)) in written.iter().zip(&all).enumerate() {
        assert_eq!(&episode.task, task);
        assert_eq!(episode, &reader.episode(e).unwrap());
        assert_eq!(episode.len(), frames.len());
        for (t, (obs, action)) in frames.iter().enumerate() {
            let (state, joints, act) = stored(obs, action);
            assert_eq!(episode.agentview[t], obs.agentview_rgb, "episode {e} frame {t}");
            assert_eq!(episode.eye_in_hand[t], obs.eye_in_hand_rgb);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&episode.state[t]), bits(&state));
            assert_eq!(bits(&episode.joint_state.as_ref().unwrap()[t]), bits(&joints));
            assert_eq!(bits(&episode.action[t]), bits(&act));
            assert_eq!(episode.timestamp[t], (t as f64 / reader.fps() as f64) as f32);
        }
    }
}

#[test]
fn round_trip_is_bit_exact_across_several_data_files() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("demos");
    let mut spec = DatasetSpec::libero(8);
    spec.data_file_size_mb = 0.0002; // 200 bytes: every episode starts a new data file
    let written = write_dataset(&root, spec, &["open the drawer", "turn on the stove"], &[3, 1, 4]);
    assert!(root.join("data/chunk-000/file-002.parquet").is_file());
    assert_reads_back(&root, &written);
    let reader = DatasetReader::open(&root, FeatureNames::speci()).unwrap();
    assert_eq!(reader.tasks(), ["open the drawer", "turn on the stove"]);
    let files: Vec<_> = reader.episodes().iter().map(|e| (e.file_index, e.from, e.to)).collect();
    assert_eq!(files, [(0, 0, 3), (1, 3, 4), (2, 4, 8)]);
    assert_eq!(reader.episode(2).unwrap().observation(0).agentview_rgb, written[2].1[0].0.agentview_rgb);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 12, ..ProptestConfig::default() })]

    #[test]
    fn any_small_dataset_round_trips(
        h in 1usize..6, w in 1usize..6,
        lengths in proptest::collection::vec(1usize..5, 1..4),
        n_tasks in 1usize..3,
        file_mb in prop_oneof![Just(100.0), Just(0.0001)],
    ) {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("d");
        let mut spec = DatasetSpec::libero(h);
        spec.image_width = w;
        spec.data_file_size_mb = file_mb;
        let tasks = ["task a", "täsk b"];
        let written = write_dataset(&root, spec, &tasks[..n_tasks], &lengths);
        assert_reads_back(&root, &written);
    }
}

/// Entries of `dir` (file names), sorted.
fn listing(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> =
        std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    names.sort();
    names
}

#[test]
fn dropping_an_unfinished_writer_leaves_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("demos");
    let mut writer = DatasetWriter::create(&root, DatasetSpec::libero(4)).unwrap();
    writer.begin_episode("task").unwrap();
    let (obs, action) = frame((4, 4), 0, 0);
    writer.push_frame(&obs, &action).unwrap();
    writer.end_episode().unwrap();
    assert!(writer.staging_dir().is_dir());
    assert!(!root.exists());
    drop(writer);
    assert!(listing(dir.path()).is_empty(), "{:?}", listing(dir.path()));
    assert!(matches!(DatasetReader::open(&root, FeatureNames::speci()), Err(DataError::NotADataset { .. })));
}

/// Helper for `a_killed_writer_leaves_no_dataset`: records episodes and is killed before `finish`.
#[test]
#[ignore = "helper: run as a child process by a_killed_writer_leaves_no_dataset"]
fn crashing_writer() {
    let root = PathBuf::from(std::env::var("SPECI_CRASH_DATASET").expect("set by the parent test"));
    let mut spec = DatasetSpec::libero(4);
    spec.data_file_size_mb = 0.0001; // data files already on disk when we die
    let mut writer = DatasetWriter::create(&root, spec).unwrap();
    for e in 0..3 {
        writer.begin_episode("task").unwrap();
        let (obs, action) = frame((4, 4), e, 0);
        writer.push_frame(&obs, &action).unwrap();
        writer.end_episode().unwrap();
    }
    // SIGKILL: no destructor runs and, unlike abort, no core file is dumped.
    let _ = Command::new("kill").args(["-KILL", &std::process::id().to_string()]).status();
    std::process::abort(); // not reached unless `kill` is missing
}

#[test]
fn a_killed_writer_leaves_no_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("demos");
    let child = Command::new(std::env::current_exe().unwrap())
        .args(["--ignored", "--exact", "crashing_writer", "--nocapture", "--test-threads=1"])
        .env("SPECI_CRASH_DATASET", &root)
        .output()
        .unwrap();
    let log = String::from_utf8_lossy(&child.stdout);
    assert!(!child.status.success() && log.contains("crashing_writer"), "the helper must run and die:\n{log}");
    assert!(!root.exists(), "nothing at the final path");
    let partial = listing(dir.path());
    assert_eq!(partial.len(), 1, "{partial:?}");
    assert!(partial[0].starts_with(".demos.partial-"), "{partial:?}");
    let partial_dir = dir.path().join(&partial[0]);
    assert!(partial_dir.join("data/chunk-000/file-000.parquet").is_file(), "the helper got as far as data files");
    for path in [&root, &partial_dir] {
        assert!(
            matches!(DatasetReader::open(path, FeatureNames::speci()), Err(DataError::NotADataset { .. })),
            "{path:?}"
        );
    }
    // The next writer beside it removes the dead writer's folder.
    let written = write_dataset(&root, DatasetSpec::libero(4), &["task"], &[2]);
    assert_eq!(listing(dir.path()), ["demos"]);
    assert_reads_back(&root, &written);
}

#[test]
fn existing_datasets_are_never_overwritten() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("demos");
    write_dataset(&root, DatasetSpec::libero(4), &["a"], &[1]);
    assert!(matches!(DatasetWriter::create(&root, DatasetSpec::libero(4)), Err(DataError::Exists { .. })));
    // Someone else creates the path while we write: finish refuses and leaves theirs alone.
    let other = dir.path().join("other");
    let mut writer = DatasetWriter::create(&other, DatasetSpec::libero(4)).unwrap();
    writer.begin_episode("a").unwrap();
    let (obs, action) = frame((4, 4), 0, 0);
    writer.push_frame(&obs, &action).unwrap();
    writer.end_episode().unwrap();
    std::fs::create_dir(&other).unwrap();
    std::fs::write(other.join("keep.txt"), "theirs").unwrap();
    assert!(matches!(writer.finish(), Err(DataError::Exists { .. })));
    assert_eq!(listing(&other), ["keep.txt"]);
    assert_eq!(listing(dir.path()), ["demos", "other"]);
}

#[test]
fn bad_frames_and_misuse_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let mut writer = DatasetWriter::create(dir.path().join("d"), DatasetSpec::libero(4)).unwrap();
    let (obs, action) = frame((4, 4), 0, 0);
    let usage = |r: Result<(), DataError>, needle: &str| {
        let e = r.unwrap_err();
        assert!(matches!(e, DataError::Usage(_)) && e.to_string().contains(needle), "{e} (wanted {needle:?})");
    };
    usage(writer.push_frame(&obs, &action), "begin_episode first");
    usage(writer.begin_episode(""), "empty");
    writer.begin_episode("t").unwrap();
    usage(writer.begin_episode("t"), "still open");
    let (small, _) = frame((3, 4), 0, 0);
    usage(writer.push_frame(&small, &action), "agentview_rgb is 3x4, the dataset's images are 4x4");
    let mut nan = action;
    nan[4] = f64::NAN;
    usage(writer.push_frame(&obs, &nan), "action[4] = NaN");
    let mut huge = obs.clone();
    huge.joint_states[2] = 1e300; // finite in f64, infinite in f32
    usage(writer.push_frame(&huge, &action), "joint_states[2] = 1e300 is not a finite float32");
    usage(writer.end_episode().map(|_| ()), "no frames");
    writer.push_frame(&obs, &action).unwrap();
    let writer_finish = |w: DatasetWriter| w.finish().map(|_| ());
    writer.end_episode().unwrap();
    writer.begin_episode("u").unwrap();
    writer.discard_episode().unwrap();
    writer_finish(writer).unwrap();
    let reader = DatasetReader::open(dir.path().join("d"), FeatureNames::speci()).unwrap();
    assert_eq!(reader.tasks(), ["t"], "a discarded episode's new task is not kept");

    let mut empty = DatasetWriter::create(dir.path().join("e"), DatasetSpec::libero(4)).unwrap();
    empty.begin_episode("t").unwrap();
    usage(writer_finish(empty), "still open");
    let empty = DatasetWriter::create(dir.path().join("e"), DatasetSpec::libero(4)).unwrap();
    usage(writer_finish(empty), "no episodes");
}

/// Rewrites `meta/info.json` of `root` through `edit`.
fn edit_info(root: &Path, edit: impl FnOnce(&mut Value)) {
    let path = root.join("meta/info.json");
    let mut info: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    edit(&mut info);
    std::fs::write(&path, serde_json::to_string(&info).unwrap()).unwrap();
}

#[test]
fn reader_errors_name_the_file_field_and_expectation() {
    let dir = tempfile::tempdir().unwrap();
    let fresh = |name: &str| {
        let root = dir.path().join(name);
        write_dataset(&root, DatasetSpec::libero(4), &["t"], &[2, 1]);
        root
    };
    let open_err =
        |root: &Path, names: FeatureNames| DatasetReader::open(root, names).err().expect("must fail").to_string();

    let root = fresh("v21");
    edit_info(&root, |i| i["codebase_version"] = json!("v2.1"));
    let e = open_err(&root, FeatureNames::speci());
    assert!(e.contains("info.json") && e.contains("\"v2.1\"") && e.contains("convert_dataset_v21_to_v30"), "{e}");

    let root = fresh("v9");
    edit_info(&root, |i| i["codebase_version"] = json!("v9.0"));
    assert!(open_err(&root, FeatureNames::speci()).contains("expected \"v3.0\""));

    let root = fresh("names");
    let e = open_err(&root, FeatureNames::physical_intelligence());
    assert!(
        e.contains("info.json") && e.contains("feature \"image\" is missing") && e.contains("observation.images.image"),
        "{e}"
    );

    let root = fresh("shape");
    edit_info(&root, |i| i["features"]["observation.state"]["shape"] = json!([9]));
    let e = open_err(&root, FeatureNames::speci());
    assert!(e.contains("features.observation.state.shape") && e.contains("[9]") && e.contains("expected [8]"), "{e}");

    let root = fresh("video");
    edit_info(&root, |i| i["features"]["observation.images.image"]["dtype"] = json!("video"));
    assert!(open_err(&root, FeatureNames::speci()).contains("decode video datasets with lerobot"));

    let root = fresh("frames");
    edit_info(&root, |i| i["total_frames"] = json!(4));
    let e = open_err(&root, FeatureNames::speci());
    assert!(e.contains("total_frames") && e.contains("3 (sum of episode lengths)"), "{e}");

    // A data file that disagrees with info.json: caught where the column is read.
    let root = fresh("column");
    edit_info(&root, |i| i["features"]["action"]["shape"] = json!([8]));
    let names = FeatureNames {
        state: "action".into(),
        action: "observation.states.joint_state".into(),
        joint_state: None,
        ..FeatureNames::speci()
    };
    let reader = DatasetReader::open(&root, names).unwrap();
    let e = reader.episode(0).unwrap_err().to_string();
    assert!(
        e.contains("data/chunk-000/file-000.parquet")
            && e.contains("\"action\"")
            && e.contains("found shape [7], expected shape [8]"),
        "{e}"
    );

    let root = fresh("tasks");
    std::fs::remove_file(root.join("meta/tasks.parquet")).unwrap();
    assert!(matches!(DatasetReader::open(&root, FeatureNames::speci()), Err(DataError::NotADataset { .. })));
}

fn lerobot_python() -> PathBuf {
    // Where scripts/setup.sh puts it: $LEROBOT_VENV, else beside $VENV, else .venv-lerobot.
    let venv = std::env::var_os("LEROBOT_VENV").map(PathBuf::from).unwrap_or_else(|| match std::env::var_os("VENV") {
        Some(v) => PathBuf::from(format!("{}-lerobot", v.to_string_lossy())),
        None => Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv-lerobot"),
    });
    let python = venv.join("bin/python");
    assert!(python.is_file(), "{}: missing; `bash scripts/setup.sh` installs stock lerobot there", python.display());
    python
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn unhex(s: &str) -> Vec<u8> {
    (0..s.len()).step_by(2).map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap()).collect()
}

/// expected.json for scripts/lerobot_check.py: every frame as Rust wrote it.
fn expectation(spec: &DatasetSpec, written: &[WrittenEpisode]) -> Value {
    let n = &spec.names;
    let episodes: Vec<Value> = written
        .iter()
        .map(|(task, frames)| {
            let frames: Vec<Value> = frames
                .iter()
                .map(|(obs, action)| {
                    let (state, joints, act) = stored(obs, action);
                    json!({"state": state, "joint_state": joints, "action": act,
                           "agentview": hex(&obs.agentview_rgb.rgb), "eye_in_hand": hex(&obs.eye_in_hand_rgb.rgb)})
                })
                .collect();
            json!({"task": task, "frames": frames})
        })
        .collect();
    json!({
        "fps": spec.fps,
        "image_size": [spec.image_height, spec.image_width],
        "names": {"agentview": n.agentview, "eye_in_hand": n.eye_in_hand, "state": n.state,
                  "joint_state": n.joint_state, "action": n.action},
        "episodes": episodes,
    })
}

#[test]
fn stock_lerobot_reads_our_dataset_and_we_read_lerobots() {
    let python = lerobot_python();
    let dir = tempfile::tempdir().unwrap();
    let ours = dir.path().join("ours");
    let mut spec = DatasetSpec::libero(32);
    spec.data_file_size_mb = 0.02; // 20 kB: three data files
    let tasks = ["put the black bowl on the plate", "open the top drawer of the cabinet"];
    let written = write_dataset(&ours, spec.clone(), &tasks, &[5, 3, 4]);
    let expected = dir.path().join("expected.json");
    std::fs::write(&expected, expectation(&spec, &written).to_string()).unwrap();
    let native = dir.path().join("native");
    let native_expected = dir.path().join("native.json");
    let output = Command::new(&python)
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/lerobot_check.py"))
        .args(["--ours".as_ref(), ours.as_os_str(), "--expected".as_ref(), expected.as_os_str()])
        .args(["--native".as_ref(), native.as_os_str(), "--native-expected".as_ref(), native_expected.as_os_str()])
        .env("HF_HOME", dir.path().join("hf-home")) // datasets' arrow cache stays in the temp dir
        .env("HF_HUB_OFFLINE", "1")
        .output()
        .unwrap();
    let log = format!("{}{}", String::from_utf8_lossy(&output.stdout), String::from_utf8_lossy(&output.stderr));
    assert!(output.status.success(), "scripts/lerobot_check.py failed:\n{log}");
    assert!(log.contains("lerobot_check: OK: lerobot read 3 episodes, 12 frames, 2 tasks"), "{log}");

    // The other way: a dataset stock lerobot wrote, through the HuggingFaceVLA/libero names.
    let want: Value = serde_json::from_str(&std::fs::read_to_string(&native_expected).unwrap()).unwrap();
    let reader = DatasetReader::open(&native, FeatureNames::huggingface_vla()).unwrap();
    assert_eq!(reader.fps(), want["fps"].as_u64().unwrap() as u32);
    let (h, w) = (want["image_size"][0].as_u64().unwrap() as usize, want["image_size"][1].as_u64().unwrap() as usize);
    let episodes = reader.read_all().unwrap();
    let want_episodes = want["episodes"].as_array().unwrap();
    assert_eq!(episodes.len(), want_episodes.len());
    for (episode, want) in episodes.iter().zip(want_episodes) {
        assert_eq!(episode.task, want["task"].as_str().unwrap());
        let frames = want["frames"].as_array().unwrap();
        assert_eq!(episode.len(), frames.len());
        assert_eq!(episode.joint_state, None);
        for (t, f) in frames.iter().enumerate() {
            let floats =
                |v: &Value| v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap() as f32).collect::<Vec<_>>();
            assert_eq!(episode.state[t].to_vec(), floats(&f["state"]));
            assert_eq!(episode.action[t].to_vec(), floats(&f["action"]));
            for (image, key) in [(&episode.agentview[t], "agentview"), (&episode.eye_in_hand[t], "eye_in_hand")] {
                assert_eq!((image.height, image.width), (h, w));
                assert_eq!(
                    image.rgb,
                    unhex(f[key].as_str().unwrap()),
                    "episode {} frame {t} {key}",
                    episode.episode_index
                );
            }
        }
    }
}

#[test]
fn record_episode_keeps_good_episodes_and_discards_failed_ones() {
    use speci::data::record::{episode_progress, record_episode};
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("demos");
    let mut writer = DatasetWriter::create(&root, DatasetSpec::libero(4)).unwrap();
    let progress = episode_progress(3);
    let source = |episode: usize, len: usize, bad_at: Option<usize>| {
        let mut t = 0;
        move || {
            (t < len).then(|| {
                let (mut obs, action) = frame((4, 4), episode, t);
                if bad_at == Some(t) {
                    obs.eye_in_hand_rgb = Image::new(2, 2);
                }
                t += 1;
                (obs, action)
            })
        }
    };
    let first = record_episode(&mut writer, "pick", source(0, 3, None), &progress).unwrap();
    let e = record_episode(&mut writer, "place", source(1, 3, Some(2)), &progress).unwrap_err();
    assert!(e.to_string().contains("episode 1, frame 2: eye_in_hand_rgb is 2x2"), "{e}");
    let e = record_episode(&mut writer, "place", source(1, 0, None), &progress).unwrap_err();
    assert!(e.to_string().contains("no frames"), "{e}");
    let second = record_episode(&mut writer, "pick", source(1, 2, None), &progress).unwrap();
    assert_eq!((first.episode_index, first.length, second.episode_index, second.length), (0, 3, 1, 2));
    assert_eq!(progress.position(), 2);
    writer.finish().unwrap();
    let reader = DatasetReader::open(&root, FeatureNames::speci()).unwrap();
    assert_eq!(reader.tasks(), ["pick"]);
    assert_eq!(reader.episode(1).unwrap().action[1].to_vec(), f32s(&frame((4, 4), 1, 1).1));
}

/// A measurement, not a check: writer and reader throughput at LIBERO's 128 x 128 cameras, for
/// smooth images (the test pattern, PNG-friendly) and uniform noise (PNG's worst case).
#[test]
#[ignore = "measurement: cargo test --test data_lerobot -- --ignored --nocapture throughput"]
fn throughput_at_128x128() {
    for noise in [false, true] {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("demos");
        let mut writer = DatasetWriter::create(&root, DatasetSpec::libero(128)).unwrap();
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        let mut frames = Vec::new();
        for t in 0..150 {
            let (mut obs, action) = frame((128, 128), 0, t);
            if noise {
                for v in obs.agentview_rgb.rgb.iter_mut().chain(obs.eye_in_hand_rgb.rgb.iter_mut()) {
                    seed ^= seed << 13;
                    seed ^= seed >> 7;
                    seed ^= seed << 17;
                    *v = (seed >> 56) as u8;
                }
            }
            frames.push((obs, action));
        }
        let start = std::time::Instant::now();
        for _episode in 0..4 {
            writer.begin_episode("task").unwrap();
            for (obs, action) in &frames {
                writer.push_frame(obs, action).unwrap();
            }
            writer.end_episode().unwrap();
        }
        writer.finish().unwrap();
        let write_s = start.elapsed().as_secs_f64();
        let start = std::time::Instant::now();
        let episodes = DatasetReader::open(&root, FeatureNames::speci()).unwrap().read_all().unwrap();
        let read_s = start.elapsed().as_secs_f64();
        let n: usize = episodes.iter().map(|e| e.len()).sum();
        let bytes: u64 =
            std::fs::read_dir(root.join("data/chunk-000")).unwrap().map(|e| e.unwrap().metadata().unwrap().len()).sum();
        println!(
            "{} images, {n} frames: write {:.0} frames/s, read {:.0} frames/s, {:.1} kB per frame on disk",
            if noise { "noise" } else { "smooth" },
            n as f64 / write_s,
            n as f64 / read_s,
            bytes as f64 / n as f64 / 1e3
        );
    }
}
