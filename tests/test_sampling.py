"""The random initial states of the push-recovery test (capjax.balance.sampling, paper Sec. V-B).

Small samples (8-12 states per scene) checked against the constraints they must satisfy:
contacts on their surfaces, zero contact-point velocity, eq. (15) and the velocity limits,
joint ranges, static equilibrium, the CoM velocity, and reproducibility.
"""

import mujoco
import numpy as np
import pytest

import capjax
from capjax.balance import sampling
from capjax.mjx.scenes import SCENES, EXPECTED_CONTACTS, joint_velocity_limits, load_scene

N = 8
DDQ_MAX = 10.0


@pytest.fixture(scope="module", params=SCENES)
def sampled(request):
  scene = request.param
  model = load_scene(scene)
  return scene, model, sampling.sample_initial_states(scene, N, seed=1, workers=1)


def _hinges(model):
  j = [i for i in range(model.njnt) if model.jnt_type[i] == mujoco.mjtJoint.mjJNT_HINGE]
  return model.jnt_qposadr[j], model.jnt_dofadr[j], model.jnt_range[j, 0], model.jnt_range[j, 1]


def _planes(model, cm):
  """Each contact's surface plane ``(point (K, 3), normal (K, 3))`` from the scene's target sites."""
  data = mujoco.MjData(model)
  mujoco.mj_kinematics(model, data)
  pts, nrm = [], []
  for name in cm.names:
    side, kind = name[0], "hand" if name.endswith("hand") else "sole"
    t = model.site(f"target_{side}_{kind}").id
    n = data.site_xmat[t].reshape(3, 3)[:, 2]
    # hand targets are the sphere centre, one radius off the wall
    off = model.geom_size[model.geom(f"{side}_hand").id, 0] if kind == "hand" else 0.0
    pts.append(data.site_xpos[t] - off * n)
    nrm.append(n)
  return np.array(pts), np.array(nrm)


@pytest.mark.parametrize("scene", SCENES)
def test_contact_model_shapes(scene):
  model = load_scene(scene)
  cm = sampling.contact_model(model, scene)
  k = EXPECTED_CONTACTS[scene]
  assert cm.body.shape == (k,) and cm.local.shape == (k, 3) and cm.normal.shape == (k, 3)
  assert len(cm.names) == k and cm.mu == 0.5
  np.testing.assert_allclose(np.linalg.norm(cm.normal, axis=1), 1.0, atol=1e-12)
  # feet first, right then left: 4 sole corners each, on the sole plane
  assert [n[:7] for n in cm.names[:8]] == ["r_sole_"] * 4 + ["l_sole_"] * 4
  assert all(model.body(b).name == ("r_foot" if i < 4 else "l_foot") for i, b in enumerate(cm.body[:8]))
  np.testing.assert_allclose(np.abs(cm.local[:8]), np.tile([0.1, 0.07, 0.105], (8, 1)), atol=1e-12)
  hands = list(cm.names[8:])
  assert hands == {"flat": [], "tilted": [], "wall_hand": ["r_hand"], "two_hands": ["r_hand", "l_hand"]}[scene]
  # a hand's point is one radius from the sphere centre, against the normal, at keyframe 0
  data = mujoco.MjData(model)
  mujoco.mj_resetDataKeyframe(model, data, 0)
  mujoco.mj_kinematics(model, data)
  for k, name in enumerate(hands, start=8):
    b = cm.body[k]
    p = data.xpos[b] + data.xmat[b].reshape(3, 3) @ cm.local[k]
    np.testing.assert_allclose(p, data.site_xpos[model.site(name).id] - 0.035 * cm.normal[k], atol=1e-12)


def test_bad_scene_raises():
  with pytest.raises(ValueError):
    sampling.sample_initial_states("moon", 4)
  with pytest.raises(ValueError):
    sampling.contact_model(load_scene("flat"), "moon")


def test_shapes_and_contacts_on_surfaces(sampled):
  scene, model, st = sampled
  cm = sampling.contact_model(model, scene)
  k = len(cm.names)
  assert st.qpos.shape == (N, model.nq) and st.qvel.shape == (N, model.nv)
  assert st.points.shape == (N, k, 3) and st.normals.shape == (N, k, 3)
  assert st.com.shape == st.com_vel.shape == (N, 3) and st.scale.shape == st.max_scale.shape == (N,)
  assert st.scene == scene and st.seed == 1 and 0 < st.acceptance <= 1
  np.testing.assert_allclose(st.normals, np.broadcast_to(cm.normal, st.normals.shape))
  p0, n0 = _planes(model, cm)
  # every contact point (all 4 sole corners: the sole is flat) lies on its surface plane
  dist = np.einsum("nkj,kj->nk", st.points - p0, n0)
  assert np.abs(dist).max() < 1e-6
  data = mujoco.MjData(model)
  for q, pts in zip(st.qpos, st.points):
    data.qpos[:] = q
    mujoco.mj_kinematics(model, data)
    # the stored points are the body-fixed contact points of the configuration
    body_pts = data.xpos[cm.body] + np.einsum("kij,kj->ki", data.xmat[cm.body].reshape(-1, 3, 3), cm.local)
    np.testing.assert_allclose(pts, body_pts, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(q[3:7]), 1.0, atol=1e-12)


