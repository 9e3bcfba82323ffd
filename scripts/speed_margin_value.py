#!/usr/bin/env python
"""The speed margin (``capjax.speed_margin``) as a fall predictor, beside capjax's margin and both capture points.

Two sources of ground truth, each printed as a markdown table (AUC, sub-sample
spread where there is one, rates at margin 0):

- ``--paper DIR``: the paper experiment's saved parts (``docs/data/paper_experiment``;
  merged as ``scripts/paper_experiment.py --merge`` does). They hold margins, not
  states, so the states are taken again from ``--states DIR/initial_<scene>.npz``
  (the sampler's first states, in the parts' order) and checked against the
  saved capjax margins before the speed margin is computed on them.
- ``--mjx DIR``: ``scripts/mjx_experiment.py``'s datasets (``DIR/<scene>/labels.npz``);
  the speed margin of each rollout's pushed state (record 0).

  python scripts/speed_margin_value.py --paper docs/data/paper_experiment --states out/states
  python scripts/speed_margin_value.py --mjx out/mjx_experiment
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from _common import machine, saved_parts  # noqa: E402


def paper_tables(folder: Path, states_dir: Path, settings, n_sub: int) -> list:
  import jax.numpy as jnp
  import numpy as np

  import capjax
  from capjax import metrics
  from capjax.balance import experiment as ex
  from capjax.balance import sampling
  from capjax.mjx.scenes import load_scene
  lines = ["| setting | states | falls | margin | AUC | AUC spread (sub-samples) | detection at 0 | false alarm at 0 |",
           "|---|---|---|---|---|---|---|---|"]
  notes = []
  for setting in settings:
    paths = saved_parts([folder], setting)
    if not paths:
      continue
    r = ex.merge_results([ex.load_result(p) for p in paths])
    scene = ex.SETTINGS[setting]
    n = r.fell.shape[0]
    st = sampling.take_states(sampling.load_initial_states(states_dir / f"initial_{scene}.npz"), slice(0, n))
    robot = ex.robot_for(load_scene(scene), scene)
    contacts = capjax.make_contacts(jnp.asarray(st.points), jnp.asarray(st.normals), robot.mu)
    state = capjax.CentroidalState(com=jnp.asarray(st.com), com_vel=jnp.asarray(st.com_vel),
                                   mass=jnp.full(n, robot.mass), contacts=contacts)
    g = jnp.asarray(robot.gravity, state.com.dtype)
    # The states must be the ones the saved margins came from.
    check = np.asarray(capjax.capturability(state, gravity=g).margin)
    same = np.mean(np.isclose(check, r.margins["capjax"], rtol=1e-6, atol=1e-9))
    t0 = time.perf_counter()
    scores = metrics.speed_margin_scores(state, r.fell, gravity=g)
    seconds = time.perf_counter() - t0
    r.margins["speed_margin"] = scores["margin"]
    s = ex.summarize(r, n_sub)
    sign = np.mean((scores["margin"] >= 0) == (r.margins["capjax"] > 0))
    notes.append(f"- {setting}: {n} states; saved capjax margins reproduced on {100 * same:.2f}% of them; speed "
                 f"margin >= 0 where capjax's margin > 0 on {100 * sign:.2f}%; {scores['mean_evaluations']:.2f} "
                 f"engine evaluations per state, {seconds:.0f} s (compilation included)")
    for k, p in s["predictors"].items():
      sub = p["auc_subsamples"]
      spread = f"{min(sub):.3f}-{max(sub):.3f} (n={p['subsample_size']})" if sub else "-"
      lines.append(f"| {setting} | {s['states']} | {s['falls']} | {k} | {p['auc']:.3f} | {spread} | "
                   f"{100 * p['detection_at_0']:.1f}% | {100 * p['false_alarm_at_0']:.1f}% |")
  return lines + [""] + notes


def mjx_tables(folder: Path) -> list:
  import numpy as np

  from capjax import metrics
  from capjax.mjx import experiment as mx
  lines = ["| scene | rollouts | fell | margin | AUC | detection at 0 | false alarm at 0 |",
           "|---|---|---|---|---|---|---|"]
  notes = []
  for scene in ("flat", "tilted", "wall_hand", "two_hands"):
    path = folder / scene / "labels.npz"
    if not path.exists():
      continue
    with np.load(path) as z:
      arrays = {k: z[k] for k in z.files}
    t0 = time.perf_counter()
    scores = metrics.speed_margin_scores(mx.push_states(arrays), arrays["fell"])
    seconds = time.perf_counter() - t0
    arrays["speed_margin"] = scores["margin"]
    fell = arrays["fell"]
    for name, m in mx.t0_margins(arrays).items():
      c = metrics.roc(m, fell)
      lines.append(f"| {scene} | {fell.size} | {int(fell.sum())} | {name} | {metrics.auc(c):.3f} | "
                   f"{100 * c.at_zero[1]:.1f}% | {100 * c.at_zero[0]:.1f}% |")
    notes.append(f"- {scene}: {scores['mean_evaluations']:.2f} engine evaluations per state, {seconds:.0f} s "
                 "(compilation included)")
  return lines + [""] + notes


def main(argv=None):
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  p.add_argument("--paper", type=Path, default=None, help="folder of the paper experiment's saved parts")
  p.add_argument("--states", type=Path, default=ROOT / "out" / "states", help="folder of initial_<scene>.npz")
  p.add_argument("--settings", nargs="*", default=["2_coplanar", "2_non_coplanar", "3_contacts", "4_contacts"])
  p.add_argument("--n-sub", type=int, default=10)
  p.add_argument("--mjx", type=Path, default=None, help="folder of scripts/mjx_experiment.py's datasets")
  p.add_argument("--json", type=Path, default=None, help="also write the lines as JSON here")
  args = p.parse_args(argv)
  import jax
  jax.config.update("jax_enable_x64", True)
  out = [f"Machine: {machine()}", ""]
  if args.paper:
    out += paper_tables(args.paper, args.states, args.settings, args.n_sub) + [""]
  if args.mjx:
    out += mjx_tables(args.mjx)
  print("\n".join(out))
  if args.json:
    args.json.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
  main()
