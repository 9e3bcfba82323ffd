"""The MJX bridge: the built-in humanoid, its four scenes, and centroidal states from MJX data.

MJX compiles slowly on CPU, so each scene's ``mjx.forward`` is jitted once (module
fixture) and only the flat scene compiles ``mjx.step``; engine calls share one
contact capacity so that they compile once. The jitted functions take ``(qpos,
qvel)`` arrays, not an ``mjx.Data``: a Data returned by a jitted MJX call does not
hit the jit cache of the Data it came from (its static contact fields hash
differently), and each miss costs a full recompile.

Rollouts (``mjx.step`` in a long scan) run in worker processes pinned to one CPU
core each, not in the pytest process: a multi-threaded XLA:CPU process running
them was seen to hang (see :mod:`capjax.mjx.experiment`); a worker that hangs is
killed and run again once.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

import capjax
import capjax.mjx as cmjx

K = 12  # contact capacity of every extracted state (>= 10 contacts of the richest scene)
ROBOT_SITES = ("r_sole", "l_sole", "r_hand", "l_hand")


@pytest.fixture(scope="module")
def rest():
  """Per scene: C model and data at keyframe 0, the MJX model, jitted forward, MJX data at rest."""
  out = {}
  for name in cmjx.SCENES:
    m = cmjx.load_scene(name)
    dc = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, dc, 0)
    mujoco.mj_forward(m, dc)
    mx = mjx.put_model(m)
    template = mjx.make_data(mx)
    fwd = jax.jit(lambda qpos, qvel, mx=mx, t=template: mjx.forward(mx, t.replace(qpos=qpos, qvel=qvel)))
    step = jax.jit(lambda qpos, qvel, mx=mx, t=template: mjx.step(mx, t.replace(qpos=qpos, qvel=qvel)))
    d = fwd(jnp.asarray(m.key_qpos[0]), jnp.zeros(m.nv))
    out[name] = dict(m=m, dc=dc, mx=mx, fwd=fwd, step=step, d=d)
  return out


def test_import_capjax_does_not_import_mujoco():
  code = "import sys, capjax; assert 'mujoco' not in sys.modules, 'capjax imported mujoco'"
  subprocess.run([sys.executable, "-c", code], check=True)


def test_humanoid_key_numbers():
  m = mujoco.MjModel.from_xml_path(str(cmjx.humanoid_path()))
  hinge = m.jnt_type == mujoco.mjtJoint.mjJNT_HINGE
  assert 55.0 <= m.body_mass.sum() <= 61.0
  assert m.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE and 28 <= hinge.sum() <= 32
  assert m.nu == hinge.sum() and m.nq == 7 + hinge.sum()
  # torque motors: |limit| from 50 to 280 Nm, except the weak neck and wrists
  assert np.all(m.actuator_trntype == mujoco.mjtTrn.mjTRN_JOINT) and np.all(m.actuator_gear[:, 0] == 1)
  tau = m.actuator_ctrlrange[:, 1]
  np.testing.assert_array_equal(m.actuator_forcerange[:, 1], tau)
  weak = np.array([("wrist" in m.actuator(i).name or "head" in m.actuator(i).name) for i in range(m.nu)])
  assert tau[~weak].min() >= 50 and tau[~weak].max() <= 280 and tau[weak].max() < 50
  assert np.all(m.jnt_limited[hinge])
  v = cmjx.joint_velocity_limits(m)
  np.testing.assert_array_equal(v, cmjx.JOINT_VELOCITY_LIMITS)
  assert v.shape == (m.nu,) and v.min() == 2.2 and v.max() == 9.1
  # collision filter: robot geoms never collide with each other; only soles and hands can touch
  robot = cmjx.robot_geoms(m)
  ct, ca = m.geom_contype, m.geom_conaffinity
  pair = (ct[:, None] & ca[None, :]) | (ct[None, :] & ca[:, None])
  assert not np.any(pair[np.ix_(robot, robot)])
  touching = [m.geom(i).name for i in range(m.ngeom) if ct[i] or ca[i]]
  assert len(touching) == 10 and all(n.endswith("hand") or "_sole_" in n for n in touching)
  assert all(m.geom(n).friction[0] == 0.5 for n in touching)
  # the sole: a 0.2 x 0.14 m box with a contact sphere under each bottom corner
  np.testing.assert_allclose(m.geom("r_sole").size[:2], [0.1, 0.07])


def test_scene_keyframes_touch(rest):
  assert cmjx.SCENES == ("flat", "tilted", "wall_hand", "two_hands")
  for name, r in rest.items():
    m, dc = r["m"], r["dc"]
    height = dc.geom_xpos[m.geom("head").id][2] + m.geom("head").size[0] - dc.site_xpos[m.site("r_sole").id][2]
    assert 1.4 <= height <= 1.6, (name, height)
    assert dc.ncon == cmjx.EXPECTED_CONTACTS[name], name
    dist = dc.contact.dist[:dc.ncon]
    assert np.all(dist < 0) and np.all(dist > -1e-3), (name, dist)  # touching, barely penetrating
    mu = np.array([dc.contact.friction[i][0] for i in range(dc.ncon)])
    np.testing.assert_allclose(mu, 0.5)
    for s in ROBOT_SITES:
      tid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "target_" + s)
      if tid < 0:
        continue
      normal = dc.site_xmat[tid].reshape(3, 3)[:, 2]
      np.testing.assert_allclose(dc.site_xpos[m.site(s).id], dc.site_xpos[tid] - 1e-4 * normal, atol=1e-6)
      if s.endswith("sole"):  # flat on its surface
        np.testing.assert_allclose(dc.site_xmat[m.site(s).id], dc.site_xmat[tid], atol=1e-6)
  # the tilted blocks are not coplanar
  m, dc = rest["tilted"]["m"], rest["tilted"]["dc"]
  n = [dc.site_xmat[m.site(f"target_{s}_sole").id].reshape(3, 3)[:, 2] for s in "rl"]
  assert np.degrees(np.arccos(np.clip(n[0] @ n[1], -1, 1))) > 5


@pytest.mark.parametrize("name", cmjx.SCENES)
def test_rest_state(rest, name):
  r = rest[name]
  m, dc, mx, d = r["m"], r["dc"], r["mx"], r["d"]
  state, dropped = cmjx.centroidal_state(mx, d, max_contacts=K, return_dropped=True)
  root = cmjx.root_body(m)
  assert root == m.body("pelvis").id
  # CoM and mass against MuJoCo's own
  np.testing.assert_allclose(state.com, dc.subtree_com[root], atol=1e-6)
  np.testing.assert_allclose(state.mass, m.body_subtreemass[root], rtol=1e-12)
  np.testing.assert_allclose(state.com_vel, 0.0, atol=1e-12)
  # contacts: the expected ones, where C MuJoCo puts them, oriented into the robot
  c = state.contacts
  mask = np.asarray(c.mask)
  assert mask.sum() == cmjx.EXPECTED_CONTACTS[name] and int(dropped) == 0
  pts, nrm = np.asarray(c.points)[mask], np.asarray(c.normals)[mask]
  ref = dc.contact.pos[:dc.ncon]
  assert np.abs(pts[:, None, :] - ref[None, :, :]).sum(-1).min(axis=1).max() < 1e-6
  np.testing.assert_allclose(np.asarray(c.mu)[mask], 0.5)
  n_sole = 0
  for p, n in zip(pts, nrm):
    # the nearest robot contact geom lies on the normal's positive side
    gid = min((g for g in range(m.ngeom) if m.geom_conaffinity[g]), key=lambda g: np.linalg.norm(dc.geom_xpos[g] - p))
    assert (dc.geom_xpos[gid] - p) @ n > 0
    n_sole += "_sole_" in m.geom(gid).name
  assert n_sole == 8  # the 4 corners of each sole
  # at rest with a small velocity: capturable with a positive margin; a 3 m/s push backwards
  # (away from the walls): not
  vel = jnp.array([[0.05, 0.02, 0.0], [-3.0, 0.0, 0.0]])
  res = capjax.capturability(state.com, vel, c, state.mass)
  assert bool(res.capturable[0]) and float(res.margin[0]) > 0, (res.status, res.margin)
  assert not bool(res.capturable[1]) and float(res.margin[1]) <= 0, (res.status, res.margin)


def test_com_velocity_finite_difference(rest):
  """com_vel agrees with MuJoCo's subtree_linvel and with the CoM's motion over one mjx.step."""
  r = rest["flat"]
  m, mx, fwd = r["m"], r["mx"], r["fwd"]
  qvel = 0.2 * np.random.default_rng(0).standard_normal(m.nv)
  q0 = jnp.asarray(m.key_qpos[0])
  d0 = fwd(q0, jnp.asarray(qvel))
  s0 = cmjx.centroidal_state(mx, d0)
  dc = mujoco.MjData(m)
  dc.qpos[:], dc.qvel[:] = m.key_qpos[0], qvel
  mujoco.mj_forward(m, dc)
  mujoco.mj_subtreeVel(m, dc)
  root = cmjx.root_body(m)
  np.testing.assert_allclose(s0.com_vel, dc.subtree_linvel[root], atol=1e-10)
  assert np.linalg.norm(s0.com_vel) > 0.02
  # semi-implicit Euler: q1 = q0 + dt v1, so (c1 - c0) / dt is the CoM velocity of v1 taken
  # between q0 and q1 (the midpoint rule is exact to O(dt^2)).
  stepped = r["step"](q0, jnp.asarray(qvel))
  d1 = fwd(stepped.qpos, stepped.qvel)
  s1 = cmjx.centroidal_state(mx, d1)
  s0b = cmjx.centroidal_state(mx, fwd(q0, d1.qvel))
  fd = (s1.com - s0.com) / m.opt.timestep
  np.testing.assert_allclose(fd, 0.5 * (s0b.com_vel + s1.com_vel), atol=1e-6)
  np.testing.assert_allclose(fd, s1.com_vel, atol=2e-4)


def test_jit_vmap_and_capacity(rest):
  r = rest["tilted"]
  mx, fwd = r["mx"], r["fwd"]
  qvels = 0.1 * np.random.default_rng(1).standard_normal((3, r["m"].nv))
  datas = [fwd(r["d"].qpos, jnp.asarray(v)) for v in qvels]
  batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *datas)
  f = jax.jit(lambda d: cmjx.centroidal_state(mx, d, max_contacts=K))
  vm = jax.vmap(f)(batch)
  direct = cmjx.centroidal_state(mx, batch, max_contacts=K)  # leading batch dims, no vmap
  for i, d in enumerate(datas):
    one = cmjx.centroidal_state(mx, d, max_contacts=K)
    for got in (vm, direct):
      for a, b in zip(jax.tree_util.tree_leaves(one), jax.tree_util.tree_leaves(got)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b)[i])
  assert vm.com.shape == (3, 3) and vm.contacts.points.shape == (3, K, 3)
  # more active contacts than slots: the deepest are kept, the rest counted
  small, dropped = jax.jit(lambda d: cmjx.centroidal_state(mx, d, max_contacts=5, return_dropped=True))(datas[0])
  assert int(small.contacts.mask.sum()) == 5 and int(dropped) == cmjx.EXPECTED_CONTACTS["tilted"] - 5
  full = cmjx.centroidal_state(mx, datas[0])
  con = datas[0]._impl.contact
  assert full.contacts.capacity == con.dist.shape[0]
  fmask = np.asarray(full.contacts.mask)
  order = np.argsort(np.where(fmask, np.asarray(con.dist), np.inf))[:5]
  np.testing.assert_array_equal(np.sort(np.asarray(small.contacts.points), 0),
                                np.sort(np.asarray(full.contacts.points)[order], 0))


def test_push_keeps_contacts_still():
  from capjax.mjx import rollout
  m = cmjx.load_scene("wall_hand")
  basis = rollout.push_basis(m)
  assert basis.contact_world.shape == (cmjx.EXPECTED_CONTACTS["wall_hand"], 3)
  _, vadr = rollout.actuated_joints(m)
  lim = cmjx.joint_velocity_limits(m)
  v = np.asarray(rollout.sample_pushes(jax.random.PRNGKey(0), basis, 8, 1.0, lim, vadr))
  d = mujoco.MjData(m)
  mujoco.mj_resetDataKeyframe(m, d, 0)
  mujoco.mj_forward(m, d)
  for b, p in zip(basis.contact_body, basis.contact_world):
    jp = np.zeros((3, m.nv))
    mujoco.mj_jac(m, d, jp, None, p, b)
    np.testing.assert_allclose(v @ jp.T, 0.0, atol=1e-9)  # contact points do not move
  com_speed = np.linalg.norm(v @ basis.com_jac.T, axis=-1)
  assert np.all(com_speed <= 1.0 + 1e-9) and com_speed.max() > 0.1
  assert np.all(np.abs(v[:, vadr]) <= lim + 1e-9)


def test_pushes_reach_the_smallest_com_speed():
  """A push the joint limits shrink below ``min_com_speed`` is redrawn; the others are left as drawn."""
  from capjax.mjx import rollout
  m = cmjx.load_scene("two_hands")  # the tightest limits of the scenes: most pushes get shrunk
  basis = rollout.push_basis(m)
  _, vadr = rollout.actuated_joints(m)
  lim = cmjx.joint_velocity_limits(m)
  draw = lambda r: np.asarray(rollout.sample_pushes(jax.random.PRNGKey(0), basis, 200, 1.5, lim, vadr, 0.8,
                                                     redraws=r))
  once, v = draw(0), draw(31)
  speed = lambda x: np.linalg.norm(x @ basis.com_jac.T, axis=-1)
  assert np.sum(speed(once) < 0.8) > 100  # without redraws the limits win most of the time
  assert np.all(speed(v) >= 0.8 - 1e-9) and np.all(speed(v) <= 1.5 + 1e-9)
  assert np.all(np.abs(v[:, vadr]) <= lim + 1e-9)
  kept = speed(once) >= 0.8
  np.testing.assert_array_equal(v[kept], once[kept])


def test_label_rollout_synthetic(rest):
  """Fall time and lead times on a hand-made two-environment trajectory."""
  from capjax.mjx import rollout
  r = rest["flat"]
  s = cmjx.centroidal_state(r["mx"], r["d"], max_contacts=K)
  n, t = 2, 6
  times = jnp.arange(t) * 0.1
  tile = lambda x: jnp.broadcast_to(x, (n, t) + x.shape)
  vel = np.zeros((n, t, 3))
  vel[0, :, 0] = 0.05  # env 0: a small push it recovers from
  vel[1, 1:, 0] = -3.0  # env 1: not capturable from record 1 on
  com = np.array(tile(s.com))
  com[1, 2:, 2] -= 0.2  # env 1: the CoM drops from record 2 on
  state = capjax.CentroidalState(com=jnp.asarray(com), com_vel=jnp.asarray(vel), mass=tile(s.mass),
                                 contacts=jax.tree_util.tree_map(tile, s.contacts))
  slide = np.zeros((n, t))
  slide[1, 4:] = 0.2  # env 1 falls at record 4
  speed = np.full((n, t), 0.5)
  speed[0, -1] = 0.005  # env 0 has stopped at the end
  traj = rollout.Trajectory(time=times, state=state, n_dropped=jnp.zeros((n, t), jnp.int32),
                            base_height=jnp.full((n, t), 0.78), slide=jnp.asarray(slide), speed=jnp.asarray(speed))
  lab = rollout.label_rollout(traj)
  np.testing.assert_array_equal(lab.fell, [False, True])
  np.testing.assert_allclose(lab.fall_time, [np.inf, 0.4])
  np.testing.assert_array_equal(lab.fall_cause, [0, rollout.FALL_SLIDE])
  np.testing.assert_array_equal(lab.settled, [True, False])
  np.testing.assert_array_equal(lab.capturable_at_push, [True, True])
  assert np.isnan(lab.lead_time[0]) and np.isnan(lab.height_lead_time[0])
  np.testing.assert_allclose(lab.lead_time[1], 0.3)
  np.testing.assert_allclose(lab.height_lead_time[1], 0.2)
  # the capture-point margins of every record, from the same states: env 0's capture point stays
  # inside the feet, env 1's leaves them at record 1 (3 m/s), so they warn 0.3 s ahead as well
  assert set(lab.cp_margin) == set(capjax.baselines.REGIONS) == set(lab.cp_lead_time)
  for region, m in lab.cp_margin.items():
    m = np.asarray(m)
    assert m.shape == (n, t) and np.all(m[0] > 0) and m[1, 0] > 0 and np.all(m[1, 1:] < 0), region
    ref = capjax.capture_point_margin(state.com, state.com_vel, state.contacts, region)
    np.testing.assert_allclose(m, ref, atol=1e-12)
    assert np.isnan(lab.cp_lead_time[region][0])
    np.testing.assert_allclose(lab.cp_lead_time[region][1], 0.3)
  # a fall through the floor (pelvis low), a diverged state; and baselines at the push only
  low = traj._replace(base_height=jnp.asarray(np.where(np.arange(t) >= 3, 0.3, 0.78) * np.ones((n, 1))),
                      state=dataclasses.replace(state, com=state.com.at[0, 5, 0].set(jnp.nan)))
  lab2 = rollout.label_rollout(low, baselines="push", result=lab.result)
  np.testing.assert_array_equal(lab2.fell, [True, True])
  np.testing.assert_allclose(lab2.fall_time, [0.3, 0.3])
  np.testing.assert_array_equal(lab2.fall_cause, [rollout.FALL_HEIGHT, rollout.FALL_HEIGHT])
  for m in lab2.cp_margin.values():
    assert np.all(np.isfinite(np.asarray(m)[:, 0])) and np.all(np.isnan(np.asarray(m)[:, 1:]))
  assert lab2.cp_lead_time == {}
  bad = traj._replace(slide=jnp.asarray(np.where(np.arange(t) == 2, np.nan, 0.0) * np.ones((n, 1))))
  lab3 = rollout.label_rollout(bad, baselines="none", result=lab.result)
  np.testing.assert_array_equal(lab3.fall_cause, [rollout.FALL_DIVERGED] * 2)
  assert lab3.cp_margin == {} and lab3.cp_lead_time == {}


# A short batched rollout of every scene, labelled by run_experiment, in worker processes
# pinned to one core each (capjax.mjx.experiment: a multi-threaded XLA:CPU process running
# MJX rollouts can hang; the pytest process itself is multi-threaded). Two workers, two scenes
# each, run in parallel when there are two cores.
_SCENE_WORKER = r"""
import json, sys
from capjax.mjx import experiment
experiment.pin_to_one_cpu(int(sys.argv[1]))
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
for scene in sys.argv[3:]:
  exp = experiment.run_experiment(scene, 3, (0.2, 1.5), 0.04, 0, record_every=5, batch=3, baselines="all")
  np.savez(f"{sys.argv[2]}/{scene}.npz", **exp.arrays)
  with open(f"{sys.argv[2]}/{scene}.json", "w") as f:
    json.dump(exp.summary, f)
