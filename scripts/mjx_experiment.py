#!/usr/bin/env python
"""The push-recovery experiment on all four humanoid scenes; writes ``docs/results.md`` and its figures.

For every scene of :data:`capjax.mjx.SCENES` it runs
:func:`capjax.mjx.experiment.run_experiment` (``--rollouts`` pushes, CoM speed
uniform in ``[--push-min, --push-max]``, ``--duration`` s simulated, one state
in ``--record-every`` steps labelled by capjax and both capture-point margins),
keeps the labelled dataset and per-scene plots under ``--data``
(``out/mjx_experiment/<scene>/``, not in git), then measures throughput
(:func:`capjax.mjx.experiment.measure_throughput`: controlled ``mjx.step`` alone
vs the rollout vs the labelling, at ``--batch``), and writes ``--doc``
(default ``docs/results.md``) with the tables and ``--figures``
(``docs/figures/``) with the 4-scene ROC, lead-time and margin-over-time plots.

Each scene, and each throughput measurement, runs in its own worker process
pinned to one CPU core (see :mod:`capjax.mjx.experiment` for the XLA:CPU hang
that this avoids), ``--workers`` at a time on different cores; a worker that
runs past ``--timeout`` is killed and run once more.

  python scripts/mjx_experiment.py                       # 4 scenes x 1000 rollouts, ~15-25 min on 2 cores
  python scripts/mjx_experiment.py --rollouts 40 --duration 0.3 --doc /tmp/r.md --figures /tmp/fig --data /tmp/d
  python scripts/mjx_experiment.py --report-only          # re-render the page from out/mjx_experiment
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import shlex
import subprocess
import sys
import time
from pathlib import Path
from typing import Dict, List, Optional

from _common import cpu_model, replace_section  # noqa: E402  (scripts/ is on sys.path when run as a script)

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

SCENES = ("flat", "tilted", "wall_hand", "two_hands")
#: Rough cost of one rollout step per scene (measured: box collisions of the tilted blocks and
#: the hand contacts cost more); the most expensive scenes start first.
COST = {"tilted": 1.8, "two_hands": 1.8, "wall_hand": 1.3, "flat": 1.0}
CONTACTS = {"flat": "2 feet, coplanar", "tilted": "2 feet, non-coplanar", "wall_hand": "2 feet + 1 hand",
            "two_hands": "2 feet + 2 hands"}


def log(msg: str) -> None:
  print(f"[{datetime.datetime.now():%H:%M:%S}] {msg}", file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------
# Workers (one process each, pinned to one core)
# ---------------------------------------------------------------------------
def worker_experiment(args) -> None:
  from capjax.mjx import experiment
  experiment.pin_to_one_cpu(args.cpu)
  import jax
  jax.config.update("jax_enable_x64", True)
  exp = experiment.run_experiment(args.worker_scene, args.rollouts, (args.push_min, args.push_max), args.duration,
                                  args.seed, record_every=args.record_every, batch=args.batch, baselines="all")
  experiment.add_speed_margin(exp)  # capjax.speed_margin at each push: a fourth predictor of the tables
  out = Path(args.data) / args.worker_scene
  experiment.write_outputs(exp, out, command=args.command)
  print(experiment.summary_text(exp.summary), flush=True)


def worker_throughput(args) -> None:
  from capjax.mjx import experiment
  experiment.pin_to_one_cpu(args.cpu)
  import jax
  jax.config.update("jax_enable_x64", True)
  r = experiment.measure_throughput(args.worker_scene, batch=args.batch, n_steps=args.throughput_steps,
                                    record_every=args.record_every, push_max=args.push_max, seed=args.seed,
                                    repeats=2)
  out = Path(args.data) / args.worker_scene
  out.mkdir(parents=True, exist_ok=True)
  (out / "throughput.json").write_text(json.dumps(r, indent=2) + "\n")
  print(json.dumps(r), flush=True)


# ---------------------------------------------------------------------------
# The parent: schedule workers, then write the report
# ---------------------------------------------------------------------------
def run_pool(jobs: List[tuple], args) -> Dict[str, float]:
  """Runs ``(kind, scene)`` jobs in worker processes, ``args.workers`` at a time; returns seconds per job."""
  ncpu = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
  cpus = sorted(os.sched_getaffinity(0))[:max(1, min(args.workers, ncpu))] if hasattr(os, "sched_getaffinity") \
      else [None]
  pending = list(jobs)
  running = {}  # cpu -> (job, Popen, t0, tries, log file)
  seconds = {}
  while pending or running:
    for cpu in cpus:
      if cpu not in running and pending:
        job = pending.pop(0)
        tries = 0
        running[cpu] = _start(job, cpu, tries, args)
    time.sleep(2.0)
    for cpu, (job, proc, t0, tries, logf) in list(running.items()):
      rc = proc.poll()
      elapsed = time.perf_counter() - t0
      if rc is None and elapsed < args.timeout:
        continue
      if rc is None:
        proc.kill()
        proc.wait()
        log(f"{job} on cpu {cpu}: no result after {elapsed:.0f} s, killed (see {logf})")
        rc = -9
      logf_text = Path(logf).read_text() if Path(logf).exists() else ""
      if rc == 0:
        seconds[f"{job[0]}:{job[1]}"] = elapsed
        log(f"{job} on cpu {cpu}: done in {elapsed:.0f} s")
        del running[cpu]
      elif tries < 1:
        log(f"{job} on cpu {cpu}: exit {rc}, retrying; last output:\n{logf_text[-2000:]}")
        running[cpu] = _start(job, cpu, tries + 1, args)
      else:
        raise SystemExit(f"{job} failed twice (exit {rc}); last output:\n{logf_text[-4000:]}")
  return seconds


def _start(job, cpu, tries, args):
  kind, scene = job
  logf = Path(args.data) / f"{kind}_{scene}.log"
  logf.parent.mkdir(parents=True, exist_ok=True)
  cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", kind, "--worker-scene", scene,
         "--cpu", str(cpu), "--rollouts", str(args.rollouts), "--push-min", str(args.push_min),
         "--push-max", str(args.push_max), "--duration", str(args.duration), "--record-every",
         str(args.record_every), "--batch", str(args.batch), "--seed", str(args.seed), "--data", str(args.data),
         "--throughput-steps", str(args.throughput_steps), "--command", args.command]
  log(f"start {kind} {scene} on cpu {cpu}" + (" (retry)" if tries else ""))
  f = open(logf, "w")
  proc = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, cwd=REPO)
  return (job, proc, time.perf_counter(), tries, str(logf))


def revision() -> str:
  try:
    rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True,
                         timeout=10).stdout.strip()
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=REPO, capture_output=True,
                           text=True, timeout=10).stdout.strip()
    return f"{rev}{' + uncommitted changes' if dirty else ''}" if rev else "unknown"
  except (OSError, subprocess.SubprocessError):
    return "unknown"


def versions() -> str:
  from importlib.metadata import version
  out = []
  for pkg in ("jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy"):
    try:
      out.append(f"{pkg} {version(pkg)}")
    except Exception:
      pass
  return ", ".join(out) + f", python {platform.python_version()}"


def _shown(path) -> str:
  """``path`` relative to the repository when it lies inside it."""
  p = Path(path).resolve()
  return str(p.relative_to(REPO)) if p.is_relative_to(REPO) else str(p)


def f3(x, spec=".3f") -> str:
  return "-" if x is None else format(x, spec)


#: CoM-drop thresholds [m] of the height heuristic shown in the report.
HEIGHT_DROPS = (0.02, 0.05, 0.10)


def extra_statistics(data: Path, scenes) -> Dict[str, dict]:
  """Per scene, from the saved dataset: the height heuristic at :data:`HEIGHT_DROPS`, falls by t=0 status."""
  import numpy as np
  from capjax.mjx import experiment
  from capjax.types import Status
  med = lambda x: float(np.median(x)) if x.size else None
  out = {}
  for sc in scenes:
    a = dict(np.load(data / sc / "labels.npz"))
    fell, cap = a["fell"], a["capturable_at_push"]
    height = []
    for d in HEIGHT_DROPS:
      x = experiment.height_lead_times(a, d)
      height.append((float(np.median(x)) if x.size else float("nan"), float(np.mean(x > 0)) if x.size else 0.0))
    st0 = a["status"][:, 0]
    by = {Status(int(c)).name: (int(np.sum(st0 == c)), float(fell[st0 == c].mean())) for c in np.unique(st0)}
    missed = fell & cap
    # a warning that holds from the push to the fall has lead time = fall time
    from_push = float(np.mean(np.isclose(a["lead_time"][fell], a["fall_time"][fell]))) if fell.any() else None
    out[sc] = {"height": height, "by_status": by, "missed": int(missed.sum()), "warned_from_push": from_push,
               "missed_speed": med(a["push_speed"][missed]), "missed_fall_time": med(a["fall_time"][missed]),
               "caught_speed": med(a["push_speed"][fell & ~cap])}
  return out


def combined_figures(data: Path, figures: Path, scenes) -> List[Path]:
  """4-panel figures from the saved datasets: ROC of the t=0 margins, lead times, margins over time."""
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  import numpy as np
  from capjax.mjx import experiment
  figures.mkdir(parents=True, exist_ok=True)
  arrays = {s: dict(np.load(data / s / "labels.npz")) for s in scenes}
  out = []
  for name, draw in (("roc_t0.png", lambda a, ax, s: experiment.plot_roc_t0(a, ax, title=f"{s} ({CONTACTS[s]})")),
                     ("lead_time_hist.png", lambda a, ax, s: experiment.plot_lead_times(a, ax, title=s)),
                     ("margin_over_time.png", lambda a, ax, s: experiment.plot_margins(a, ax, title=s))):
    n = len(scenes)
    cols = 2 if n > 1 else 1
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(6.0 * cols, 4.6 * rows), squeeze=False)
    for ax, s in zip(axes.flat, scenes):
      fell = arrays[s]["fell"]
      if name == "roc_t0.png" and not 0 < fell.sum() < fell.size:
        ax.set_title(f"{s}: no ROC (one class only)")
        continue
      if name == "lead_time_hist.png" and not fell.any():
        ax.set_title(f"{s}: no falls")
        continue
      draw(arrays[s], ax, s)
    for ax in list(axes.flat)[n:]:
      ax.axis("off")
    fig.tight_layout()
    fig.savefig(figures / name, dpi=90)
    plt.close(fig)
    out.append(figures / name)
  return out


#: The markers of this script's section of ``--doc``.
START, END = "<!-- mjx-experiment:start -->", "<!-- mjx-experiment:end -->"


def write_report(args, summaries: Dict[str, dict], throughput: Dict[str, dict], run: dict,
                 figures: List[Path], extra: Dict[str, dict]) -> str:
  doc = Path(args.doc)
  rel = lambda p: os.path.relpath(p, doc.parent)
  st = next(iter(summaries.values()))["settings"]
  seconds = run["seconds"]
  produced = f"Produced by `{run['command']}` on {run['started']} UTC (wall time {run['wall'] / 60:.1f} min)"
  if args.report_only:
    produced += f"; this page re-rendered from its saved data by `{args.command}`"
  lines = [
      START,
      "",
      "# Push-recovery experiment: capjax vs the capture-point margins on the MJX humanoid",
      "",
      produced + ".",
      "This is the paper's Section V-B/V-C experiment (Fig. 4) on the built-in 58 kg humanoid instead of HRP-2,",
      "with a PD posture controller instead of the paper's inverse-dynamics QP.",
      "",
      "| machine | |",
      "| --- | --- |",
      f"| CPU | {run['cpu']} |",
      f"| cores | os.cpu_count() = {run['cpu_count']}, shared with other jobs; {run['workers']} worker processes, "
      "each pinned to one core |",
      f"| load average at start / end (1, 5, 15 min) | {run['load_start']} / {run['load_end']} |",
      f"| software | {run['versions']} |",
      f"| capjax revision | {run['revision']} |",
      "| backend, dtype | XLA:CPU, float64 (simulation and labelling) |",
      "",
      "## Method",
      "",
      f"- **Pushes**: {st['n_rollouts']} per scene from the scene's standing keyframe: a random generalized velocity "
      "in the null space of the contact points' Jacobian (the contacts do not move), scaled to a CoM speed uniform "
      f"in [{st['push_range'][0]:g}, {st['push_range'][1]:g}] m/s, then shrunk where a joint would exceed its velocity "
      f"limit, a push shrunk below the smallest speed being redrawn in a new direction (seed {st['seed']}; "
      "`capjax.mjx.rollout.sample_pushes`).",
      f"- **Simulation**: MJX, 2 ms steps, {st['duration']:g} s after the push, joint PD to the start posture plus "
      "bias compensation, clipped to the torque limits (`capjax.mjx.rollout.pd_controller`).",
      f"- **Labels**: one state every {st['record_every']} steps ({2 * st['record_every']} ms; "
      "the fall time is known to that stride) is turned into a centroidal state (CoM, CoM velocity, the active "
      f"contacts, up to {st['max_contacts']} points) and judged by `capjax.capturability` and by both "
      "capture-point margins (`capjax.capture_point_margin`, convex hull and support polygon), all from the same "
      "state.",
      f"- **Outcome** (`capjax.mjx.rollout.label_rollout`): fell if at some record a contact point of the start has "
      f"slid more than {100 * st['slide_limit']:g} cm (the paper's criterion), or the pelvis is below "
      f"{st['min_base_height']:g} m, or the state is not finite. The paper's other criterion, its controller's QP "
      "turning infeasible, has no counterpart for a PD controller; the pelvis height stands in for it. Non-falls "
      f"are not required to have stopped; the table counts those that did (`settled`: ||qvel|| < "
      f"{st['settle_speed']:g} at the end, the paper's stop test).",
      "- **AUC**: area under the ROC curve of each margin at the push (t = 0) as a predictor of the fall (fall "
      "predicted where margin <= threshold; `capjax.metrics`). `FA@0` / `DR@0`: false-alarm and detection rates at "
      "threshold 0 (the paper's stars).",
      "- **Lead time** of a fallen rollout: how long before the fall the predictor's warning started and then held "
      "at every record up to the fall (0 if it was not warning at the fall). capjax warns where the state is not "
      f"capturable; the height heuristic where the CoM is more than {100 * st['height_drop']:g} cm below its start; "
      "a capture-point margin where it is <= 0.",
      "",
      "## Results",
      "",
      "| scene | contacts | rollouts | fell | AUC capjax | AUC CP hull | AUC CP support | AUC speed margin "
      "| median lead capjax [s] | median lead height [s] |",
      "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
  ]
  for s, sm in summaries.items():
    p, l = sm["predictors"], sm["lead_time"]
    lines.append(f"| {s} | {CONTACTS[s]} | {sm['n_rollouts']} | {100 * sm['fall_rate']:.1f}% | "
                 f"{f3(p['capjax']['auc'])} | {f3(p.get('cp_convex_hull', {}).get('auc'))} | "
                 f"{f3(p.get('cp_support_polygon', {}).get('auc'))} | {f3(p.get('speed_margin', {}).get('auc'))} | "
                 f"{f3(l['capjax']['median'], '.2f')} | "
                 f"{f3(l['height']['median'], '.2f')} |")
  lines += ["", "Rates at threshold 0 (false alarm FA, detection DR) and lead times of every predictor "
            "(median / mean [s], share of falls warned before they happened):", "",
            "| scene | capjax FA@0 / DR@0 | CP hull FA@0 / DR@0 | CP support FA@0 / DR@0 | lead capjax | lead height "
            "| lead CP hull | lead CP support |",
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
  for s, sm in summaries.items():
    p, l = sm["predictors"], sm["lead_time"]
    rate = lambda k: (f"{f3(p[k]['false_alarm_at_0'], '.2f')} / {f3(p[k]['detection_at_0'], '.2f')}"
                      if k in p else "-")
    lead = lambda k: (f"{f3(l[k]['median'], '.2f')} / {f3(l[k]['mean'], '.2f')} / "
                      f"{f3(None if l[k]['warned_share'] is None else 100 * l[k]['warned_share'], '.0f')}%"
                      if k in l else "-")
    lines.append(f"| {s} | {rate('capjax')} | {rate('cp_convex_hull')} | {rate('cp_support_polygon')} | "
                 f"{lead('capjax')} | {lead('height')} | {lead('cp_convex_hull')} | {lead('cp_support_polygon')} |")
  lines += ["", "Outcomes: fall causes at the fall record (a fall may have both), median fall time, non-falls "
            "settled at the end, capjax's verdict at the push:", "",
            "| scene | falls: slide / pelvis / diverged | median fall time [s] | settled | capturable at push "
            "| statuses at push |", "| --- | --- | ---: | ---: | ---: | --- |"]
  for s, sm in summaries.items():
    c = sm["fall_causes"]
    status = ", ".join(f"{k} {v}" for k, v in sm["status_at_push"].items())
    lines.append(f"| {s} | {c['slide']} / {c['base_height']} / {c['diverged']} | "
                 f"{f3(sm['median_fall_time'], '.2f')} | {sm['n_settled']} | "
                 f"{100 * sm['capturable_at_push']:.1f}% | {status} |")
  lines += ["", "The height heuristic at other thresholds (median lead time [s] / share of falls warned; computed "
            "from the saved CoM heights with the same rule, `capjax.mjx.experiment.height_lead_times`):", "",
            "| scene | " + " | ".join(f"CoM drop {100 * d:g} cm" for d in HEIGHT_DROPS) + " |",
            "| --- |" + " ---: |" * len(HEIGHT_DROPS)]
  for sc, e in extra.items():
    lines.append(f"| {sc} | " + " | ".join(f"{m:.2f} / {100 * w:.0f}%" for m, w in e["height"]) + " |")
  lines += ["", "Where capjax's t=0 verdict goes wrong: the fall rate among the rollouts of each capjax status at "
            "the push (count, share fallen), and the missed falls (capturable at the push, fell anyway):", "",
            "| scene | by status at push | missed falls | their median push speed / fall time | "
            "median push speed of the caught falls |", "| --- | --- | ---: | ---: | ---: |"]
  for sc, e in extra.items():
    by = ", ".join(f"{k} {n} ({100 * r:.0f}%)" for k, (n, r) in e["by_status"].items())
    lines.append(f"| {sc} | {by} | {e['missed']} | {f3(e['missed_speed'], '.2f')} m/s / "
                 f"{f3(e['missed_fall_time'], '.2f')} s | {f3(e['caught_speed'], '.2f')} m/s |")
  diffs = []
  for sc, sm in summaries.items():
    p = sm["predictors"]
    cps = [p[k]["auc"] for k in ("cp_convex_hull", "cp_support_polygon") if k in p and p[k]["auc"] is not None]
    if p["capjax"]["auc"] is not None and cps:
      diffs.append(f"{sc} {p['capjax']['auc'] - max(cps):+.3f}")
  signs = [float(d.split()[-1]) for d in diffs]
  if signs and all(x < 0 for x in signs):
    verdict = ("On this robot and controller a capture-point margin ranks the pushes better than capjax in every "
               "scene.")
  elif signs and all(x > 0 for x in signs):
    verdict = ("On this robot and controller capjax ranks the pushes better than both capture-point margins in "
               "every scene.")
  else:
    verdict = "On this robot and controller neither ranks the pushes better in every scene."
  from_push = ", ".join(f"{sc} {100 * e['warned_from_push']:.0f}%" for sc, e in extra.items()
                        if e["warned_from_push"] is not None)
  pct_range = lambda xs: (f"{100 * min(xs):.0f}-{100 * max(xs):.0f}%" if xs else "-")
  rates = [sm["predictors"]["capjax"] for sm in summaries.values() if sm["predictors"]["capjax"]["auc"] is not None]
  fa_range = pct_range([r["false_alarm_at_0"] for r in rates])
  dr_range = pct_range([r["detection_at_0"] for r in rates])
  c1_range = pct_range([e["by_status"]["C1"][1] for e in extra.values() if "C1" in e["by_status"]])
  c3_range = pct_range([e["by_status"]["C3_1"][1] for e in extra.values() if "C3_1" in e["by_status"]])
  h10 = ", ".join(f"{sc} {100 * e['height'][HEIGHT_DROPS.index(0.10)][1]:.0f}%" for sc, e in extra.items())
  h2 = ", ".join(f"{sc} {100 * e['height'][HEIGHT_DROPS.index(0.02)][1]:.0f}%" for sc, e in extra.items())
  lines += ["", "### Reading the results", "",
            f"- AUC of capjax's t=0 margin minus that of the better capture-point margin: {', '.join(diffs)}. "
            f"{verdict} The paper found capjax ahead with non-coplanar and multi-contact stances and about even "
            "with coplanar feet. The settings differ in ways "
            "that matter for that comparison: the ground truth is a PD posture controller, which neither "
            "regulates contact forces nor uses the hands on purpose, where the paper took the best of three "
            "inverse-dynamics controllers; and here a hand sliding 10 cm on its wall counts as a fall.",
            f"- capjax's errors at threshold 0 are mostly missed falls (false-alarm rates {fa_range}, detection "
            f"rates {dr_range}): of the pushes it calls not capturable (C1) {c1_range} fall, of those it calls "
            f"capturable (C3_1) {c3_range} fall too, at lower push speeds than the caught falls (table above). "
            "A likely reason in the hand scenes, where these missed falls come early, not verified here: capjax "
            "assumes any force inside the hands' friction cones is available, and the PD controller does not "
            "produce such forces, so a hand slips.",
            f"- Lead times: the share of falls where capjax's warning holds from the push to the fall is {from_push}; "
            "for those the lead time is the fall time, and capjax and both capture-point margins have about the "
            "same lead times. The CoM-height heuristic warns only once the CoM has dropped: with "
            f"{100 * st['height_drop']:g} cm it warned before {h10} of the falls (the contact-slide criterion "
            f"comes first), with 2 cm before {h2}.",
            ""]
  for fig in figures:
    lines += [f"![{fig.stem}]({rel(fig)})", ""]
  lines += ["## Labelling throughput vs `mjx.step` (CPU)", "",
            f"Measured by `capjax.mjx.experiment.measure_throughput` in one process per scene pinned to one core, at "
            f"batch {args.batch} rollouts of {args.throughput_steps} steps (states recorded every "
            f"{args.record_every} steps), best of 2 warm calls, compilation apart. `mjx.step` = the controlled "
            "step alone (PD controller + `mjx.step`, nothing recorded); rollout = the same with the centroidal "
            "state extracted every step (kept every stride); engine = `capjax.capturability` on the recorded "
            "states; baselines = both capture-point margins on them. `engine / step` = the engine's time per "
            "state over `mjx.step`'s time per environment and step; `label / sim` = labelling time over simulation "
            f"time when one state in {args.record_every} steps is labelled.", "",
            "| scene | mjx.step [us/env-step] | rollout [us/env-step] | engine [states/s] | engine [us/state] "
            "| engine / step | label / sim | baselines [states/s] | (label + baselines) / sim |",
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
  for s, r in throughput.items():
    lines.append(f"| {s} | {r['us_per_env_step']:.0f} | {r['rollout_us_per_env_step']:.0f} | "
                 f"{r['engine_states_per_s']:,.0f} | {r['engine_us_per_state']:.0f} | "
                 f"{r['engine_state_vs_step']:.2f} | {r['labelling_vs_simulation']:.2f} | "
                 f"{r['baselines_states_per_s']:,.0f} | {r['labelling_with_baselines_vs_simulation']:.2f} |")
  lines += ["", "Rates inside the experiment runs above (batch "
            f"{args.batch}, batches 2 and later, two scenes running at a time on the 2 cores):", "",
            "| scene | simulation [env-steps/s] | engine [states/s] | baselines [states/s] | run time [s] |",
            "| --- | ---: | ---: | ---: | ---: |"]
  for s, sm in summaries.items():
    t = sm["timing"]
    lines.append(f"| {s} | {f3(t['sim_env_steps_per_s'], ',.0f')} | {f3(t['engine_states_per_s'], ',.0f')} | "
                 f"{f3(t['baselines_states_per_s'], ',.0f')} | {seconds.get(f'experiment:{s}', float('nan')):.0f} |")
  lines += ["", "## Notes", "",
            "- States are labelled every "
            f"{2 * st['record_every']} ms, not every 2 ms step, to keep the run within about 20 minutes on 2 cores; "
            "the throughput table gives the cost of labelling every step (`engine / step`).",
            "- One CPU core per process: a multi-threaded XLA:CPU process (jax 0.10.2) running these MJX rollouts "
            "hung forever in most runs on this machine (all worker threads idle, the main thread in "
            "`block_until_ready`); pinned to one core it did not, and was no slower (see "
            "`capjax.mjx.experiment`). `capjax label` pins itself unless `--all-cpus`.",
            "- The datasets (`labels.npz` with every recorded state, its labels and the outcomes; `README.txt` "
            f"documents each key) and per-scene plots are in `{_shown(args.data)}/<scene>/`, not in git.",
            ""]
  lines += [END]
  text = "\n".join(lines)
  doc.parent.mkdir(parents=True, exist_ok=True)
  # Its own section of the page (between START and END); the other sections of docs/results.md are kept.
  replace_section(doc, START, END, text)
  return text


def main(argv: Optional[List[str]] = None) -> int:
  argv = sys.argv[1:] if argv is None else argv
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--scenes", nargs="+", choices=SCENES, default=list(SCENES))
  p.add_argument("--rollouts", type=int, default=1000)
  p.add_argument("--push-min", type=float, default=0.0)
  p.add_argument("--push-max", type=float, default=1.5)
  p.add_argument("--duration", type=float, default=1.5)
  p.add_argument("--record-every", type=int, default=5)
  p.add_argument("--batch", type=int, default=100)
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--workers", type=int, default=2, help="worker processes at a time (one core each)")
  p.add_argument("--timeout", type=float, default=3600.0, help="seconds before a worker is killed and retried")
  p.add_argument("--throughput-steps", type=int, default=250)
  p.add_argument("--no-throughput", dest="throughput", action="store_false")
  p.add_argument("--report-only", action="store_true",
                 help="re-render --doc and --figures from the data a previous run saved in --data (run.json, "
                      "per-scene summary.json, labels.npz, throughput.json)")
  p.add_argument("--data", default=str(REPO / "out" / "mjx_experiment"))
  p.add_argument("--doc", default=str(REPO / "docs" / "results.md"))
  p.add_argument("--figures", default=str(REPO / "docs" / "figures"))
  # worker mode (internal)
  p.add_argument("--worker", choices=("experiment", "throughput"), help=argparse.SUPPRESS)
  p.add_argument("--worker-scene", help=argparse.SUPPRESS)
  p.add_argument("--cpu", type=int, help=argparse.SUPPRESS)
  p.add_argument("--command", help=argparse.SUPPRESS)
  args = p.parse_args(argv)
  if args.worker == "experiment":
    worker_experiment(args)
    return 0
  if args.worker == "throughput":
    worker_throughput(args)
    return 0

  args.command = shlex.join(["python", "scripts/mjx_experiment.py", *argv])
  fmt_load = lambda: ", ".join(f"{x:.2f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "?"
  data = Path(args.data)
  scenes = [s for s in SCENES if s in args.scenes]
  if args.report_only:
    run = json.loads((data / "run.json").read_text())
  else:
    run = {"command": args.command, "load_start": fmt_load(), "cpu": cpu_model(), "cpu_count": os.cpu_count(),
           "workers": args.workers, "versions": versions(), "revision": revision(),
           "started": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M")}
    t0 = time.perf_counter()
    jobs = [("experiment", s) for s in sorted(scenes, key=lambda s: -COST[s])]
    seconds = run_pool(jobs, args)
    if args.throughput:
      seconds.update(run_pool([("throughput", s) for s in sorted(scenes, key=lambda s: -COST[s])], args))
    run.update(seconds=seconds, wall=time.perf_counter() - t0, load_end=fmt_load())
    (data / "run.json").write_text(json.dumps(run, indent=2) + "\n")
  summaries = {s: json.loads((data / s / "summary.json").read_text()) for s in scenes}
  throughput = {s: json.loads((data / s / "throughput.json").read_text()) for s in scenes
                if (data / s / "throughput.json").exists()}
  figures = combined_figures(data, Path(args.figures), scenes)
  text = write_report(args, summaries, throughput, run, figures, extra_statistics(data, scenes))
  print(text)
  log(f"wrote {args.doc} and {', '.join(map(str, figures))}")
  return 0


if __name__ == "__main__":
  sys.exit(main())
