"""capjax.plot: the polygon it computes agrees with the engine and the oracle, and every figure is labelled.

The states are hand-made (closed forms from tests/test_scenes.py) or a stance of two feet and a hand on a wall,
all padded to one contact capacity so that the engine and the polygon compile once each.
"""

from __future__ import annotations

import math
import subprocess
import sys

import jax.numpy as jnp
import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import capjax  # noqa: E402
import capjax.plot as cplot  # noqa: E402
from capjax import Status, studies  # noqa: E402
from capjax.reference.core import _LPCounter, _Problem  # noqa: E402

G = 9.81
K = 12


def _foot(x1, x2, normal=(0.0, 0.0, 1.0), mu=1.0):
  p = np.array([[x1, -0.07, 0], [x2, -0.07, 0], [x2, 0.07, 0], [x1, 0.07, 0]], float)
  return _pad(capjax.make_contacts(jnp.asarray(p), jnp.tile(jnp.asarray(normal), (4, 1)), mu))


def _pad(c):
  extra = K - c.capacity
  z = lambda x, fill: jnp.concatenate([x, jnp.full((extra,) + x.shape[1:], fill, x.dtype)])
  return capjax.Contacts(points=z(c.points, 0.0), normals=z(c.normals, 0.0).at[-extra:, 2].set(1.0),
                         mu=z(c.mu, 0.5), mask=z(c.mask, False), tangents=None)


def _multi():
  c = studies.hand_contacts(studies.hand_on_wall(), jnp.array([0.0, 1.0]))
  return capjax.Contacts(points=c.points, normals=c.normals, mu=c.mu, mask=c.mask, tangents=None)


FLAT = _foot(0.0, 0.2)
TILT = math.radians(30.0)
TILTED = _foot(0.0, 0.6, normal=(-math.sin(TILT), 0.0, math.cos(TILT)), mu=0.5)
MULTI = _multi()
# name -> (com, com_vel, contacts, expected status)
CASES = {
    "lipm_c1": ([0.1, 0, 1], [0.5, 0, 0], FLAT, Status.C1),
    "lipm_c31": ([0.1, 0, 1], [0.2, 0, 0], FLAT, Status.C3_1),
    "c321": ([-0.1, 0, 1], [0.5, 0, 0], FLAT, Status.C3_2_1),
    "c322": ([-0.1, 0, 1], [0.2, 0, 0], FLAT, Status.C3_2_2),
    "c2_right_end": ([0.1, 0, 1], [2.0, 0, 0], TILTED, Status.C2),
    "multi_c1": ([0, 0, 0.9], [1.12, -2.24, 0.0], MULTI, Status.C1),
    "multi_c31": ([0, 0, 0.9], [0.89, -1.79, 0.0], MULTI, Status.C3_1),
    "multi_away": ([0, 0, 0.9], [0.2, 0.98, 0.0], MULTI, Status.C1),
    "unbounded": ([0, 0, 0.9], [0.0, -0.57, 0.17], MULTI, Status.UNBOUNDED_DECELERATION),
}


def _case(name):
  com, vel, contacts, expected = CASES[name]
  com, vel = jnp.asarray(com, float), jnp.asarray(vel, float)
  res = capjax.capturability(com, vel, contacts)
  assert int(res.status) == expected, (name, Status(int(res.status)).name)
  return com, vel, contacts, res


@pytest.fixture(scope="module")
def polygons():
  """name -> (com, vel, contacts, result, polygon)."""
  out = {}
  for name in CASES:
    com, vel, contacts, res = _case(name)
    out[name] = (com, vel, contacts, res, cplot.alpha_polygon(com, vel, contacts))
  return out


@pytest.fixture(autouse=True)
def _close_figures():
  yield
  plt.close("all")


def _labelled(ax, three_d=False):
  """Every axis names its unit (``[...]``) and the Axes has a title."""
  labels = [ax.get_xlabel(), ax.get_ylabel()] + ([ax.get_zlabel()] if three_d else [])
  assert all(lab and "[" in lab and "]" in lab for lab in labels), labels
  assert ax.get_title().strip(), "no title"


