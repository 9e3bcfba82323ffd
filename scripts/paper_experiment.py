"""The paper's experiment (Sec. V, Fig. 4) on the built-in humanoid: ROC curves for 2, 3 and 4 contacts.

For each setting: sample pushed initial states (Sec. V-B; or load them),
label them with capjax and the two capture-point margins, run the balance
controller (best of its three variants) for the ground truth, and write one
ROC PNG per setting, a JSON summary and the per-state arrays under ``--out``;
``--docs`` also rewrites the paper-experiment section of ``docs/results.md``.

  python scripts/paper_experiment.py --n 64 --max-time 1.0            # small, CPU
  python scripts/paper_experiment.py --n 10000 --docs                  # full, GPU

States are sampled on the host with a process pool (``--workers``); on the
GPU machine they can be sampled beforehand and passed with ``--states DIR``
(files ``initial_<scene>.npz`` from ``python -m capjax.balance.sampling``).

A run too long for one sitting goes in parts over disjoint states: ``--start K
--n N`` runs states ``K .. K+N-1`` of the seed's sequence (the sampler's
states for ``n`` are a prefix of those for a larger ``n``) and saves
``<setting>_from<K>.npz``; ``--merge`` then reports every part found in
``--out`` (and in each ``--parts`` folder) as one run per setting:

  python scripts/paper_experiment.py --settings 2_coplanar --start 0 --n 2000      # call 1
  python scripts/paper_experiment.py --settings 2_coplanar --start 2000 --n 2000   # call 2
  python scripts/paper_experiment.py --merge --parts out/call1 out/call2 --docs

A part too long for one call pauses instead: with ``--pause-after S`` its
running trials are saved to ``<out>/<part>.checkpoint.npz`` after about ``S``
seconds and the script exits with code 3; the same command, with that file
back in ``--out``, resumes where they stopped (same results as one sitting):

  python scripts/paper_experiment.py --settings 2_coplanar --n 10000 --pause-after 480   # repeat until exit 0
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

from _common import (add_trial_arguments, checkpoint_path, exit_if_paused, finished_earlier, machine,  # noqa: E402
                     part_path, part_states, pause_budget, replace_section, saved_parts, trial_settings)

START, END = "<!-- paper-experiment:start -->", "<!-- paper-experiment:end -->"

#: What the paper reports (Sec. V-C, VI; Fig. 4 is read off qualitatively).
PAPER = {
    "2_coplanar": "all three margins good and about equal; capjax slightly better",
    "2_non_coplanar": "capjax clearly best; CP support polygon better than CP convex hull; "
                      "about 90% detection at 8% false alarm for capjax with 2 contacts (Sec. VI)",
    "3_contacts": "CP convex hull very poor; capjax better than CP support polygon",
    "4_contacts": "CP convex hull very poor; capjax better than CP support polygon; capjax worse than with 2-3 contacts",
}


def parse(argv=None):
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  p.add_argument("--settings", nargs="*", default=None, help="subset of 2_coplanar 2_non_coplanar 3_contacts 4_contacts")
  add_trial_arguments(p, ROOT / "out" / "paper", 250, "control steps per device call")
  p.add_argument("--variants", type=int, default=3, help="how many of the 3 controller variants to try")
  p.add_argument("--n-sub", type=int, default=10, help="independent sub-samples for the AUC spread")
  p.add_argument("--deadline", type=float, default=None,
                 help="seconds after which no further setting is started (the report covers those done)")
  return p.parse_args(argv)


def fmt_pct(x):
  return f"{100 * x:.1f}%"


def report(summaries, args, seconds, command) -> str:
  lines = [START, "", "## The paper's experiment: ROC curves for 2, 3 and 4 contacts (Sec. V, Fig. 4)", ""]
  if args.merge:
    devices = sorted({d.strip() for s in summaries for d in s["device"].split(",")})
    ran = (f"Merged by `{command}` from parts run separately (disjoint states; `--start`) on "
           f"{', '.join(devices)}; controller time {sum(s['seconds_controller'] for s in summaries) / 60:.1f} min "
           "in all.")
  else:
    ran = f"Run: `{command}` on {machine()}, {seconds / 60:.1f} min in all."
  lines += [ran,
            "States per setting are pushed random configurations (Sec. V-B, `capjax.balance.sampling`); the ground",
            "truth is the best of the three balance controllers of App. D / Sec. V-A (`capjax.balance`): a fall is an",
            f"infeasible QP, a contact point 10 cm off, or no recovery (`||v|| < 0.01`) within {args.max_time:g} s.",
            "AUCs are with falls as positives; rates are at margin 0 (the paper's stars); the spread is the range",
            f"of AUCs over {args.n_sub} disjoint sub-samples (App. E).", ""]
  lines += ["| setting | states | falls | margin | AUC | AUC spread (sub-samples) | detection at 0 | false alarm at 0 |",
            "|---|---|---|---|---|---|---|---|"]
  for s in summaries:
    for k, p in s["predictors"].items():
      sub = p["auc_subsamples"]
      spread = f"{min(sub):.3f}-{max(sub):.3f} (n={p['subsample_size']})" if sub else "-"
      lines.append(f"| {s['setting']} | {s['states']} | {s['falls']} | {k} | {p['auc']:.3f} | {spread} | "
                   f"{fmt_pct(p['detection_at_0'])} | {fmt_pct(p['false_alarm_at_0'])} |")
  lines += ["", "Ground truth per setting (outcome of the last controller tried; recoveries per variant):", ""]
  for s in summaries:
    runs = "; ".join(f"{v['variant']}: {v['trials']} trials, {v['steps']} steps, "
                     f"{v['mean_qp_iterations']:.0f} QP solver iterations/step, {v['qp_unsolved_steps']} capped QPs"
                     for v in s["variant_runs"])
    lines.append(f"- **{s['setting']}** ({s['scene']}): {s['outcomes']}; recovered by {s['recovered_by_variant']}. "
                 f"{runs}. Controller {s['seconds_controller']:.0f} s (all variants in one batch), "
                 f"labelling {s['seconds_predict']:.1f} s.")
  lines += ["", "What the paper found, per setting:", ""]
  for s in summaries:
    lines.append(f"- {s['setting']}: {PAPER[s['setting']]}. Figure: `figures/paper_roc_{s['setting']}.png`.")
  lines += ["", END]
  return "\n".join(lines)


def _run_part(setting, args, sim_settings, variants, t_start):
  from capjax.balance import experiment as ex
  states = part_states(setting, ex.SETTINGS[setting], args)
  r = ex.run_setting(setting, states, sim_settings, variants,
                     progress=lambda msg: print(f"[{setting}] {msg}", flush=True), slots=args.slots,
                     checkpoint=checkpoint_path(args.out, setting, args.start),
                     pause_after=pause_budget(args, t_start))
  ex.save_result(r, part_path(args.out, setting, args.start))
  return r


def main(argv=None):
  args = parse(argv)
  import jax
  if not args.float32:
    jax.config.update("jax_enable_x64", True)
  from capjax.balance import experiment as ex
  from capjax.balance import simulate as sim
  from capjax.balance.controller import VARIANTS

  settings = args.settings or list(ex.SETTINGS)
  sim_settings = trial_settings(args)
  args.out.mkdir(parents=True, exist_ok=True)
  t_all = time.perf_counter()
  summaries = []
  paused = None
  for setting in settings:
    if paused:
      print(f"[{setting}] not started: {paused} paused", flush=True)
      continue
    if args.merge:
      paths = saved_parts([args.out, *args.parts], setting)
      if not paths:
        print(f"[{setting}] no saved parts", flush=True)
        continue
      r = ex.merge_results([ex.load_result(p) for p in paths])
      print(f"[{setting}] merged {len(paths)} parts: {r.fell.shape[0]} states", flush=True)
    elif args.deadline is not None and time.perf_counter() - t_all > args.deadline:
      print(f"[{setting}] skipped: past the deadline of {args.deadline:g} s", flush=True)
      continue
    elif finished_earlier(args, setting):
      r = ex.load_result(part_path(args.out, setting, args.start))
      print(f"[{setting}] finished in an earlier call: loaded {part_path(args.out, setting, args.start)}", flush=True)
    else:
      try:
        r = _run_part(setting, args, sim_settings, VARIANTS[:args.variants], t_all)
      except sim.Paused as e:
        print(f"[{setting}] {e}", flush=True)
        paused = setting
        continue
    s = ex.summarize(r, args.n_sub)
    summaries.append(s)
    ex.plot_setting(r, args.out / f"paper_roc_{setting}.png", args.n_sub)
    if args.docs:
      ex.plot_setting(r, ROOT / "docs" / "figures" / f"paper_roc_{setting}.png", args.n_sub)
    print(json.dumps({k: v for k, v in s.items() if k != "variant_runs"}, indent=1), flush=True)
    (args.out / "summary.json").write_text(json.dumps(summaries, indent=1))
  seconds = time.perf_counter() - t_all
  command = "python scripts/paper_experiment.py " + " ".join(sys.argv[1:] if argv is None else argv)
  text = report(summaries, args, seconds, command)
  (args.out / "summary.json").write_text(json.dumps(summaries, indent=1))
  (args.out / "report.md").write_text(text + "\n")
  if args.docs and not paused:  # never a half-run section in the docs
    replace_section(ROOT / "docs" / "results.md", START, END, text)
  print(text)
  exit_if_paused(paused, args.out)


if __name__ == "__main__":
  main()
