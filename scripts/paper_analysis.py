"""The paper's analysis of false predictions and CoM paths (Sec. V-D, V-E; Figs. 5-7) on the built-in humanoid.

For 2 coplanar contacts and 3 contacts: sample pushed initial states (Sec. V-B),
label them with capjax, run each controller of
``capjax.balance.controller.ANALYSIS_VARIANTS`` alone on every state (standard;
without torque, position, position+torque, position+velocity, all limits; with
zero angular momentum; with a straight CoM path), and write per setting:

* ``analysis_roc_whole_body_<setting>.png`` (like Fig. 5) and
  ``analysis_roc_centroidal_<setting>.png`` (like Fig. 6): capjax's ROC against
  each controller's ground truth, stars at margin 0;
* ``analysis_paths_<setting>.png`` (like Fig. 7): CoM paths of up to
  ``--n-paths`` true negatives and false positives, in the frame where the
  predicted path runs from (0,0,0) to (1,0,0);
* the per-state arrays (``<setting>.npz``) and a summary (``.json``), and
  ``report.md``; ``--docs`` also rewrites the analysis section of ``docs/results.md``.

  python scripts/paper_analysis.py --n 32 --max-time 1.0 --n-paths 10      # small, CPU
  python scripts/paper_analysis.py --n 10000 --docs                         # full, GPU
  python scripts/paper_analysis.py --n 32 --rescore --flywheel 5 50         # new flywheel bounds, no simulation

A setting too long for one sitting runs in parts over disjoint states, as in
``paper_experiment.py``: ``--start K --n N`` runs states ``K .. K+N-1`` and
saves ``<setting>_from<K>.npz``; ``--merge`` reports every part found in
``--out`` (and each ``--parts`` folder) as one run. A part too long for one
call pauses with ``--pause-after S`` and resumes on the same command (exit
code 3 while paused), as in ``paper_experiment.py``.

Beyond the paper, capjax's margin with a flywheel (``--flywheel``: bounds on
the angular momentum's rate, ``capjax.Config.angular_momentum_rate_max``) is
scored against the same ground truths.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from _common import (add_trial_arguments, checkpoint_path, exit_if_paused, finished_earlier, machine,  # noqa: E402
                     part_path, part_states, pause_budget, replace_section, saved_parts, trial_settings)


def parse(argv=None):
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  p.add_argument("--settings", nargs="*", default=None, help="subset of 2_coplanar 3_contacts")
  add_trial_arguments(p, ROOT / "out" / "analysis", 20,
                      "control steps per device call (and between recorded CoM points)")
  p.add_argument("--n-paths", type=int, default=100, help="CoM paths per class for Fig. 7")
  p.add_argument("--controllers", nargs="+", default=None,
                 help="names of capjax.balance.controller.ANALYSIS_VARIANTS to run (default: all; standard first)")
  p.add_argument("--flywheel", type=float, nargs="*", default=[10.0, 30.0, 100.0],
                 help="flywheel bounds [N m] (capjax.Config.angular_momentum_rate_max) whose margins are scored too")
  p.add_argument("--rescore", action="store_true",
                 help="simulate nothing: load <out>/<setting>.npz, recompute the margins (same --n, --seed, --states; "
                      "checked against the saved ones), add --flywheel's, and report")
  return p.parse_args(argv)


def _pct(x):
  return "-" if x is None else f"{100 * x:.1f}%"


def _comparison(s) -> list:
  """Plain statements: each variant's change of the rates at margin 0 against the standard controller's, ours and
  the paper's."""
  v = s["variants"]
  base = v.get("standard", {})
  out = []
  have = lambda r: "paper_detection_at_0" in r and "detection_at_0" in r
  for name, r in v.items():
    if name == "standard" or not (have(r) and have(base)):
      continue
    pb = base
    d_ours, f_ours = r["detection_at_0"] - base["detection_at_0"], r["false_alarm_at_0"] - base["false_alarm_at_0"]
    d_pap = r["paper_detection_at_0"] - pb["paper_detection_at_0"]
    f_pap = r["paper_false_alarm_at_0"] - pb["paper_false_alarm_at_0"]
    same = lambda a, b: "same direction" if np.sign(round(a, 4)) == np.sign(round(b, 4)) else "NOT the same direction"
    out.append(f"- {s['setting']}, {name}: detection {100 * d_ours:+.1f} points here, {100 * d_pap:+.1f} in the paper "
               f"({same(d_ours, d_pap)}); false alarms {100 * f_ours:+.1f} here, {100 * f_pap:+.1f} in the paper "
               f"({same(f_ours, f_pap)}).")
  return out


