#!/usr/bin/env python
"""Push recovery of the humanoid by PPO, with and without the capjax terms; fall rates on fixed test pushes.

Trains :class:`capjax.rl.PushRecoveryEnv` (flat scene, residual joint targets
on the PD posture controller, height-based termination) twice per seed with the
same budget (``--iterations x --num-envs x --unroll`` env steps) and the same
seed:

* ``height_only``: the env as it is;
* ``capjax``: wrapped in :class:`capjax.rl.CapturabilityWrapper` (bounded
  capjax reward, predicted-fall termination, margin and status observed).

Then evaluates both policies (their mean action) on one FIXED set of
``--n-test`` pushes (``reset`` of ``--test-seed``'s keys: the same pushes for
every policy), ``--eval-steps`` steps each without resets, and counts falls
with the criterion of :func:`capjax.mjx.rollout.label_rollout`: a keyframe
contact point slid more than 10 cm, or the pelvis dropped below 0.5 m (or the
simulation diverged). The PD controller alone (zero residual) is evaluated on
the same pushes as a reference. Writes ``summary.json`` and ``summary.md`` to
``--out``.

  python scripts/train_push_recovery.py --tiny --out /tmp/rl_tiny     # CPU, ~1-2 min, mostly compilation
  python scripts/train_push_recovery.py --out out/rl --seeds 0 1 2    # the default budget (an accelerator)

On CPU the process pins itself to one core unless ``--all-cpus`` (MJX rollouts
were seen to hang under multi-threaded XLA:CPU; see :mod:`capjax.mjx.experiment`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any, Dict, List, Optional

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
  sys.path.insert(0, str(REPO))

#: Presets of the budget-related options (each can still be overridden on the command line).
PRESETS = {
    "default": dict(num_envs=256, unroll=32, iterations=100, episode_steps=150, eval_steps=150, n_test=512,
                    epochs=4, minibatches=8, hidden=[128, 128], max_reversals=2),
    # End to end on a 2-core CPU in well under a minute after compilation: a smoke test, not a study.
    # No C3.3 restarts: they halve the engine's compilation, and on flat ground the CoM cannot stop
    # beyond its static interval (that takes support on the far side, e.g. a hand on a wall).
    "tiny": dict(num_envs=8, unroll=16, iterations=3, episode_steps=48, eval_steps=48, n_test=16, epochs=2,
                 minibatches=4, hidden=[32, 32], max_reversals=0),
}

VARIANTS = ("height_only", "capjax")


def parse_args(argv: Optional[List[str]] = None) -> argparse.Namespace:
  ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("--tiny", action="store_true", help="the tiny preset (CPU smoke run)")
  ap.add_argument("--out", default="out/rl", help="folder of summary.json and summary.md")
  ap.add_argument("--seeds", type=int, nargs="+", default=[0], help="training seeds (each trains both variants)")
  ap.add_argument("--variants", nargs="+", choices=VARIANTS, default=list(VARIANTS),
                  help="which trainings to run (e.g. one per process, to run them side by side)")
  ap.add_argument("--test-seed", type=int, default=12345, help="seed of the fixed test pushes")
  ap.add_argument("--iterations", type=int, help="PPO iterations (budget: iterations x num-envs x unroll)")
  ap.add_argument("--num-envs", type=int)
  ap.add_argument("--unroll", type=int, help="steps per env per iteration")
  ap.add_argument("--epochs", type=int)
  ap.add_argument("--minibatches", type=int)
  ap.add_argument("--hidden", type=int, nargs="+")
  ap.add_argument("--lr", type=float, default=3e-4)
  ap.add_argument("--episode-steps", type=int, help="training episode length [steps of 10 ms]")
  ap.add_argument("--eval-steps", type=int, help="evaluation horizon [steps]")
  ap.add_argument("--n-test", type=int, help="number of test pushes")
  ap.add_argument("--push-min", type=float, default=0.0, help="push CoM speed range [m/s], training and test")
  ap.add_argument("--push-max", type=float, default=1.5)
  ap.add_argument("--n-frames", type=int, default=5, help="physics steps (2 ms) per env step")
  ap.add_argument("--capjax-reward-scale", type=float, default=0.5)
  ap.add_argument("--patience", type=int, default=3, help="consecutive warning steps of a predicted fall")
  ap.add_argument("--threshold", type=float, default=0.0, help="margin at or below which a step warns")
  ap.add_argument("--max-reversals", type=int, help="the engine's C3.3 restarts (capjax.Config.max_reversals)")
  ap.add_argument("--float64", action="store_true")
  ap.add_argument("--all-cpus", action="store_true", help="do not pin the process to one CPU core")
  ap.add_argument("--quiet", action="store_true")
  args = ap.parse_args(argv)
  for k, v in PRESETS["tiny" if args.tiny else "default"].items():
    if getattr(args, k) is None:
      setattr(args, k, v)
  return args


def _rate(x) -> float:
  import numpy as np
  return float(np.mean(x)) if len(x) else float("nan")


def evaluation_summary(ev: Dict[str, Any], slide_limit: float, min_height: float) -> Dict[str, Any]:
  """Fall rate and causes of :meth:`capjax.rl.PPO.evaluate`'s output (JSON-ready)."""
  import numpy as np
  fell, step = ev["fell"], ev["fall_step"]
  m = ev["metrics"]
  idx = np.clip(step, 0, None)
  at = lambda k: np.take_along_axis(m[k], idx[:, None], axis=1)[:, 0]
  slid = fell & (at("slide") > slide_limit)
  low = fell & (at("pelvis_height") < min_height)
  return {"n": int(len(fell)), "falls": int(fell.sum()), "fall_rate": _rate(fell),
          "falls_by_slide": int(slid.sum()), "falls_by_pelvis_height": int(low.sum()),
          "median_fall_step": float(np.median(step[fell])) if fell.any() else None,
          "mean_return": float(np.mean(ev["return"]))}


