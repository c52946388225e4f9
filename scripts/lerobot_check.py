#!/usr/bin/env python3
"""Opens a LeRobotDataset v3.0 directory with the official `lerobot` package, from its local root
(no network), iterates every frame, and prints one JSON line for torl's interoperability test
(experiments/tests/lerobot_opens_the_exported_dataset.rs) and for `docs/lerobot.md`:

  {"frames": N, "episodes": E, "fps": F, "features": {name: shape}, "iterated": N,
   "episode_lengths": [...], "samples": {"<index>": {feature: [values], "task": ..., "subtask": ...}},
   "iterate_s": seconds}

With `--write OUT`, it then writes every frame of ROOT again as a new dataset at OUT through
LeRobot's own recording API (`LeRobotDataset.create`, `add_frame`, `save_episode`, `finalize`),
with ROOT's features and its `meta/subtasks.parquet`, so that torl can be checked to read what
LeRobot writes.

Usage: python lerobot_check.py ROOT [--samples I,J,K] [--write OUT]
"""

import argparse
import json
import shutil
import time
from pathlib import Path

from lerobot.datasets.lerobot_dataset import LeRobotDataset


def plain(v):
    if hasattr(v, "tolist"):
        v = v.tolist()
    return v if isinstance(v, list) else [v]


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("root")
    p.add_argument("--samples", default="", help="frame indices whose values are printed")
    p.add_argument("--write", default=None, help="write ROOT again here with LeRobot's writer")
    a = p.parse_args()
    ds = LeRobotDataset("torl/export", root=a.root)
    samples = [int(s) for s in a.samples.split(",") if s]
    out = {
        "frames": ds.num_frames,
        "episodes": ds.num_episodes,
        "fps": ds.fps,
        "features": {k: list(v["shape"]) for k, v in ds.features.items()},
        "episode_lengths": [int(e["length"]) for e in ds.meta.episodes],
        "samples": {},
    }
    t0 = time.perf_counter()
    n = 0
    for i in range(len(ds)):
        item = ds[i]
        n += 1
        if i in samples:
            rec = {k: plain(v) for k, v in item.items() if k not in ("task", "subtask")}
            rec["task"] = item["task"]
            rec["subtask"] = item.get("subtask")
            out["samples"][str(i)] = rec
    out["iterated"] = n
    out["iterate_s"] = time.perf_counter() - t0
    if a.write:
        rewrite(ds, Path(a.root), Path(a.write))
        out["written"] = a.write
    print(json.dumps(out))


DEFAULT = {"timestamp", "frame_index", "episode_index", "index", "task_index"}


def rewrite(ds, root, out):
    features = {k: v for k, v in ds.features.items() if k not in DEFAULT}
    new = LeRobotDataset.create(
        "torl/rewritten", fps=ds.fps, features=features, root=out, robot_type=ds.meta.robot_type,
        use_videos=False,
    )
    episode = None
    for i in range(len(ds)):
        item = ds[i]
        e = int(item["episode_index"])
        if episode is not None and e != episode:
            new.save_episode()
        episode = e
        frame = {"task": item["task"]}
        for k, ft in features.items():
            frame[k] = item[k].numpy().reshape(tuple(ft["shape"]))
        new.add_frame(frame)
    new.save_episode()
    new.finalize()
    shutil.copy(root / "meta" / "subtasks.parquet", out / "meta" / "subtasks.parquet")


if __name__ == "__main__":
    main()