def section_marks(setting: str):
  """The markers of one setting's section in ``docs/results.md`` (each setting's run can be refreshed alone)."""
  return f"<!-- paper-analysis:{setting}:start -->", f"<!-- paper-analysis:{setting}:end -->"


def report(s, args, command) -> str:
  """One setting's section: the rates per controller, the paper's, the flywheel's, the CoM paths."""
  start, end = section_marks(s["setting"])
  sec = s["seconds"]
  if args.merge:
    how = (f"Merged by `{command}` from parts run separately (disjoint states) on {s['device']}; controllers "
           f"{sec['controllers'] / 60:.1f} min in all.")
  elif args.rescore:
    how = (f"Margins rescored by `{command}` on {machine()}; the trials are the saved run's ({s['device']}, "
           f"controllers {sec['controllers'] / 60:.1f} min).")
  else:
    how = (f"Run: `{command}` on {machine()}; controllers {sec['controllers'] / 60:.1f} min, paths "
           f"{sec['paths'] / 60:.1f} min.")
  lines = [start, "", f"### {s['setting']}: false predictions and CoM paths (Sec. V-D, V-E; Figs. 5-7)", "", how,
           "Each controller runs alone on every state (not the best of several); its own outcome is the ground truth",
           "that capjax's one margin is scored against. A fall: an infeasible QP, a contact point 10 cm off, a capped",
           f"QP {trial_settings(args).max_unsolved} steps in a row, or no recovery (`||v|| < 0.01`) within {args.max_time:g} s. The zero-angular-momentum",
           "controller starts from the state's velocity with its centroidal angular momentum removed (same CoM",
           "velocity, contacts at rest), as the paper does.", "",
           "| controller | states | falls | AUC | detection at 0 | false alarm at 0 | paper: detection | paper: false alarm |",
           "|---|---|---|---|---|---|---|---|"]
  for name, v in s["variants"].items():
    auc = f"{v['auc']:.3f}" if "auc" in v else "-"
    lines.append(f"| {name} | {s['states']} | {v['falls']} | {auc} | {_pct(v.get('detection_at_0'))} | "
                 f"{_pct(v.get('false_alarm_at_0'))} | {_pct(v.get('paper_detection_at_0'))} | "
                 f"{_pct(v.get('paper_false_alarm_at_0'))} |")
  lines += ["", "Against the paper (changes from the standard controller at margin 0):", ""]
  lines += _comparison(s) or ["- nothing to compare (one class only, or no paper number)."]
  lines += ["", "Beyond the paper: capjax with a flywheel (`Config.angular_momentum_rate_max`, a bound on each",
            "component of the angular momentum's rate), scored against the standard controller:", "",
            "| flywheel [N m] | AUC | detection at 0 | false alarm at 0 |", "|---|---|---|---|"]
  base = s["variants"].get("standard", {})
  if "auc" in base:
    lines.append(f"| 0 (the paper's model) | {base['auc']:.3f} | {_pct(base['detection_at_0'])} | "
                 f"{_pct(base['false_alarm_at_0'])} |")
  for rate, per in s.get("flywheel", {}).items():
    v = per.get("standard")
    if v:
      lines.append(f"| {rate} | {v['auc']:.3f} | {_pct(v['detection_at_0'])} | {_pct(v['false_alarm_at_0'])} |")
  lines += ["", "CoM paths (Fig. 7; standard controller, predicted frame: the predicted stop is x = 1):", ""]
  for name in ("true_negative", "false_positive"):
    e = s.get(f"{name}_path_end")
    if e:
      lines.append(f"- {s['paths'][name]} {name.replace('_', ' ')}s: the CoM stopped at x = {e['x_median']:.2f} "
                   f"(median; {e['x_min']:.2f}-{e['x_max']:.2f}), straying {e['off_line_median']:.3f} (median of the "
                   "largest |y|, |z|) off the predicted line.")
    else:
      lines.append(f"- no {name.replace('_', ' ')}s to plot.")
  lines += ["", "Figures: " + ", ".join(f"`figures/analysis_{kind}_{s['setting']}.png`"
                                         for kind in ("roc_whole_body", "roc_centroidal", "paths")) + ".", "", end]
  return "\n".join(lines)


