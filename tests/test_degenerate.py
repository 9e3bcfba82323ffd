"""Degenerate geometry gets a defined, finite answer, the same as the oracle's."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import capjax
from capjax import Status
from capjax.reference import reference_capturability

from test_scenes import NAMES, rect, two_feet


def handle(center, radius=0.03, n=6):
  """Points around a horizontal bar (axis y) with normals pointing out of it into the hand."""
  ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
  nrm = np.stack([np.cos(ang), np.zeros(n), np.sin(ang)], 1)
  return np.asarray(center) + radius * nrm, -nrm


P2, N2 = two_feet()
WALL_L = rect(-0.1, 0.1, -0.05, 0.05, z=0.0)
wall_pts = np.array([[0.3, -0.1, 0.8], [0.3, 0.1, 0.8], [0.3, 0.1, 1.0], [0.3, -0.1, 1.0]])
wall_nrm = np.tile([-1.0, 0, 0], (4, 1))
wall2_pts = wall_pts * np.array([-1, 1, 1])
hp, hn = handle([0.0, 0.0, 1.6])

SHORT_COM = [-0.2870057678660254, -0.40521610085842774, 0.34901031931617055]
SHORT_VEL = [-0.9565088962492667, -0.15499129100593168, -0.5619864676736621]
SHORT_P = np.array([[-0.5932178709919069, -0.4793448394403097, 0.3852536565233037],
                    [-0.39702089653195455, -0.5052917052310784, 0.4141241842011391],
                    [-0.38632795620727683, -0.37343957529540606, 0.45995732568892567],
                    [-0.5825249306672291, -0.3474927095046374, 0.43108679801109023],
                    [0.2965250255103966, 0.14434540784324598, 0.47516290365936964],
                    [0.48056789396738975, 0.12146692674969253, 0.5500281003329499],
                    [0.5104223032479431, 0.2542525265051616, 0.5172150123330439],
                    [0.32637943479095, 0.2771310075987151, 0.44234981565946363]])
SHORT_N = np.repeat([[-0.17842381920151046, -0.31012903072491377, 0.933801330606876],
                     [-0.32822522956019823, 0.295502537885594, 0.8971880788236815]], 4, axis=0)

CASES = [
    ("single_point", [0.0, 0, 1.0], [0.2, 0, 0], np.zeros((1, 3)), np.array([[0, 0, 1.0]])),
    ("single_point_above", [0.0, 0, 1.0], [0, 0, -0.3], np.zeros((1, 3)), np.array([[0, 0, 1.0]])),
    ("walls_only", [0.0, 0, 0.9], [0.2, 0.1, 0], np.vstack([wall_pts, wall2_pts]), np.vstack([wall_nrm, -wall_nrm])),
    ("handle_force_closure", [0.0, 0, 1.0], [0.3, 0.2, -0.1], hp, hn),
    ("collinear_points", [0.0, 0, 1.0], [0.3, 0, 0], np.array([[x, 0, 0] for x in (-0.1, 0, 0.1)]),
     np.tile([0, 0, 1.0], (3, 1))),
    ("duplicated_contacts", [0.02, 0, 0.9], [0.3, -0.2, 0.1], np.vstack([P2, P2]), np.vstack([N2, N2])),
    ("unnormalized_normals", [0.02, 0, 0.9], [0.3, -0.2, 0.1], P2, N2 * np.linspace(0.2, 5, 8)[:, None]),
    ("coplanar_tilted", [0.02, 0, 0.9], [0.3, 0.2, 0.1], P2, np.tile([0.2, 0, 1.0], (8, 1))),
    # Regression: state 1705 of random_multi_contact(PRNGKey(0), 2000, 2) (scripts/gpu_quick.py's pool), C2.
    # At alpha = 0.147 a row of the walk's tableau reached 0 after 5e-7 more; in float32 the dual repair took
    # that for less than alpha's resolution and pivoted at once, the new basis was infeasible there (-4e-5,
    # past the tolerance), and the repair pivoted back and forth until the cap (MAX_ITERATIONS).
    ("float32_short_piece_cycle", SHORT_COM, SHORT_VEL, SHORT_P, SHORT_N),
]


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_degenerate_matches_oracle(case, dtype):
  name, com, vel, P, N = case
  ref = reference_capturability(np.array(com, float), np.array(vel, float), P, N / np.linalg.norm(N, axis=1)[:, None], 0.5)
  c = lambda x: jnp.asarray(x, dtype)
  res = capjax.capturability(c(com), c(vel), capjax.make_contacts(c(P), c(N), 0.5))
  assert int(res.status) == NAMES[ref.status], (name, Status(int(res.status)).name, ref.status)
  assert bool(res.capturable) == ref.capturable
  for leaf in jax.tree_util.tree_leaves(res):
    assert np.all(np.isfinite(np.asarray(leaf)))
  tol = 1e-8 if dtype == jnp.float64 else 1e-3
  m = capjax.Config().max_margin if math.isinf(ref.margin) else ref.margin
  np.testing.assert_allclose(float(res.margin), m, rtol=tol, atol=tol)


def test_duplicates_and_normal_scale_do_not_change_the_answer():
  com, vel = jnp.array([0.02, 0, 0.9]), jnp.array([0.3, -0.2, 0.1])
  base = capjax.capturability(com, vel, capjax.make_contacts(P2, N2, 0.5))
  dup = capjax.capturability(com, vel, capjax.make_contacts(np.vstack([P2, P2]), np.vstack([N2, N2]), 0.5))
  scaled = capjax.capturability(com, vel, capjax.make_contacts(P2, 3.0 * N2, 0.5))
  for r in (dup, scaled):
    assert int(r.status) == int(base.status)
    np.testing.assert_allclose(float(r.margin), float(base.margin), rtol=1e-9)


def test_force_closure_is_unbounded_and_capturable():
  res = capjax.capturability(jnp.array([0.0, 0, 1.0]), jnp.array([0.5, 0.3, 0.2]), capjax.make_contacts(hp, hn, 0.8))
  assert int(res.status) == Status.UNBOUNDED_DECELERATION and bool(res.capturable)


def test_tiny_pivot_in_a_degenerate_vertex_is_refused():
  """Regression: MJX's rest state of the built-in humanoid with a hand on a wall.

  Eight sole corners in four collinear rows make phase 1 degenerate; Bland's
  rule once picked a pivot of 1.4e-9 (its neighbours ~1), the tableau blew up
  and static equilibrium at zero velocity came out False. Adding the hand can
  only enlarge the cone of the feet, which hold the CoM on their own.
  """
  P = np.array([[0.14999999967227287, -0.6200500002441686, 1.0000000001926121],
                [0.0999999995653385, -0.16500000004240645, -4.999979395220282e-05],
                [-0.10000000063271726, 0.1649999998145248, -4.999978671753162e-05],
                [0.0999999993672827, 0.16500000004808651, -4.999978065739312e-05],
                [0.09999999941159422, -0.025000000042406476, -4.999976925443815e-05],
                [-0.10000000043466145, -0.16500000026204115, -4.9999765528682336e-05],
                [-0.10000000046922405, 0.024999999814524804, -4.999976387231979e-05],
                [0.0999999995307759, 0.025000000048086543, -4.9999757812181286e-05],
                [-0.10000000058840573, -0.02500000026204116, -4.999974083091767e-05]])
  N = np.array([[-0.0, 1.0, 2.220446049250313e-16]] + [[0.0, 0.0, 1.0]] * 8)
  com = np.array([-3.885292475540532e-10, -1.5630955217441362e-10, 0.8104693294722203])
  for pts, nrm in ((P, N), (P[1:], N[1:])):
    r = capjax.capturability(com, np.zeros(3), capjax.make_contacts(pts, nrm, 0.5))
    assert int(r.status) == Status.ZERO_VELOCITY and bool(r.capturable)
  assert reference_capturability(com, np.zeros(3), P, N, 0.5 * np.ones(9)).capturable

def test_verdict_does_not_depend_on_the_batch_size():
  # A C3.3 restart starts at rest; the closed-form stop of a swing from rest
  # (a0 > 0 against gamma < 0) was missing, so the walk ran past its stop in
  # zero time, and whether a zero-length first piece hid that depended on the
  # batch's rounding. The state reaches the static interval on its 2nd restart.
  com = jnp.array([-0.26458621857277204, 0.4220241851062835, 0.05666066021711729])
  vel = jnp.array([0.5661361460266018, -0.12689372027245593, -0.9200893688513985])
  points = jnp.array([[0.19078057032790272, 0.09535902814677719, 0.13529544940769103],
                      [0.3868372205034122, 0.06018742994762591, 0.11727466690316697],
                      [0.40880959160855357, 0.19598680702828233, 0.09127958866663086],
                      [0.2127529414330441, 0.2311584052274336, 0.10930037117115492],
                      [-0.10004864800486152, 0.3241808442415198, 0.4334622300222422],
                      [-0.27021017600574887, 0.42682020529685705, 0.41087426972133484],
                      [-0.34303762587050274, 0.30740465321379784, 0.4168816374389745],
                      [-0.17287609786961539, 0.20476529215846062, 0.43946959773988187]])
  n1 = [0.12005355305397535, 0.16787673711825427, 0.9784705133695368]
  n2 = [-0.07431290591428875, 0.09525880058779114, 0.9926748475332442]
  contacts = capjax.make_contacts(points, jnp.array([n1] * 4 + [n2] * 4), 0.5)
  statuses, margins = set(), []
  for size in (1, 16, 64, 128):
    r = capjax.capturability(jnp.broadcast_to(com, (size, 3)), jnp.broadcast_to(vel, (size, 3)),
                             jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (size,) + x.shape), contacts))
    statuses |= set(np.asarray(r.status).tolist())
    margins += np.asarray(r.margin).tolist()
  assert statuses == {int(Status.C3_3_CAPTURABLE)}, statuses
  np.testing.assert_allclose(margins, margins[0], rtol=1e-9)
