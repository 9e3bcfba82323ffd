"""``capjax label``'s labelling rate on one CPU core against all of them, in one run, and the labels compared.

  python scripts/bench_cores.py --n 100000 --contacts 2

Runs ``capjax label --contacts K --n N`` twice in fresh processes: once with
one CPU device (``XLA_FLAGS=--xla_force_host_platform_device_count=1``), once
as shipped (one device per core, :func:`capjax.configure_cpu`), and prints the
states/s each reports for its compiled chunks, the ratio, and whether the two
``labels.npz`` hold bitwise the same outputs.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

from _common import cpu_model  # noqa: E402

OUTPUTS = ("capturable", "margin", "status", "alpha_end", "dalpha_end", "stop_time", "s_min", "s_max", "n_pivots")


def run(n: int, contacts: int, out: Path, devices) -> float:
  env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
  if devices is not None:
    env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={devices}"
  cmd = [sys.executable, "-m", "capjax.cli", "label", "--contacts", str(contacts), "--n", str(n), "--out", str(out),
         "--no-baselines", "--progress", "never"]
  text = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True).stdout
  print(text.split("\n\n")[-1].strip(), flush=True)
  return float(re.search(r"labelling: ([\d,]+) states/s", text).group(1).replace(",", ""))


def main(argv=None):
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  p.add_argument("--n", type=int, default=100_000)
  p.add_argument("--contacts", type=int, default=2)
  args = p.parse_args(argv)
  print(f"{cpu_model()}, os.cpu_count() = {os.cpu_count()}; capjax label --contacts {args.contacts} --n {args.n}")
  with tempfile.TemporaryDirectory() as d:
    one = run(args.n, args.contacts, Path(d) / "one", 1)
    every = run(args.n, args.contacts, Path(d) / "all", None)
    a, b = np.load(Path(d) / "one" / "labels.npz"), np.load(Path(d) / "all" / "labels.npz")
    same = all(np.array_equal(a[k], b[k], equal_nan=True) for k in a.files if k in OUTPUTS)
  print(f"one core: {one:,.0f} states/s; all {os.cpu_count()} cores: {every:,.0f} states/s ({every / one:.2f}x); "
        f"labels bitwise the same: {same}")


if __name__ == "__main__":
  main()