def main(argv=None):
  args = parse(argv)
  import jax
  if not args.float32:
    jax.config.update("jax_enable_x64", True)
  from capjax.balance import analysis as an
  from capjax.balance import experiment as ex
  from capjax.balance import simulate as sim
  from capjax.mjx.scenes import load_scene

  t_start = time.perf_counter()
  settings = args.settings or list(an.SETTINGS)
  from capjax.balance.controller import ANALYSIS_VARIANTS
  by_name = {v.name: v for v in ANALYSIS_VARIANTS}
  names = args.controllers or list(by_name)
  if names[0] != "standard" or any(n not in by_name for n in names):
    raise SystemExit(f"--controllers: names of {sorted(by_name)}, starting with standard (Fig. 7's paths and the "
                     "flywheel are scored on it)")
  variants = tuple(by_name[n] for n in names)
  sim_settings = trial_settings(args)
  args.out.mkdir(parents=True, exist_ok=True)
  summaries = []
  paused = None
  for setting in settings:
    if paused:
      print(f"[{setting}] not started: {paused} paused", flush=True)
      continue
    scene = an.SETTINGS[setting]
    if args.merge:
      parts = saved_parts([args.out, *args.parts], setting)
      if not parts:
        print(f"[{setting}] no saved parts", flush=True)
        continue
      r = an.merge_results([an.load_result(p) for p in parts])
      an.save_result(r, args.out / f"{setting}_merged.npz")
      print(f"[{setting}] merged {len(parts)} parts: {r.margin.shape[0]} states", flush=True)
    else:
      states = part_states(setting, scene, args)
      saved = part_path(args.out, setting, args.start)
      if finished_earlier(args, setting):
        r = an.load_result(saved)
        print(f"[{setting}] finished in an earlier call: loaded {saved}", flush=True)
      elif args.rescore:
        r = an.load_result(saved)
        robot = ex.robot_for(load_scene(scene), scene)
        again = an.flywheel_margins(states, robot, [0.0])[0.0]
        if again.shape != r.margin.shape or not np.allclose(again, r.margin, rtol=1e-6, atol=1e-9):
          raise SystemExit(f"[{setting}] these states are not the saved run's (margins differ): check --n, --seed")
        r.flywheel.update(an.flywheel_margins(states, robot, args.flywheel))
      else:
        try:
          r = an.run_analysis(setting, states, sim_settings, variants=variants, n_paths=args.n_paths, seed=args.seed,
                              progress=lambda msg: print(f"[{setting}] {msg}", flush=True), slots=args.slots,
                              flywheel_rates=args.flywheel, checkpoint=checkpoint_path(args.out, setting, args.start),
                              pause_after=pause_budget(args, t_start))
        except sim.Paused as e:
          print(f"[{setting}] {e}", flush=True)
          paused = setting
          continue
      an.save_result(r, saved)
    s = an.summarize(r)
    summaries.append(s)
    folders = [args.out] + ([ROOT / "docs" / "figures"] if args.docs else [])
    for folder in folders:
      for group in an.GROUPS:
        an.plot_rocs(r, group, folder / f"analysis_roc_{group}_{setting}.png")
      an.plot_paths(r, folder / f"analysis_paths_{setting}.png")
    print(json.dumps(s, indent=1), flush=True)
    (args.out / "summary.json").write_text(json.dumps(summaries, indent=1))
  command = "python scripts/paper_analysis.py " + " ".join(sys.argv[1:] if argv is None else argv)
  texts = [report(s, args, command) for s in summaries]
  (args.out / "report.md").write_text("\n\n".join(texts) + "\n")
  if args.docs:  # the settings that finished (a paused one keeps its old section)
    for s, text in zip(summaries, texts):
      replace_section(ROOT / "docs" / "results.md", *section_marks(s["setting"]), text)
  print("\n\n".join(texts))
  exit_if_paused(paused, args.out)
  return summaries


if __name__ == "__main__":
  main()
