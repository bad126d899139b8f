"""Stock lerobot (PyPI 0.4.4) against speci-rs's LeRobot v3.0 datasets, both ways, offline.

Run by tests/data_lerobot.rs with the lerobot venv that scripts/setup.sh builds:

  check   LeRobotDataset(root=OURS) must load what Rust wrote (expected.json: every frame's task,
          indices, state, joints, action and the raw RGB bytes of both cameras), with stats.json
          equal to numpy's statistics of the loaded frames and action chunks padded at episode ends.
  native  lerobot writes a small dataset itself (LeRobotDataset.create / add_frame / save_episode /
          finalize) with the HuggingFaceVLA/libero feature names and records what it put in, so
          that the Rust reader can be checked against a dataset Rust did not write.

One process does both (lerobot's import costs seconds). Exit code 0 only if everything matched.
"""

import argparse
import json
import os
import sys
from pathlib import Path

os.environ["HF_HUB_OFFLINE"] = "1"  # never reach for the hub: everything is local

import numpy as np


def fail(message):
    print(f"lerobot_check: FAILED: {message}", file=sys.stderr)
    sys.exit(1)


def image_bytes(tensor):
    """A lerobot image item (C, H, W) float32 in [0, 1] back to the raw H x W x 3 bytes."""
    array = tensor.numpy()
    if array.dtype != np.float32 or array.ndim != 3 or array.shape[0] != 3:
        fail(f"image item has dtype {array.dtype} shape {array.shape}, expected float32 (3, H, W)")
    return np.rint(array * 255.0).astype(np.uint8).transpose(1, 2, 0).tobytes()


def check_vector(name, got, want):
    got = got.numpy()
    want = np.asarray(want, dtype=np.float32)
    if got.dtype != np.float32 or got.shape != want.shape:
        fail(f"{name}: dtype {got.dtype} shape {got.shape}, expected float32 {want.shape}")
    if not np.array_equal(got.view(np.uint32), want.view(np.uint32)):
        fail(f"{name}: {got.tolist()} != {want.tolist()} (bit-exact)")


def check_stats(stats, key, samples, image):
    """stats.json entry `key` against numpy over `samples` (frames x dims, or pixels x 3)."""
    samples = np.asarray(samples, dtype=np.float64)
    want = {
        "min": samples.min(axis=0),
        "max": samples.max(axis=0),
        "mean": samples.mean(axis=0),
        "std": samples.std(axis=0),
    }
    for q in (1, 10, 50, 90, 99):
        want[f"q{q:02d}"] = np.quantile(samples, q / 100.0, axis=0)
    for stat, value in want.items():
        got = np.asarray(stats[key][stat], dtype=np.float64)
        got = got.reshape(-1)
        if not np.allclose(got, value, rtol=1e-9, atol=1e-12):
            fail(f"stats.json {key}.{stat} = {got.tolist()}, numpy says {value.tolist()}")
        if image and np.asarray(stats[key][stat]).shape != (3, 1, 1):
            fail(f"stats.json {key}.{stat} has shape {np.asarray(stats[key][stat]).shape}, lerobot uses (3, 1, 1)")


