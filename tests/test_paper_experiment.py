"""The paper's experiment (scripts/paper_experiment.py) end to end, at a tiny size on CPU."""

import json

import numpy as np
import pytest

from capjax.balance import experiment as ex
from capjax.balance import simulate as sim
from conftest import load_script


def _script():
  return load_script("paper_experiment")


#: A setting with hand contacts (scene two_hands: both hands and both feet): 2_coplanar runs end
#: to end in test_a_paused_run_resumes_on_the_same_command, every scene's robot and keyframe in
#: test_balance.py and test_mjx.py. With 3_contacts as well this test took 549 s on the 2-core
#: EPYC, the suite's heaviest, each scene compiling its own simulation.
MULTI_CONTACT = ["4_contacts"]


def test_experiment_runs_the_multi_contact_settings(tmp_path):
  out = tmp_path / "paper"
  _script().main(["--settings", *MULTI_CONTACT, "--n", "3", "--max-time", "0.1", "--chunk", "50", "--variants", "2",
                  "--qp-stages", "25:1,25:0.5", "--workers", "1", "--out", str(out)])
  summaries = json.loads((out / "summary.json").read_text())
  assert [s["setting"] for s in summaries] == MULTI_CONTACT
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


def _fake_part(n, seed, device):
  """A :class:`SettingResult` of ``n`` made-up trials (no simulation), as a part of one long run."""
  rng = np.random.default_rng(seed)
  fell = rng.random(n) < 0.5
  solved_by = np.where(fell, -1, rng.integers(0, 2, n)).astype(np.int32)
  outcome = np.where(fell, int(sim.Outcome.INFEASIBLE), int(sim.Outcome.RECOVERED)).astype(np.int32)
  margins = {k: rng.normal(size=n) - fell for k in ex.PREDICTORS}
  recovered0 = int(np.sum(solved_by == 0))
  runs = [{"variant": "standard", "trials": n, "seconds": 1.0, "outcomes": {"RECOVERED": recovered0},
           "qp_unsolved_steps": 1, "steps": 10 * n, "mean_qp_iterations": 2.0, "max_drift": 0.1},
          {"variant": "straight_line", "trials": n - recovered0, "seconds": 1.0,
           "outcomes": {"RECOVERED": n - recovered0 - int(fell.sum())}, "qp_unsolved_steps": 0,
           "steps": 5 * n, "mean_qp_iterations": 4.0, "max_drift": 0.3}]
  return ex.SettingResult(setting="2_coplanar", scene="flat", margins=margins, fell=fell, outcome=outcome,
                          solved_by=solved_by, variant_runs=runs, seconds_predict=0.5, seconds_controller=2.0,
                          device=device)


def test_parts_merge_into_one_run(tmp_path):
  a, b = _fake_part(40, 1, "H100"), _fake_part(25, 2, "H200")
  out, more = tmp_path / "a", tmp_path / "b"
  ex.save_result(a, out / "2_coplanar.npz")
  ex.save_result(b, more / "2_coplanar_from40.npz")
  ex.save_result(_fake_part(7, 3, "x"), out / "2_coplanar_other.npz")  # not a part: ignored
  m = ex.merge_results([ex.load_result(out / "2_coplanar.npz"), ex.load_result(more / "2_coplanar_from40.npz")])
  np.testing.assert_array_equal(m.fell, np.concatenate([a.fell, b.fell]))
  np.testing.assert_array_equal(m.margins["capjax"], np.concatenate([a.margins["capjax"], b.margins["capjax"]]))
  assert [v["trials"] for v in m.variant_runs] == [65, a.variant_runs[1]["trials"] + b.variant_runs[1]["trials"]]
  assert m.variant_runs[0]["mean_qp_iterations"] == 2.0 and m.device == "H100, H200"
  _script().main(["--merge", "--settings", "2_coplanar", "--out", str(out), "--parts", str(more)])
  s = json.loads((out / "summary.json").read_text())[0]
  assert s["states"] == 65 and s["falls"] == int(a.fell.sum() + b.fell.sum())
  assert "Merged by" in (out / "report.md").read_text()


def test_a_paused_run_resumes_on_the_same_command(tmp_path, capsys):
  # --pause-after 0: the first call runs one chunk of 50 steps and pauses (exit code 3); the second resumes
  # and finishes the 100-step trials; a third finds the part finished and loads it instead of running again.
  out = tmp_path / "paper"
  argv = ["--settings", "2_coplanar", "--n", "2", "--max-time", "0.1", "--chunk", "50", "--variants", "1",
          "--qp-stages", "25:1,25:0.5", "--workers", "1", "--out", str(out), "--pause-after", "0"]
  with pytest.raises(SystemExit) as e:
    _script().main(argv)
  assert e.value.code == 3
  assert (out / "2_coplanar.checkpoint.npz").exists() and not (out / "2_coplanar.npz").exists()
  _script().main(argv)
  assert not (out / "2_coplanar.checkpoint.npz").exists()
  first = json.loads((out / "summary.json").read_text())[0]
  assert first["states"] == 2 and sum(first["outcomes"].values()) == 2
  steps = np.load(out / "2_coplanar.npz")
  capsys.readouterr()
  _script().main(argv)
  assert "finished in an earlier call" in capsys.readouterr().out
  again = json.loads((out / "summary.json").read_text())[0]
  assert again["outcomes"] == first["outcomes"] and again["variant_runs"] == first["variant_runs"]
  np.testing.assert_array_equal(np.load(out / "2_coplanar.npz")["outcome"], steps["outcome"])
