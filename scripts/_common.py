"""Helpers the scripts share: the CPU model, the machine line, a blocking timer, a docs section rewriter, run parts."""

from __future__ import annotations

import os
import platform
import re
import time
from pathlib import Path

import jax


def cpu_model() -> str:
  """The CPU's model name (``/proc/cpuinfo``), or what ``platform`` knows."""
  try:
    for line in Path("/proc/cpuinfo").read_text().splitlines():
      if line.startswith("model name"):
        return line.split(":", 1)[1].strip()
  except OSError:
    pass
  return platform.processor() or "unknown"


def machine() -> str:
  """One line naming the machine the numbers come from."""
  model = cpu_model()
  dev = ", ".join(str(d) for d in jax.devices())
  return (f"{platform.system()} {platform.machine()}, {model}, os.cpu_count() = {os.cpu_count()}, "
          f"jax {jax.__version__} on {jax.default_backend()} ({dev}), python {platform.python_version()}")


def timed(fn):
  """``(result, seconds)`` of ``fn()`` with the result ready."""
  t0 = time.perf_counter()
  out = jax.block_until_ready(fn())
  return out, time.perf_counter() - t0


def qp_stages(text: str):
  """``"0:1,50:0.25,450:0.04"`` -> ``((0, 1.0), (50, 0.25), (450, 0.04))``: QP stages of ``solve_qp_batch``."""
  return tuple((int(it), float(frac)) for it, frac in (part.split(":") for part in text.split(",")))


def add_study_args(ap, seed: int = 0) -> None:
  """``--seed`` and ``--out`` (the figure's folder), as every study script takes them."""
  ap.add_argument("--seed", type=int, default=seed)
  ap.add_argument("--out", default="docs/figures/", help="folder of the figure")


def start_study(args, argv) -> Path:
  """Creates ``args.out`` and prints the machine and the command line; returns the folder."""
  import sys
  out = Path(args.out)
  out.mkdir(parents=True, exist_ok=True)
  print(f"machine: {machine()}")
  print(f"command: {' '.join([Path(sys.argv[0]).name] + (argv if argv is not None else sys.argv[1:]))}")
  return out


def save_figure(fig, path: Path, title: str) -> Path:
  """Titles ``fig`` with ``title`` and the machine, lays it out and writes it to ``path``."""
  fig.suptitle(f"{title}; {machine().split(', jax')[0]}", fontsize=9)
  fig.tight_layout()
  fig.savefig(path, dpi=120)
  print(f"\nfigure: {path}")
  return path


def replace_section(doc: Path, start: str, end: str, text: str) -> None:
  """Puts ``text`` (which begins with ``start`` and ends with ``end``) in place of that section of ``doc``,
  or appends it where there is none."""
  old = doc.read_text() if doc.exists() else ""
  if start in old:
    new = re.sub(re.escape(start) + ".*?" + re.escape(end), lambda _: text, old, flags=re.S)
  else:
    new = old.rstrip() + "\n\n" + text + "\n"
  doc.write_text(new)


def part_path(out: Path, setting: str, start: int) -> Path:
  """Where a run's part from state ``start`` of ``setting`` is saved (``<setting>.npz`` for the first)."""
  return out / (f"{setting}.npz" if start == 0 else f"{setting}_from{start}.npz")


def saved_parts(folders, setting: str):
  """The saved parts of ``setting`` in ``folders``, by start index (a later folder's part wins)."""
  found = {}
  for folder in folders:
    for path in sorted(Path(folder).glob(f"{setting}*.npz")):
      tail = path.stem[len(setting):]
      if tail == "" or re.fullmatch(r"_from\d+", tail):
        found[int(tail[5:]) if tail else 0] = path
  return [found[k] for k in sorted(found)]