def test_velocity_constraints(sampled):
  scene, model, st = sampled
  cm = sampling.contact_model(model, scene)
  qa, da, lo, hi = _hinges(model)
  vlim = joint_velocity_limits(model)
  data = mujoco.MjData(model)
  for q, v, pts in zip(st.qpos, st.qvel, st.points):
    data.qpos[:] = q
    mujoco.mj_fwdPosition(model, data)
    for b, p in zip(cm.body, pts):
      jp = np.zeros((3, model.nv))
      mujoco.mj_jac(model, data, jp, None, p, int(b))
      assert np.abs(jp @ v).max() < 1e-9
    qh, vh = q[qa], v[da]
    assert np.all(qh >= lo) and np.all(qh <= hi)
    # eq. (15): each joint can stop before its bound with deceleration DDQ_MAX
    assert np.all(vh <= np.sqrt(2 * DDQ_MAX * (hi - qh)) + 1e-12)
    assert np.all(vh >= -np.sqrt(2 * DDQ_MAX * (qh - lo)) - 1e-12)
    assert np.all(np.abs(vh) <= vlim + 1e-12)
  assert np.all(st.scale >= 0) and np.all(st.scale <= st.max_scale) and np.all(st.max_scale <= 1 + 1e-12)
  assert np.all(st.max_scale > 0)
  # max_scale is tight: the direction times max_scale reaches some bound
  for q, v, s, ms in zip(st.qpos, st.qvel, st.scale, st.max_scale):
    vh, qh = v[da] / s * ms, q[qa]
    up = np.minimum(np.sqrt(2 * DDQ_MAX * (hi - qh)), vlim)
    down = np.minimum(np.sqrt(2 * DDQ_MAX * (qh - lo)), vlim)
    assert np.isclose(np.max(np.maximum(vh / up, -vh / down)), 1.0, atol=1e-9)


def test_static_equilibrium(sampled):
  _, model, st = sampled
  mass = float(model.body_subtreemass[1])
  rob = np.asarray(capjax.static_equilibrium_robustness(st.com, capjax.make_contacts(st.points, st.normals, 0.5),
                                                        mass))
  assert np.all(rob > 0)
  np.testing.assert_allclose(rob, st.robustness, rtol=1e-9, atol=1e-9)


def test_com_and_com_velocity(sampled):
  _, model, st = sampled
  data = mujoco.MjData(model)

  def com(q):
    data.qpos[:] = q
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    return data.subtree_com[1].copy()

  h = 1e-6
  for q, v, c, cv in zip(st.qpos, st.qvel, st.com, st.com_vel):
    np.testing.assert_allclose(com(q), c, atol=1e-12)
    qp, qm = q.copy(), q.copy()
    mujoco.mj_integratePos(model, qp, v, h)
    mujoco.mj_integratePos(model, qm, v, -h)
    np.testing.assert_allclose((com(qp) - com(qm)) / (2 * h), cv, atol=1e-7)


def test_reproducible_across_workers():
  a = sampling.sample_initial_states("flat", 12, seed=3, workers=1)
  b = sampling.sample_initial_states("flat", 12, seed=3, workers=2)
  for name in ("qpos", "qvel", "points", "com", "com_vel", "max_scale", "scale"):
    np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=1e-12, err_msg=name)
  assert a.attempts == b.attempts
  c = sampling.sample_initial_states("flat", 12, seed=4, workers=1)
  assert not np.allclose(a.qpos, c.qpos)
  # a prefix: fewer states of the same seed are the first ones
  d = sampling.sample_initial_states("flat", 5, seed=3, workers=1)
  np.testing.assert_array_equal(d.qpos, a.qpos[:5])


def test_cli_save_load_roundtrip(tmp_path):
  out = tmp_path / "sub" / "initial_{scene}.npz"
  sampling._main(["--scene", "tilted", "--n", "3", "--seed", "2", "--workers", "1", "--out", str(out)])
  back = sampling.load_initial_states(tmp_path / "sub" / "initial_tilted.npz")
  st = sampling.sample_initial_states("tilted", 3, seed=2, workers=1)
  assert back.scene == "tilted" and back.seed == 2 and back.attempts == st.attempts
  for name in ("qpos", "qvel", "points", "normals", "com", "com_vel", "max_scale", "scale", "robustness"):
    np.testing.assert_array_equal(getattr(back, name), getattr(st, name))
