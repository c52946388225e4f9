#!/usr/bin/env python3
"""Opens a LeRobotDataset v3.0 directory with the official `lerobot` package, from its local root
(no network), iterates every frame, and prints one JSON line for torl's interoperability test
(experiments/tests/lerobot_opens_the_exported_dataset.rs) and for `docs/lerobot.md`:

  {"frames": N, "episodes": E, "fps": F, "features": {name: shape}, "iterated": N,
   "episode_lengths": [...], "samples": {"<index>": {feature: [values], "task": ..., "subtask": ...}},
   "iterate_s": seconds}

Usage: python lerobot_check.py ROOT [--samples I,J,K]
"""

import argparse
import json
import time

from lerobot.datasets.lerobot_dataset import LeRobotDataset


def plain(v):
    if hasattr(v, "tolist"):
        v = v.tolist()
    return v if isinstance(v, list) else [v]


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("root")
    p.add_argument("--samples", default="", help="frame indices whose values are printed")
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
    print(json.dumps(out))


if __name__ == "__main__":
    main()
