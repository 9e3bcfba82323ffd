"""The paper's analysis (scripts/paper_analysis.py, capjax.balance.analysis) end to end, at a tiny size on CPU."""

import json

import numpy as np

import capjax
from capjax.balance import analysis as an
from capjax.balance import controller as ctl
from capjax.balance import simulate as sim
from conftest import load_script

def _script():
  return load_script("paper_analysis")


def test_analysis_runs_end_to_end(tmp_path):
  # One setting: the 3-contact scene differs only in its robot (tested by test_paper_experiment).
  out = tmp_path / "analysis"
  args = ["--settings", "2_coplanar", "--n", "4", "--max-time", "0.2", "--chunk", "20", "--qp-stages", "25:1,25:0.5",
          "--workers", "1", "--n-paths", "2", "--out", str(out), "--flywheel", "30"]
  summaries = _script().main(args)
  (s,) = json.loads((out / "summary.json").read_text())
  assert s == json.loads(json.dumps(summaries[0]))
  assert s["states"] == 4 and list(s["variants"]) == [v.name for v in ctl.ANALYSIS_VARIANTS]
  data = np.load(out / "2_coplanar.npz")
  assert np.all(np.isfinite(data["margin"]))
  for v in ctl.ANALYSIS_VARIANTS:
    outcome = data["outcome_" + v.name]
    assert outcome.shape == (4,) and np.all(outcome != sim.Outcome.RUNNING)
    assert s["variants"][v.name]["falls"] == int(np.sum(outcome != sim.Outcome.RECOVERED))
  for name in ("true_negative", "false_positive"):
    idx, paths = data["index_" + name], data["paths_" + name]
    assert paths.shape[0] == idx.size <= 2
    if idx.size:  # the paths start at the origin of the predicted frame
      np.testing.assert_allclose(paths[:, 0], 0.0, atol=1e-9)
      assert np.all((data["margin"][idx] > 0) == (name == "true_negative"))
  for kind in ("roc_whole_body", "roc_centroidal", "paths"):
    assert (out / f"analysis_{kind}_2_coplanar.png").stat().st_size > 1000
  report = (out / "report.md").read_text()
  assert "paper-analysis:2_coplanar:start" in report and "zero_angular_momentum" in report and "flywheel" in report
  # A flywheel only adds ways to stop: no capturable state loses its label
  # (C3.3 restarts aside, see test_capturability's flywheel test).
  keep = (data["margin"] > 0) & (data["status"] != capjax.Status.C3_3_CAPTURABLE)
  assert np.all(data["flywheel_30"][keep] > 0)
  # --rescore: the saved run with other flywheel bounds, without simulating again
  (s2,) = _script().main(args[:-1] + ["5", "50", "--rescore"])
  assert set(s2["flywheel"]) == {"5", "30", "50"} and s2["variants"] == s["variants"]
  again = np.load(out / "2_coplanar.npz")
  np.testing.assert_array_equal(again["flywheel_30"], data["flywheel_30"])
  assert np.all(again["flywheel_50"][keep & (again["flywheel_5"] > 0)] > 0)


def test_predicted_frame_maps_the_predicted_path_to_the_unit_segment():
  rng = np.random.default_rng(0)
  n = 200
  com0 = rng.normal(size=(n, 3))
  v = rng.normal(size=(n, 3))
  v[0] = [0.0, 2.0, 0.0]  # along world y: z falls back to world z
  dist = rng.uniform(0.01, 1.0, n)
  final = com0 + dist[:, None] * v / np.linalg.norm(v, axis=-1, keepdims=True)
  path = np.stack([com0, final, final + rng.normal(size=(n, 3))], 1)
  p = an.to_predicted_frame(path, com0, final, v)
  np.testing.assert_allclose(p[:, 0], 0.0, atol=1e-12)
  np.testing.assert_allclose(p[:, 1], np.tile([1.0, 0.0, 0.0], (n, 1)), atol=1e-9)
  # a rotation and one scale: distances scale by 1 / dist
  np.testing.assert_allclose(np.linalg.norm(p[:, 2] - p[:, 1], axis=-1),
                             np.linalg.norm(path[:, 2] - path[:, 1], axis=-1) / dist, rtol=1e-9)
  _, R, _ = an.predicted_frame(com0, final, v)
  np.testing.assert_allclose(np.einsum("nij,nkj->nik", R, R), np.tile(np.eye(3), (n, 1, 1)), atol=1e-12)
  assert np.all(np.linalg.det(R) > 0)
  # z is orthogonal to world y and points up
  assert np.all(np.abs(R[:, 2, 1]) < 1e-12) and np.all(R[:, 2, 2] >= 0)
  np.testing.assert_allclose(R[0, 2], [0.0, 0.0, 1.0], atol=1e-12)


def _fake_part(n, seed, device):
  """An :class:`AnalysisResult` of ``n`` made-up states (no simulation), as a part of one long run."""
  rng = np.random.default_rng(seed)
  outcome = {v.name: np.where(rng.random(n) < 0.5, int(sim.Outcome.RECOVERED), int(sim.Outcome.INFEASIBLE))
             .astype(np.int32) for v in ctl.ANALYSIS_VARIANTS}
  idx = np.sort(rng.choice(n, 2, replace=False))
  return an.AnalysisResult(setting="2_coplanar", scene="flat", margin=rng.normal(size=n),
                           status=np.full(n, int(capjax.Status.C1), np.int32), outcome=outcome,
                           paths={"true_negative": rng.normal(size=(2, 5, 3)), "false_positive": np.zeros((0, 1, 3))},
                           path_index={"true_negative": idx, "false_positive": np.zeros(0, np.int64)},
                           seconds={"predict": 1.0, "controllers": 2.0, "paths": 0.5}, device=device,
                           flywheel={30.0: rng.normal(size=n)})


def test_parts_merge_into_one_run(tmp_path):
  out = tmp_path / "analysis"
  a, b = _fake_part(10, 0, "H100"), _fake_part(6, 1, "H200")
  an.save_result(a, out / "2_coplanar.npz")
  an.save_result(b, out / "2_coplanar_from10.npz")
  (s,) = _script().main(["--settings", "2_coplanar", "--merge", "--out", str(out), "--max-time", "3"])
  m = an.load_result(out / "2_coplanar_merged.npz")
  assert s["states"] == 16 and m.device == "H100, H200" and m.seconds["controllers"] == 4.0
  np.testing.assert_array_equal(m.margin, np.concatenate([a.margin, b.margin]))
  for k in a.outcome:
    np.testing.assert_array_equal(m.outcome[k], np.concatenate([a.outcome[k], b.outcome[k]]))
    assert s["variants"][k]["falls"] == int(np.sum(m.outcome[k] != sim.Outcome.RECOVERED))
  np.testing.assert_array_equal(m.path_index["true_negative"],
                                np.concatenate([a.path_index["true_negative"], b.path_index["true_negative"] + 10]))
  np.testing.assert_array_equal(m.paths["true_negative"], np.concatenate([a.paths["true_negative"],
                                                                          b.paths["true_negative"]]))
  np.testing.assert_array_equal(m.flywheel[30.0], np.concatenate([a.flywheel[30.0], b.flywheel[30.0]]))
  assert "Merged by" in (out / "report.md").read_text()
