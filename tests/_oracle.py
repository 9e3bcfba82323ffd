"""Runs the float64 reference over many states, on all cores (spawned workers)."""

from __future__ import annotations

import multiprocessing as mp
import os

import numpy as np


def _one(args):
  from capjax.reference import reference_capturability

  com, vel, pts, nrm, mu, mask, mass, rate = args
  r = reference_capturability(com, vel, pts[mask], nrm[mask], mu[mask], mass=mass, angular_momentum_rate_max=rate)
  return r.status, r.capturable, r.margin, r.alpha_end, r.dalpha_end, r.stop_time


def run_reference(com, com_vel, points, normals, mu, mask=None, processes=None, mass=1.0,
                  angular_momentum_rate_max=0.0):
  """Reference results for a batch: dict of arrays (status as strings)."""
  com, com_vel, points, normals, mu = map(np.asarray, (com, com_vel, points, normals, mu))
  mask = np.ones(points.shape[:2], bool) if mask is None else np.asarray(mask)
  mu = np.broadcast_to(mu, points.shape[:2])
  jobs = [(com[i], com_vel[i], points[i], normals[i], mu[i], mask[i], mass, angular_momentum_rate_max)
          for i in range(len(com))]
  processes = processes or min(os.cpu_count() or 1, 4)
  if processes > 1 and len(jobs) > 50:
    with mp.get_context("spawn").Pool(processes) as pool:
      out = pool.map(_one, jobs, chunksize=max(1, len(jobs) // (8 * processes)))
  else:
    out = [_one(j) for j in jobs]
  keys = ("status", "capturable", "margin", "alpha_end", "dalpha_end", "stop_time")
  return {k: np.array([o[i] for o in out]) for i, k in enumerate(keys)}


def _robustness(args):
  from capjax.reference import reference_robustness

  com, pts, nrm, mu, mask, mass = args
  return reference_robustness(com, pts[mask], nrm[mask], mu[mask], mass)


def _support(args):
  from capjax.reference import reference_support_polygon

  pts, nrm, mu, mask, n_dir = args
  return reference_support_polygon(pts[mask], nrm[mask], mu[mask], n_directions=n_dir)


def pool_map(fn, jobs, processes=None):
  """``[fn(j) for j in jobs]`` on all cores (spawned workers) when worth it."""
  processes = processes or min(os.cpu_count() or 1, 4)
  if processes > 1 and len(jobs) > 50:
    with mp.get_context("spawn").Pool(processes) as pool:
      return pool.map(fn, jobs, chunksize=max(1, len(jobs) // (8 * processes)))
  return [fn(j) for j in jobs]


def run_robustness(com, points, normals, mu, mask, mass):
  """Reference robustness LP of each state (NumPy arrays with a leading batch)."""
  return np.array(pool_map(_robustness, list(zip(com, points, normals, mu, mask, mass))))


def run_support_polygons(points, normals, mu, mask, n_directions=720):
  """Reference support polygons (a list of ``(V, 2)`` arrays)."""
  return pool_map(_support, [(p, n, m, k, n_directions) for p, n, m, k in zip(points, normals, mu, mask)])