def markdown(summary: Dict[str, Any]) -> str:
  s = summary["settings"]
  lines = [
      "# Push recovery by PPO: height-based termination only vs capjax terms added", "",
      f"Command: `{summary['command']}`", "",
      f"Machine: {summary['machine']}", "",
      f"Budget per training: {s['iterations']} iterations x {s['num_envs']} envs x {s['unroll']} steps = "
      f"{s['env_steps']} env steps ({s['n_frames']} x 2 ms each); episodes of {s['episode_steps']} steps. "
      f"Test: {s['n_test']} fixed pushes (seed {s['test_seed']}, CoM speed in [{s['push_min']}, {s['push_max']}] m/s), "
      f"{s['eval_steps']} steps each, deterministic policy; fall = a keyframe contact point slid > 10 cm or "
      "pelvis < 0.5 m.", "",
      "| policy | seed | test fall rate | falls (slide / pelvis) | mean test return | training [s] |",
      "| --- | ---: | ---: | ---: | ---: | ---: |",
  ]
  ref = summary["pd_only"]
  lines.append(f"| PD controller alone | - | {ref['fall_rate']:.3f} | {ref['falls']} ({ref['falls_by_slide']} / "
               f"{ref['falls_by_pelvis_height']}) | {ref['mean_return']:.2f} | - |")
  for run in summary["runs"]:
    e = run["test"]
    lines.append(f"| {run['variant']} | {run['seed']} | {e['fall_rate']:.3f} | {e['falls']} ({e['falls_by_slide']} / "
                 f"{e['falls_by_pelvis_height']}) | {e['mean_return']:.2f} | {run['train_seconds']:.1f} |")
  rate = lambda x: "not run" if x is None else f"{x:.3f}"
  lines += ["", "Mean test fall rate over seeds: " + ", ".join(
      f"{v} {rate(summary['mean_fall_rate'][v])}" for v in VARIANTS) + ".", ""]
  lines.append("Test returns are each policy's own reward (the capjax variant's includes its capjax term), "
               "so only the fall rates compare across variants.")
  return "\n".join(lines) + "\n"