def check_arrow_types(root, names):
    """The Arrow types pyarrow sees in our files: plain (not view or large) types, as datasets'
    features for the info.json declare them, and pandas' index metadata on tasks.parquet."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    image = pa.struct([("bytes", pa.binary()), ("path", pa.string())])
    want = {
        names["agentview"]: image,
        names["eye_in_hand"]: image,
        names["state"]: pa.list_(pa.float32(), 8),
        names["joint_state"]: pa.list_(pa.float32(), 7),
        names["action"]: pa.list_(pa.float32(), 7),
        "timestamp": pa.float32(),
        "frame_index": pa.int64(),
        "episode_index": pa.int64(),
        "index": pa.int64(),
        "task_index": pa.int64(),
    }
    for path in sorted(Path(root, "data").glob("*/*.parquet")):
        schema = pq.read_schema(path)
        got = {f.name: f.type for f in schema}
        if got != want:
            fail(f"{path}: Arrow schema {got}, expected {want}")
    episodes = pq.read_schema(next(Path(root, "meta/episodes").glob("*/*.parquet")))
    if episodes.field("tasks").type != pa.list_(pa.string()):
        fail(f"meta/episodes tasks: {episodes.field('tasks').type}, expected list<string>")
    tasks = pq.read_schema(Path(root, "meta/tasks.parquet"))
    if tasks.field("__index_level_0__").type != pa.string() or b"pandas" not in (tasks.metadata or {}):
        fail(f"meta/tasks.parquet: {tasks}, expected a string pandas index with pandas metadata")


def check_ours(root, expected_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    expected = json.loads(Path(expected_path).read_text())
    names = expected["names"]
    episodes = expected["episodes"]
    check_arrow_types(root, names)
    ds = LeRobotDataset("speci/check", root=root)
    total = sum(len(e["frames"]) for e in episodes)
    if ds.num_episodes != len(episodes) or len(ds) != total:
        fail(f"{ds.num_episodes} episodes / {len(ds)} frames, expected {len(episodes)} / {total}")
    if ds.fps != expected["fps"]:
        fail(f"fps {ds.fps}, expected {expected['fps']}")
    tasks = sorted(set(e["task"] for e in episodes))
    if sorted(ds.meta.tasks.index.tolist()) != tasks:
        fail(f"meta.tasks {ds.meta.tasks.index.tolist()}, expected {tasks}")

    pixels = {names["agentview"]: [], names["eye_in_hand"]: []}
    vectors = {names["state"]: [], names["action"]: [], names["joint_state"]: []}
    index = 0
    for ep_index, episode in enumerate(episodes):
        for frame_index, frame in enumerate(episode["frames"]):
            item = ds[index]
            where = f"episode {ep_index} frame {frame_index} (index {index})"
            if item["task"] != episode["task"]:
                fail(f"{where}: task {item['task']!r}, expected {episode['task']!r}")
            for key, value in (("episode_index", ep_index), ("frame_index", frame_index), ("index", index)):
                if int(item[key]) != value:
                    fail(f"{where}: {key} {int(item[key])}, expected {value}")
            if abs(float(item["timestamp"]) - frame_index / expected["fps"]) > 1e-6:
                fail(f"{where}: timestamp {float(item['timestamp'])}")
            for part in ("state", "action", "joint_state"):
                check_vector(f"{where} {names[part]}", item[names[part]], frame[part])
                vectors[names[part]].append(frame[part])
            for part in ("agentview", "eye_in_hand"):
                key = names[part]
                h, w = expected["image_size"]
                if tuple(item[key].shape) != (3, h, w):
                    fail(f"{where}: {key} shape {tuple(item[key].shape)}, expected (3, {h}, {w})")
                raw = bytes.fromhex(frame[part])
                if image_bytes(item[key]) != raw:
                    fail(f"{where}: {key} pixels differ from what Rust wrote")
                pixels[key].append(np.frombuffer(raw, dtype=np.uint8).reshape(-1, 3) / 255.0)
            index += 1

    stats = ds.meta.stats
    for key, frames in vectors.items():
        check_stats(stats, key, frames, image=False)
    for key, frames in pixels.items():
        check_stats(stats, key, np.concatenate(frames), image=True)

    # Action chunks across an episode end: lerobot pads past the last frame.
    fps = expected["fps"]
    chunked = LeRobotDataset("speci/check", root=root, delta_timestamps={names["action"]: [0.0, 1 / fps, 2 / fps]})
    last = len(episodes[0]["frames"]) - 1
    item = chunked[last]
    pad = item[f"{names['action']}_is_pad"].tolist()
    if tuple(item[names["action"]].shape) != (3, 7) or pad != [False, True, True]:
        fail(f"action chunk at the end of episode 0: shape {tuple(item[names['action']].shape)}, is_pad {pad}")
    check_vector("chunk[0]", item[names["action"]][0], episodes[0]["frames"][last]["action"])
    print(f"lerobot_check: OK: lerobot read {ds.num_episodes} episodes, {len(ds)} frames, {len(tasks)} tasks; stats and chunks match")


def write_native(root, expected_path):
    """A dataset written by lerobot itself, HuggingFaceVLA/libero names, and what went into it."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    h, w, fps = 12, 10, 10
    names = {
        "agentview": "observation.images.image",
        "eye_in_hand": "observation.images.image2",
        "state": "observation.state",
        "action": "action",
    }
    image = {"dtype": "image", "shape": (h, w, 3), "names": ["height", "width", "channel"]}
    features = {
        names["agentview"]: image,
        names["eye_in_hand"]: image,
        names["state"]: {"dtype": "float32", "shape": (8,), "names": None},
        names["action"]: {"dtype": "float32", "shape": (7,), "names": None},
    }
    ds = LeRobotDataset.create("speci/native", fps=fps, features=features, root=root, robot_type="panda", use_videos=False)
    rng = np.random.default_rng(7)
    episodes = []
    for task, length in (("put the bowl on the plate", 4), ("open the top drawer", 3)):
        frames = []
        for _ in range(length):
            frame = {
                names["agentview"]: rng.integers(0, 256, (h, w, 3), dtype=np.uint8),
                names["eye_in_hand"]: rng.integers(0, 256, (h, w, 3), dtype=np.uint8),
                names["state"]: rng.standard_normal(8).astype(np.float32),
                names["action"]: rng.uniform(-1, 1, 7).astype(np.float32),
            }
            frames.append({
                "agentview": frame[names["agentview"]].tobytes().hex(),
                "eye_in_hand": frame[names["eye_in_hand"]].tobytes().hex(),
                "state": [float(v) for v in frame[names["state"]]],
                "action": [float(v) for v in frame[names["action"]]],
            })
            ds.add_frame({**frame, "task": task})
        ds.save_episode()
        episodes.append({"task": task, "frames": frames})
    ds.finalize()
    Path(expected_path).write_text(json.dumps({"fps": fps, "image_size": [h, w], "names": names, "episodes": episodes}))
    print(f"lerobot_check: OK: lerobot wrote {len(episodes)} episodes to {root}")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ours", help="dataset written by speci-rs")
    parser.add_argument("--expected", help="what speci-rs wrote into it (JSON)")
    parser.add_argument("--native", help="write a lerobot-made dataset here (must not exist)")
    parser.add_argument("--native-expected", help="where to record what went into it (JSON)")
    args = parser.parse_args()
    if args.ours:
        check_ours(args.ours, args.expected)
    if args.native:
        write_native(args.native, args.native_expected)


if __name__ == "__main__":
    main()
