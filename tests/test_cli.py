"""Tests of the ``capjax`` command line (capjax.cli) and its progress bar.

``capjax label`` runs at a tiny size with ``--batch 8`` on 20 states, so that
there are three chunks and the last one is padded; its saved outputs must be
exactly what one direct :func:`capjax.capturability` call gives on the saved
inputs. ``capjax label`` without arguments (the humanoid job) is checked for
its defaults without running, and run at a tiny size in a fresh process (where
it pins itself to one CPU core, see :mod:`capjax.mjx.experiment`).
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

import capjax
from capjax import cli
from capjax._progress import Progress

N, BATCH = 20, 8
INPUTS = ("com", "com_vel", "mass", "points", "normals", "mu", "mask")
RESULT_FIELDS = tuple(f.name for f in dataclasses.fields(capjax.Result))


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_label_matches_direct_call(tmp_path, capsys, dtype):
  # float32 also forces the progress bar, which pytest's stderr (no TTY) would hide.
  extra = ["--progress", "always"] if dtype == "float32" else []
  code = cli.main(["label", "--contacts", "2", "--n", str(N), "--batch", str(BATCH), "--out", str(tmp_path),
                   "--seed", "3", f"--{dtype}", *extra])
  assert code == 0
  captured = capsys.readouterr()
  for text in ("C3_1", "margin quantiles", "states/s", "includes compilation", "total:"):
    assert text in captured.out
  if extra:
    assert f"{N}/{N}" in captured.err and "\r" in captured.err

  d = dict(np.load(tmp_path / "labels.npz"))
  k = 8  # 2 contacts x 4 corners
  shapes = {"com": (N, 3), "com_vel": (N, 3), "mass": (N,), "points": (N, k, 3), "normals": (N, k, 3),
            "mu": (N, k), "mask": (N, k), "final_com": (N, 3), "final_com_vel": (N, 3), "status_name": (N,)}
  for key in INPUTS + RESULT_FIELDS + ("status_name",):
    assert d[key].shape == shapes.get(key, (N,)), key
  for key in INPUTS + RESULT_FIELDS:
    if d[key].dtype.kind == "f":
      assert d[key].dtype == np.dtype(dtype), key
      assert np.all(np.isfinite(d[key])), key
  valid = {int(s) for s in capjax.Status}
  assert set(d["status"].tolist()) <= valid
  assert [capjax.Status(s).name for s in d["status"]] == d["status_name"].tolist()
  assert json.loads(str(d["settings"]))["n"] == N

  readme = (tmp_path / "README.txt").read_text()
  for key in d:
    assert f"  {key}  " in readme, key
  assert "(undocumented)" not in readme

  with jax.enable_x64(dtype == "float64"):
    contacts = capjax.Contacts(points=d["points"], normals=d["normals"], mu=d["mu"], mask=d["mask"])
    direct = capjax.capturability(d["com"], d["com_vel"], contacts, d["mass"])
  for name in RESULT_FIELDS:
    ref = np.asarray(getattr(direct, name))
    assert ref.dtype == d[name].dtype, name
    if ref.dtype.kind == "f":
      # One batch of 20 vs chunks of 8: the same per-lane arithmetic, but XLA
      # may vectorize two shapes differently; allow a few ulps.
      np.testing.assert_allclose(d[name], ref, rtol=100 * np.finfo(ref.dtype).eps, atol=1e-12, err_msg=name)
    else:
      np.testing.assert_array_equal(d[name], ref, err_msg=name)
  with jax.enable_x64(dtype == "float64"):
    for region in capjax.baselines.REGIONS:
      key = f"cp_margin_{region}"
      assert d[key].dtype == np.dtype(dtype) and np.all(np.isfinite(d[key])), key
      ref = np.asarray(capjax.capture_point_margin(d["com"], d["com_vel"], contacts, region))
      np.testing.assert_allclose(d[key], ref, rtol=0, atol=1e-9 if dtype == "float64" else 1e-4, err_msg=key)


def test_label_without_baselines(tmp_path):
  assert cli.main(["label", "--n", "4", "--out", str(tmp_path), "--no-baselines"]) == 0
  assert not any(k.startswith("cp_margin") for k in np.load(tmp_path / "labels.npz"))


def test_compile_cache_option(monkeypatch):
  """``--compile-cache`` defaults to $CAPJAX_COMPILE_CACHE, else off; ``none`` changes nothing."""
  parse = lambda *a: cli.build_parser().parse_args(["label", "--n", "4", "--out", "o", *a]).compile_cache
  monkeypatch.setenv(cli.COMPILE_CACHE_ENV, "/somewhere")
  assert parse() == "/somewhere" and parse("--compile-cache", "d") == "d"
  monkeypatch.delenv(cli.COMPILE_CACHE_ENV)
  assert parse() == "none"
  before = jax.config.jax_compilation_cache_dir
  assert cli.use_compile_cache("none") is None and cli.use_compile_cache(None) is None
  assert jax.config.jax_compilation_cache_dir == before


@pytest.mark.slow
def test_compile_cache_is_written_and_reused(tmp_path):
  """Two fresh processes with one ``--compile-cache``: the first writes it, the second's labels are the same."""
  cache = tmp_path / "cache"
  def label(out):
    cmd = [sys.executable, "-m", "capjax.cli", "label", "--contacts", "3", "--n", "40", "--batch", "32",
           "--no-baselines", "--out", str(tmp_path / out), "--compile-cache", str(cache)]
    # Every program cached, however fast it compiled: a second run that compiled anything would add an entry.
    env = {**os.environ, "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return dict(np.load(tmp_path / out / "labels.npz"))
  first = label("a")
  entries = sorted(p.name for p in cache.iterdir())
  assert entries, "nothing was cached"
  second = label("b")
  assert sorted(p.name for p in cache.iterdir()) == entries  # the same programs: loaded, not compiled anew
  for key in RESULT_FIELDS:
    np.testing.assert_array_equal(first[key], second[key], err_msg=key)


@pytest.mark.parametrize("argv", [
    ["label", "--n", "0", "--out", "x"],
    ["label", "--n", "ten", "--out", "x"],
    ["label", "--n", "5", "--out", "x", "--batch", "0"],
    ["label", "--n", "5", "--out", "x", "--contacts", "5"],
    ["label", "--n", "5", "--out", "x", "--mu", "-1"],
    ["label", "--n", "5", "--out", "x", "--float32", "--float64"],
    ["label", "--n", "5"],
    ["label", "--contacts", "3"],
    [],
    ["label", "--scene", "moon"],
    ["label", "--rollouts", "0"],
    ["label", "--duration", "0"],
    ["label", "--push-max", "-1"],
    ["label", "--push-min", "2", "--push-max", "1"],
    ["label", "--scene", "flat", "--n", "5", "--out", "x"],
    ["label", "--rollouts", "5", "--contacts", "2"],
    ["label", "--no-plots", "--n", "5", "--out", "x"],
])
def test_bad_arguments_are_argparse_errors(argv, capsys):
  with pytest.raises(SystemExit) as exc:
    cli.main(argv)
  assert exc.value.code == 2
  assert "error:" in capsys.readouterr().err


def test_progress_line_and_tty_rule():
  t = [0.0]
  out = io.StringIO()
  with Progress(100, "label", unit="states", stream=out, enabled=True, min_interval=0.0, clock=lambda: t[0]) as bar:
    t[0] = 5.0  # the first update (e.g. including a compilation) takes long ...
    bar.update(10)
    t[0] = 6.0  # ... the next 40 states take 1 s: the rate and ETA follow them
    bar.update(40)
    assert "50/100" in bar.line() and "50.0%" in bar.line() and "40.0 states/s" in bar.line()
    assert "ETA 0:00:01" in bar.line()
  text = out.getvalue()
  assert text.startswith("\r") and text.endswith("\n")
  never = io.StringIO()
  with Progress(3, stream=never, enabled=False) as bar:
    bar.update(3)
  assert never.getvalue() == ""


def test_progress_without_a_terminal_writes_lines():
  t = [0.0]
  log = io.StringIO()  # StringIO is no TTY: whole lines, at most one per line_interval, and the last
  with Progress(100, "label", unit="states", stream=log, line_interval=1.0, clock=lambda: t[0]) as bar:
    for step in range(10):
      t[0] = 0.5 * (step + 1)
      bar.update(10)
  lines = log.getvalue().splitlines()
  assert "\r" not in log.getvalue() and log.getvalue().endswith("\n")
  assert lines[0].startswith("label  10/100") and lines[-1].startswith("label 100/100") and "in 0:00:05" in lines[-1]
  assert len(lines) == 6  # t = 0.5 (the first), 1.5, 2.5, 3.5, 4.5 and the last, 5.0


def test_label_without_arguments_is_the_humanoid_job():
  parser = cli.build_parser()
  args = cli.resolve_label_job(parser.parse_args(["label"]), parser)
  assert args.job == "humanoid" and args.func is cli._label
  assert (args.scene, args.rollouts, args.out, args.batch) == ("flat", 300, Path("out"), 100)
  assert (args.push_min, args.push_max, args.duration, args.record_every) == (0.0, 1.5, 1.5, 5)
  assert args.baselines and args.plots and not args.all_cpus and args.dtype == "float64"
  args = cli.resolve_label_job(parser.parse_args(["label", "--scene", "two_hands", "--rollouts", "7",
                                                  "--push-max", "0.8", "--duration", "0.5", "--out", "o"]), parser)
  assert (args.job, args.scene, args.rollouts, args.push_max, args.duration, args.out) == (
      "humanoid", "two_hands", 7, 0.8, 0.5, Path("o"))
  # any random-state option selects the random-states job, with its old defaults
  args = cli.resolve_label_job(parser.parse_args(["label", "--n", "4", "--out", "o"]), parser)
  assert (args.job, args.contacts, args.coplanar, args.mu, args.batch) == ("random", 2, False, 0.5, 10000)
  assert cli.HUMANOID_SCENES == ("flat", "tilted", "wall_hand", "two_hands")


@pytest.mark.slow
def test_label_humanoid_tiny(tmp_path):
  """``capjax label`` on 4 pushes of 0.3 s (2 batches): files, shapes, summary."""
  cmd = [sys.executable, "-m", "capjax.cli", "label", "--rollouts", "4", "--duration", "0.3", "--batch", "2",
         "--push-min", "0.3", "--out", str(tmp_path)]
  for attempt in range(2):  # a hang (see capjax.mjx.experiment) is killed and run again once
    try:
      proc = subprocess.run(cmd, capture_output=True, text=True, timeout=480)
      break
    except subprocess.TimeoutExpired:
      if attempt:
        raise
  assert proc.returncode == 0, proc.stdout + proc.stderr
  for text in ("scene flat: 4 rollouts", "t=0 margin", "AUC", "speed margin", "lead time", "height heuristic",
               "env-steps/s"):
    assert text in proc.stdout, text
  for name in ("labels.npz", "README.txt", "summary.json", "summary.txt", "margin_over_time.png"):
    assert (tmp_path / name).stat().st_size > 0, name
  d = dict(np.load(tmp_path / "labels.npz"))
  n, t = 4, 30
  assert d["margin"].shape == d["cp_margin_support_polygon"].shape == (n, t) and d["fell"].shape == (n,)
  assert d["time"].shape == (t,) and d["points"].shape == (n, t, 12, 3) and d["margin"].dtype == np.float64
  assert np.all(np.isfinite(d["margin"])) and np.all(d["push_speed"] >= 0.3 - 1e-9)
  # the speed margin at the push: the engine's label as its sign
  assert d["speed_margin"].shape == (n,) and np.all((d["speed_margin"] >= 0) == d["capturable"][:, 0])
  readme = (tmp_path / "README.txt").read_text()
  assert "(undocumented)" not in readme and all(f"  {k}  " in readme for k in d)
  summary = json.loads((tmp_path / "summary.json").read_text())
  assert summary["command"].startswith("capjax label --rollouts 4")
  assert summary["n_rollouts"] == n and summary["settings"]["scene"] == "flat"
  assert summary["timing"]["n_batches"] == 2