def main(argv: Optional[List[str]] = None) -> Dict[str, Any]:
  """Trains both variants for every seed, evaluates them, writes the summary; returns it."""
  args = parse_args(argv)
  from capjax.mjx import experiment
  if not args.all_cpus:
    experiment.pin_to_one_cpu()
  import jax
  if args.float64:
    jax.config.update("jax_enable_x64", True)
  import platform

  import numpy as np

  from capjax import rl
  from capjax.rl import ppo as ppo_lib
  from capjax.types import Config

  log = (lambda *a: None) if args.quiet else (lambda *a: print(*a, flush=True))
  out = Path(args.out)
  out.mkdir(parents=True, exist_ok=True)
  dev = jax.devices()[0]
  machine = (f"{platform.machine()}, {dev.platform} ({dev.device_kind}), jax {jax.__version__}, "
             f"{'float64' if args.float64 else 'float32'}")
  base_kw = dict(n_frames=args.n_frames, episode_length=args.episode_steps, push_range=(args.push_min, args.push_max))
  terms_cfg = rl.TermsConfig(reward_scale=args.capjax_reward_scale, patience=args.patience, threshold=args.threshold,
                             engine=Config(max_reversals=args.max_reversals))
  base = rl.PushRecoveryEnv("flat", **base_kw)  # envs are stateless: one serves both variants
  envs = {"height_only": base, "capjax": rl.CapturabilityWrapper(base, terms_cfg)}
  cfg = rl.PPOConfig(num_envs=args.num_envs, unroll_length=args.unroll, num_iterations=args.iterations,
                     update_epochs=args.epochs, num_minibatches=args.minibatches, learning_rate=args.lr,
                     hidden=tuple(args.hidden))
  trainers = {v: rl.PPO(envs[v], cfg) for v in args.variants}
  test_keys = jax.random.split(jax.random.PRNGKey(args.test_seed), args.n_test)
  evalsum = lambda ev: evaluation_summary(ev, base.slide_limit, base.min_base_height)

  settings = {k: getattr(args, k) for k in ("seeds", "test_seed", "iterations", "num_envs", "unroll", "epochs",
                                            "minibatches", "hidden", "lr", "episode_steps", "eval_steps", "n_test",
                                            "push_min", "push_max", "n_frames", "capjax_reward_scale", "patience",
                                            "threshold", "max_reversals", "float64", "tiny", "variants")}
  settings["env_steps"] = cfg.num_iterations * cfg.env_steps_per_iteration
  command = " ".join(["python scripts/train_push_recovery.py"] + (sys.argv[1:] if argv is None else list(argv)))

  def write_summary(runs, pd_only):
    # A variant with no finished run yet has no mean (None).
    mean_rate = {v: (float(np.mean(r)) if (r := [x["test"]["fall_rate"] for x in runs if x["variant"] == v])
                     else None) for v in VARIANTS}
    summary = {"command": command, "machine": machine, "device_kind": dev.device_kind, "settings": settings,
               "pd_only": pd_only, "runs": runs, "mean_fall_rate": mean_rate}
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    (out / "summary.md").write_text(markdown(summary))
    return summary

  runs = []
  pd_only = None
  for seed in args.seeds:
    for variant in args.variants:
      trainer = trainers[variant]
      t0 = time.perf_counter()
      progress = lambda it, lg: log(f"[{variant} seed {seed}] iteration {it}: reward {lg['reward']:.3f}, "
                                    f"done {lg['done']:.3f}, fell {lg['fell']:.3f}, {lg['seconds']:.1f} s")
      res = trainer.train(jax.random.PRNGKey(seed), progress)
      train_s = time.perf_counter() - t0
      t0 = time.perf_counter()
      ev = trainer.evaluate(res.params, res.normalizer, test_keys, args.eval_steps)
      eval_s = time.perf_counter() - t0
      test = evalsum(ev)
      log(f"[{variant} seed {seed}] test fall rate {test['fall_rate']:.3f} ({test['falls']}/{test['n']}); "
          f"train {train_s:.1f} s, eval {eval_s:.1f} s")
      last = res.history[-1]
      runs.append({"variant": variant, "seed": seed, "test": test, "train_seconds": train_s, "eval_seconds": eval_s,
                   "first_iteration_seconds": res.history[0]["seconds"], "last_iteration": last,
                   "observation_size": int(envs[variant].observation_size),
                   "test_push_speed": [float(x) for x in ev["push_speed"]],
                   "test_fell": [bool(x) for x in ev["fell"]]})
      if pd_only is None:  # the zero residual of the first trained policy's network
        ev0 = trainer.evaluate(ppo_lib.zero_policy(res.params), res.normalizer, test_keys, args.eval_steps)
        pd_only = evalsum(ev0)
        pd_only["test_fell"] = [bool(x) for x in ev0["fell"]]
        log(f"[PD controller alone] test fall rate {pd_only['fall_rate']:.3f}")
      # Written after every run: a run cut short by a time limit still leaves the finished ones.
      summary = write_summary(runs, pd_only)

  mean_rate = summary["mean_fall_rate"]
  log("mean test fall rate: " + ", ".join(f"{v} {'not run' if mean_rate[v] is None else round(mean_rate[v], 3)}"
                                         for v in VARIANTS)
      + f"; PD alone {pd_only['fall_rate']:.3f}; wrote {out / 'summary.json'} and {out / 'summary.md'}")
  return summary


if __name__ == "__main__":
  main()