"""


def _run_workers(groups, out, timeout=420):
  """Runs one worker per scene group, each pinned to its own core (or all on one); retries a hang once."""
  cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else [0]
  pending = list(groups)
  for attempt in range(2):
    procs = []
    while pending:
      batch, pending = pending[:len(cpus)], pending[len(cpus):]
      procs += [(g, subprocess.Popen([sys.executable, "-c", _SCENE_WORKER, str(cpu), str(out), *g],
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))
                for g, cpu in zip(batch, cpus)]
      for g, p in procs[-len(batch):]:
        try:
          p.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
          p.kill()
          p.communicate()
    failed = [(g, p) for g, p in procs if p.returncode != 0]
    if not failed:
      return
    pending = [g for g, _ in failed]
  raise AssertionError(f"scene workers failed: {[(g, p.returncode) for g, p in failed]}")


@pytest.mark.slow
def test_every_scene_short_rollout_labelled(tmp_path):
  """3 pushes x 20 steps per scene, 4 records each, labelled; the labels are the engine's on the saved states."""
  from capjax.mjx import rollout
  _run_workers([["flat", "tilted"], ["wall_hand", "two_hands"]], tmp_path)
  arrays = {}
  for name in cmjx.SCENES:
    a = dict(np.load(tmp_path / f"{name}.npz"))
    summary = json.loads((tmp_path / f"{name}.json").read_text())
    arrays[name] = a
    n, t = 3, 4
    np.testing.assert_allclose(a["time"], [0.0, 0.01, 0.02, 0.03])
    assert a["margin"].shape == a["status"].shape == a["slide"].shape == (n, t), name
    assert a["points"].shape == (n, t, K, 3) and a["qvel0"].shape == (n, 36), name
    # the pushed start: every keyframe contact active and still, the push's CoM speed in range
    assert np.all(a["mask"][:, 0].sum(-1) == cmjx.EXPECTED_CONTACTS[name]) and np.all(a["n_dropped"] == 0), name
    assert np.all(a["slide"][:, 0] < 1e-3), name
    # record 0 is the pushed start: its CoM velocity is the push's, through the CoM Jacobian
    basis = rollout.push_basis(cmjx.load_scene(name))
    np.testing.assert_allclose(a["com_vel"][:, 0], a["qvel0"] @ basis.com_jac.T, atol=1e-9)
    np.testing.assert_allclose(a["speed"][:, 0], np.linalg.norm(a["qvel0"], axis=-1), rtol=1e-12)
    np.testing.assert_allclose(a["push_speed"], np.linalg.norm(a["com_vel"][:, 0], axis=-1))
    assert np.all(a["push_speed"] <= 1.5 + 1e-9) and a["push_speed"].max() > 0.2, name
    for key in ("com", "com_vel", "margin", "speed", "base_height", "cp_margin_convex_hull",
                "cp_margin_support_polygon"):
      assert np.all(np.isfinite(a[key])), (name, key)
    np.testing.assert_array_equal(a["capturable_at_push"], a["capturable"][:, 0])
    assert a["fell"].dtype == bool and np.all(np.isnan(a["lead_time"][~a["fell"]])), name
    assert summary["n_rollouts"] == n and summary["n_states_labelled"] == n * t
    assert set(summary["predictors"]) == {"capjax", "cp_convex_hull", "cp_support_polygon"}
  # the saved labels are the engine's and the baselines' answers on the saved states
  cat = lambda key: np.concatenate([arrays[s][key].reshape((-1,) + arrays[s][key].shape[2:]) for s in cmjx.SCENES])
  contacts = capjax.Contacts(points=cat("points"), normals=cat("normals"), mu=cat("mu"), mask=cat("mask"))
  res = capjax.capturability(cat("com"), cat("com_vel"), contacts, cat("mass"))
  np.testing.assert_array_equal(res.status, cat("status"))
  np.testing.assert_allclose(res.margin, cat("margin"), rtol=1e-9, atol=1e-12)
  hull = capjax.capture_point_margin(cat("com"), cat("com_vel"), contacts, "convex_hull")
  np.testing.assert_allclose(hull, cat("cp_margin_convex_hull"), atol=1e-9)
