"""Checks that the states sampled here continue the sequence the committed parts were run on: the first 64 of
each ``out/states/initial_<scene>.npz`` against ``out/check/prefix_<scene>.npz`` (sampled on the project's
machine with the same seed). Prints the largest difference per scene."""
import glob
import os

import numpy as np

for path in sorted(glob.glob("out/check/prefix_*.npz")):
  scene = os.path.basename(path)[len("prefix_"):-4]
  full = f"out/states/initial_{scene}.npz"
  if not os.path.exists(full):
    continue
  a, b = np.load(path), np.load(full)
  d = max(float(np.abs(a[k] - b[k][:len(a[k])]).max()) for k in ("qpos", "qvel"))
  print(f"{scene}: first {len(a['qpos'])} states differ by at most {d:.3g}", flush=True)