def _reference(com, vel, contacts):
  keep = np.asarray(contacts.mask)
  v = np.asarray(vel) / np.linalg.norm(np.asarray(vel))
  return _Problem(np.asarray(com), v, np.asarray(contacts.points)[keep], np.asarray(contacts.normals)[keep],
                  np.asarray(contacts.mu)[keep], (0.0, 0.0, -G), None, None, _LPCounter())


def test_import_capjax_does_not_import_matplotlib():
  code = "import sys, capjax; assert 'matplotlib' not in sys.modules, 'matplotlib imported'"
  subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("name", [n for n in CASES if n != "unbounded"])
def test_bounds_match_the_reference_lps(polygons, name):
  """ddalpha_min and ddalpha_max at many alphas, against the float64 SciPy oracle's own LPs."""
  com, vel, contacts, _, poly = polygons[name]
  ref = _reference(com, vel, contacts)
  lo, hi = poly.feasible
  assert np.isfinite(lo) and np.isfinite(hi) and lo < 0 < hi
  for a in np.linspace(lo + 1e-6, hi - 1e-6, 37):
    kind, f_min = ref.value(a, +1)
    _, f_max = ref.value(a, -1)
    assert kind == "optimal", (a, kind)
    np.testing.assert_allclose(poly.lower(a), f_min, rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(poly.upper(a), -f_max, rtol=1e-7, atol=1e-7)
  # The ends of the feasible interval: the oracle's LP of the right end, and infeasible beyond.
  if poly.closed[1]:
    np.testing.assert_allclose(hi, ref.right_end(), atol=1e-6)
    assert ref.value(hi + 1e-4, +1)[0] == "infeasible"


@pytest.mark.parametrize("name", list(CASES))
def test_polygon_agrees_with_the_engine(polygons, name):
  """The engine's end lies on what the plot draws: S, the stop, the margin, the C1 and C2 points."""
  _, _, _, res, poly = polygons[name]
  status = Status(int(res.status))
  a_end, d_end, margin = float(res.alpha_end), float(res.dalpha_end), float(res.margin)
  walks = cplot._walks_for(poly)
  lo_walk = walks[0]
  if status in (Status.C3_1, Status.C3_2_1, Status.C3_2_2):
    np.testing.assert_allclose(poly.static, [float(res.s_min), float(res.s_max)], atol=1e-7)
  if status == Status.C3_1:
    assert lo_walk.stopped and len(walks) == 1
    np.testing.assert_allclose(lo_walk.alpha[-1], a_end, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(-poly.lower(a_end), margin, rtol=1e-7)
  if status == Status.C1:
    # Where ddalpha_min turns non-negative, at the engine's speed there.
    np.testing.assert_allclose(poly.lower(a_end), 0.0, atol=1e-7)
    np.testing.assert_allclose(np.interp(a_end, lo_walk.alpha, lo_walk.dalpha), d_end, rtol=1e-7)
  if status == Status.C2:
    np.testing.assert_allclose([poly.feasible[1], lo_walk.alpha[-1]], a_end, atol=1e-6)
    np.testing.assert_allclose(lo_walk.dalpha[-1], d_end, rtol=1e-6)
  if status in (Status.C3_2_1, Status.C3_2_2):
    # The min-walk stops before S, so Algorithm 2's max-walk is drawn: it reaches s_min (C3.2.1) or stops
    # where the engine's did (C3.2.2).
    assert lo_walk.stopped and lo_walk.alpha[-1] < poly.static[0] and len(walks) == 2
    hi_walk = walks[1]
    assert hi_walk.bound == "max" and hi_walk.stopped == (status == Status.C3_2_2)
    np.testing.assert_allclose(hi_walk.alpha[-1], a_end, atol=1e-9)
  if status == Status.C3_2_1:
    np.testing.assert_allclose(-poly.lower(a_end), margin, rtol=1e-7)
  if status == Status.UNBOUNDED_DECELERATION:
    assert poly.lower.unbounded and lo_walk.stopped and lo_walk.alpha[-1] == 0.0


def test_closed_forms_of_the_lipm():
  """One flat foot 1 m below the CoM: ddalpha_min = g (alpha + c_x - x_far) / h with pieces at the foot's edges."""
  com, vel, contacts, res = _case("lipm_c31")
  poly = cplot.alpha_polygon(com, vel, contacts)
  # While the friction cone does not bind, the least acceleration is the pendulum's about the foot's
  # back edge x = 0: g (0.1 + alpha - 0.2) / 1 ... (the front edge x = 0.2 for ddalpha_max).
  for a in (-0.05, 0.0, 0.05):
    np.testing.assert_allclose(poly.lower(a), G * (0.1 + a - 0.2), rtol=1e-9)
    np.testing.assert_allclose(poly.upper(a), G * (0.1 + a - 0.0), rtol=1e-9)
  np.testing.assert_allclose(poly.static, [-0.1, 0.1], atol=1e-9)  # the CoM above the foot
  w = cplot.walk(poly)
  np.testing.assert_allclose(w.alpha[-1], 0.1 - math.sqrt(0.01 - 0.04 / G), rtol=1e-9)
  # The energy along the walk: dalpha^2 = 0.04 + 2 int ddalpha_min.
  e = 0.04 + 2 * G * ((w.alpha - 0.1) ** 2 / 2 - 0.01 / 2)
  np.testing.assert_allclose(w.dalpha ** 2, np.maximum(e, 0.0), atol=1e-9)


def test_pieces_are_found_between_grid_points(polygons):
  """A grid of 3 points sees at most 3 pieces; the crossing checks find the 5 and 4 of the bounds."""
  com, vel, contacts, _, _ = polygons["multi_c1"]
  span = (-1.3, 0.54)  # inside the feasible interval: no end refinement samples the pieces either
  coarse = cplot.alpha_polygon(com, vel, contacts, n=3, alpha_range=span)
  fine = cplot.alpha_polygon(com, vel, contacts, n=401, alpha_range=span)
  assert not coarse.closed.any()
  assert (len(fine.lower.lines), len(fine.upper.lines)) == (5, 4)
  for a, b in ((coarse.lower, fine.lower), (coarse.upper, fine.upper)):
    np.testing.assert_allclose(a.breaks, b.breaks, atol=1e-9)
    np.testing.assert_allclose(a.lines, b.lines, rtol=1e-9, atol=1e-9)


def test_polygon_rejects_rest_and_batches():
  with pytest.raises(ValueError, match="at rest"):
    cplot.alpha_polygon(jnp.array([0.1, 0, 1.0]), jnp.zeros(3), FLAT)
  batch = capjax.Contacts(points=FLAT.points[None], normals=FLAT.normals[None], mu=FLAT.mu[None],
                          mask=FLAT.mask[None])
  with pytest.raises(ValueError, match="one state"):
    cplot.plot_contacts_3d(batch)


@pytest.mark.parametrize("name", ["lipm_c1", "c2_right_end", "lipm_c31", "c321", "c322", "multi_c1", "unbounded"])
def test_algorithm_figure_is_labelled(polygons, name):
  com, vel, contacts, res, _ = polygons[name]
  n_before = len(plt.get_fignums())
  axes = cplot.plot_algorithm(com, vel, contacts, result=res)
  for ax in axes:
    _labelled(ax)
    assert Status(int(res.status)).name in ax.get_title()
    ymin, ymax = ax.get_ylim()
    assert np.isfinite(ymin) and np.isfinite(ymax)
  assert len(axes[1].lines) >= 2  # at least the walk and the engine's end
  cplot.close(axes)
  assert len(plt.get_fignums()) == n_before


def test_contacts_and_support_polygon_figures(polygons):
  com, vel, contacts, _, _ = polygons["multi_c31"]
  ax = cplot.plot_contacts_3d(contacts, com, vel)
  _labelled(ax, three_d=True)
  assert "12 contact points" in ax.get_title()
  ax = cplot.plot_support_polygon(contacts, com, vel)
  _labelled(ax)
  labels = [t.get_text() for t in ax.get_legend().get_texts()]
  assert any(t.startswith("capture point") and " m to support" in t for t in labels), labels


def test_decision_tree():
  assert cplot.decision_path(Status.C3_2_1) == ["walk", "C3", "C3.2", "C3.2.1"]
  assert cplot.decision_path(Status.C1) == ["walk", "C1"]
  assert cplot.decision_path(Status.ZERO_VELOCITY) == []
  # Every status on the tree has exactly one leaf.
  for s in Status:
    on_tree = s not in (Status.ZERO_VELOCITY, Status.MAX_ITERATIONS, Status.INVALID_INPUT, Status.NO_CONTACT)
    assert bool(cplot.decision_path(s)) == on_tree, s
  codes = np.array([Status.C1, Status.C1, Status.C3_1, Status.C3_2_2, Status.ZERO_VELOCITY])
  ax = cplot.plot_decision(codes)
  _labelled_tree(ax)
  texts = [t.get_text() for t in ax.texts]
  assert any(t.startswith("C1:") and t.endswith("n = 2") for t in texts), texts
  assert any(t.startswith("C3: ") and t.endswith("n = 2") for t in texts), texts
  assert any(t.startswith("walk") and t.endswith("n = 4") for t in texts), texts
  assert any("ZERO_VELOCITY 1" in t for t in texts), texts
  ax = cplot.plot_decision(Status.C3_2_1)
  assert "C3_2_1" in ax.get_title()
  assert sum("<- this state" in t.get_text() for t in ax.texts) == 1


def _labelled_tree(ax):
  # A diagram: the x axis names the algorithm's stages, the y axis what "n" counts.
  assert ax.get_xlabel() and "n:" in ax.get_ylabel() and ax.get_title()


def test_series_figures():
  t = np.linspace(0, 1, 11)
  y = np.stack([np.sin(t), np.cos(t), -t])
  ax = cplot.plot_over_time(t, y, np.array([True, False, True]), ylabel="margin [m/s^2 or m/s]",
                            fall_time=np.array([0.5, np.inf, 0.2]), symlog=0.1)
  _labelled(ax)
  assert len(ax.lines) == 3 + 2 + 2  # the rollouts, the two falls' crosses, the two legend entries
  ax = cplot.plot_status_counts(np.array([1, 1, 3, 7]))
  _labelled(ax)
  assert [t.get_text() for t in ax.get_yticklabels()] == ["C1", "C3_1", "UNBOUNDED_DECELERATION"]
  ax = cplot.plot_margin_along(np.linspace(0, 1, 5), np.array([2.0, 1.0, 0.5, -0.1, -0.3]),
                               np.array([3, 3, 3, 1, 1]), s_star=0.7)
  _labelled(ax)


def test_contact_search_figure():
  xs, zs = np.linspace(-0.5, 0.5, 3), np.linspace(0.3, 1.6, 4)
  grid = studies.GridResult(p=np.array([0.0, 1.6]), value=np.float64(8.0), xs=xs, zs=zs,
                            values=np.arange(12.0).reshape(4, 3), capturable=np.ones((4, 3)), n_evals=np.int32(12))
  hist = np.array([[-0.25, 0.6], [-0.1, 1.0], [0.0, 1.5]])
  opt = studies.ContactResult(p=hist[-1], value=np.float64(7.9), p0=hist[0], value0=np.float64(4.0),
                              p_last=hist[-1], capturable0=np.float64(0.5), capturable=np.float64(1.0),
                              history_p=hist, history_value=np.array([4.0, 6.0, 7.9]), converged=np.bool_(True),
                              n_steps=np.int32(2), n_evals=np.int32(3))
  ax = cplot.plot_contact_search(grid, opt)
  _labelled(ax)
  np.testing.assert_allclose(ax.lines[1].get_xydata(), hist)  # the optimizer's path


def test_mujoco_scene_drawing():
  mujoco = pytest.importorskip("mujoco")
  from capjax.mjx import load_scene
  model = load_scene("wall_hand")
  data = mujoco.MjData(model)
  mujoco.mj_resetDataKeyframe(model, data, 0)
  mujoco.mj_forward(model, data)
  ax = cplot.plot_mujoco_scene(model, data, contacts=capjax.make_contacts(data.contact.pos[:data.ncon],
                                                                         data.contact.frame[:data.ncon, :3]))
  _labelled(ax, three_d=True)
  assert len(ax.lines) > model.ngeom // 2
  # The drawing spans the robot (1.5 m tall; its highest geom centre, the head, is at 1.39 m).
  z0, z1 = ax.get_zlim()
  assert z1 - z0 >= 1.3
