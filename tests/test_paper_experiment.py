"""The paper's experiment (scripts/paper_experiment.py) end to end, at a tiny size on CPU."""

import importlib.util
import json
from pathlib import Path

import numpy as np

from capjax.balance import experiment as ex
from capjax.balance import simulate as sim

ROOT = Path(__file__).resolve().parents[1]


def _script():
  spec = importlib.util.spec_from_file_location("paper_experiment", ROOT / "scripts" / "paper_experiment.py")
  mod = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(mod)
  return mod


def test_experiment_runs_every_setting(tmp_path):
  out = tmp_path / "paper"
  _script().main(["--n", "3", "--max-time", "0.1", "--chunk", "50", "--variants", "2", "--qp-stages", "25:1,25:0.5",
                  "--workers", "1", "--out", str(out)])
  summaries = json.loads((out / "summary.json").read_text())
  assert [s["setting"] for s in summaries] == list(ex.SETTINGS)
  for s in summaries:
    assert s["states"] == 3 and sum(s["outcomes"].values()) == 3
    # Every trial ends: recovered, or a fall of some kind (a timeout at 0.1 s is one).
    data = np.load(out / f"{s['setting']}.npz")
    assert np.all(data["outcome"] != sim.Outcome.RUNNING)
    np.testing.assert_array_equal(data["fell"], data["solved_by"] < 0)
    for k in ex.PREDICTORS:
      assert np.all(np.isfinite(data["margin_" + k]))
    assert (out / f"paper_roc_{s['setting']}.png").stat().st_size > 1000
    # the second variant ran only on what the first did not recover
    runs = s["variant_runs"]
    assert runs[0]["trials"] == 3
    if len(runs) > 1:
      assert runs[1]["trials"] == 3 - runs[0]["outcomes"]["RECOVERED"]
  report = (out / "report.md").read_text()
  assert "paper-experiment:start" in report and "4_contacts" in report
