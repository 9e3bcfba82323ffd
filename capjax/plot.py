"""Figures of the capturability geometry (opt-in: ``import capjax.plot`` imports matplotlib).

What the paper draws, for one state or a batch:

* the contacts and their linearized friction cones in 3-D
  (:func:`plot_contacts_3d`), and the top view of the support polygon and the
  capture point (:func:`plot_support_polygon`);
* the ``(alpha, ddalpha)`` polygon of Fig. 2 (eq. 11): the feasible CoM
  accelerations along the velocity direction ``v`` as a function of the distance
  travelled along it, bounded by ``ddalpha_min(alpha)`` and ``ddalpha_max(alpha)``
  (:func:`alpha_polygon` computes it, :func:`plot_alpha_polygon` draws it), and
  the trajectory the algorithm integrates along those bounds in the phase plane
  ``(alpha, dalpha)`` (:func:`walk`, :func:`plot_phase`); :func:`plot_algorithm`
  does all of it for one state;
* the decision tree of Fig. 3 with the branch each state took
  (:func:`plot_decision`, :func:`plot_status_counts`);
* series the notebooks and studies show: a quantity over time per rollout
  (:func:`plot_over_time`), the margin along a push (:func:`plot_margin_along`),
  the contact-placement objective (:func:`plot_contact_search`), and a drawing
  of a MuJoCo scene from its geoms where no renderer is available
  (:func:`plot_mujoco_scene`).

Every ``plot_*`` function draws one thing on ``ax`` (a new figure when ``None``)
and returns the Axes; every axis it draws is labelled with its unit and every
Axes gets a title that says what it shows. Computations return NumPy results
and draw nothing, so they can be tested and reused.

The polygon and the walks are computed by :mod:`capjax.alpha_polygon` (no matplotlib needed);
this module draws them.
"""

from __future__ import annotations

from typing import Optional, Sequence

import jax
import matplotlib.pyplot as plt
import numpy as np

from capjax import baselines, cones
from capjax.alpha_polygon import AlphaPolygon, Envelope, Walk, _walks_for, alpha_polygon, walk
from capjax.capturability import capturability
from capjax.types import GRAVITY, Config, Contacts, Result, Status

__all__ = [
    "Envelope", "AlphaPolygon", "Walk", "alpha_polygon", "walk",
    "plot_contacts_3d", "plot_support_polygon", "plot_alpha_polygon", "plot_phase", "plot_algorithm",
    "plot_decision", "plot_status_counts", "plot_over_time", "plot_margin_along", "plot_contact_search",
    "plot_mujoco_scene", "decision_path", "close", "ALPHA_LABEL", "DDALPHA_LABEL", "DALPHA_LABEL", "MARGIN_LABEL",
]

_GRAVITY = GRAVITY
_MIN_COLOR, _MAX_COLOR, _S_COLOR = "tab:blue", "tab:orange", "tab:green"
#: Axis labels shared by the polygon's figures.
ALPHA_LABEL = "alpha: distance along v from the initial CoM [m]"
DDALPHA_LABEL = "ddalpha: CoM acceleration along v [m/s^2]"
DALPHA_LABEL = "dalpha: CoM speed along v [m/s]"
MARGIN_LABEL = "margin [>0: m/s^2 of deceleration left, <0: m/s not killed]"


def _axes(ax, figsize=(6.0, 4.5), projection=None):
  """``ax``, or the Axes of a new figure."""
  if ax is not None:
    return ax
  fig = plt.figure(figsize=figsize)
  return fig.add_subplot(projection=projection)


def _np(x):
  return np.asarray(jax.device_get(x))


def _one_state(contacts: Contacts, *arrays):
  """Host copies of one state's contacts (active ones only) and arrays; rejects batches."""
  points = _np(contacts.points)
  if points.ndim != 2:
    raise ValueError(f"one state at a time: contacts.points must be (K, 3), got {points.shape}; pick a state with "
                     "jax.tree_util.tree_map(lambda x: x[i], state)")
  keep = _np(contacts.mask).astype(bool)
  return (points[keep], _np(contacts.normals)[keep], _np(cones.generators(contacts))[keep],
          *[None if a is None else _np(a).reshape(-1) for a in arrays])


def _window(polygon: AlphaPolygon, walks: Sequence[Walk], result: Optional[Result]):
  """The alpha interval worth showing [m]: the start, the walks' ends, S and the engine's end, padded.

  The polygon's ends are included where they are near (within the span of the
  rest, plus 0.1 m): they matter where a walk runs into them (C2).
  """
  core = [0.0] + [w.alpha[-1] for w in walks] + list(polygon.static)
  if result is not None:
    core.append(float(result.alpha_end))
  core = np.asarray(core, float)
  core = np.clip(core[np.isfinite(core)], *polygon.alpha_range)
  lo, hi = core.min(), core.max()
  reach = (hi - lo) + 0.1
  ends = polygon.feasible[np.isfinite(polygon.feasible)]
  near = ends[(ends >= lo - reach) & (ends <= hi + reach)]
  lo, hi = min(lo, *near, lo), max(hi, *near, hi)
  pad = 0.08 * max(hi - lo, 0.05)
  return max(lo - pad, polygon.alpha_range[0]), min(hi + pad, polygon.alpha_range[1])


def _status_name(result: Optional[Result]) -> str:
  return "" if result is None else Status(int(result.status)).name


# ---------------------------------------------------------------------------
# Contacts, cones, support polygon.


def plot_contacts_3d(contacts: Contacts, com=None, com_vel=None, *, cone_length: float = 0.15,
                     velocity_time: float = 0.3, ax=None, title: Optional[str] = None):
  """The contact points, their normals and the 4 generators of each friction pyramid, in 3-D.

  Args:
    contacts: one state's :class:`capjax.Contacts`, ``(K, ...)`` (masked slots skipped).
    com: ``(3,)`` CoM position [m], drawn if given.
    com_vel: ``(3,)`` CoM velocity [m/s], drawn as the travel of ``velocity_time`` [s].
    cone_length: drawn length of normals and generators [m].
    ax: a 3-D Axes (``projection="3d"``) or ``None``.
  """
  ax = _axes(ax, (6.0, 5.5), "3d")
  points, normals, gens, com, com_vel = _one_state(contacts, com, com_vel)
  ax.scatter(*points.T, color="k", s=12, label="contact points")
  if points.size:
    g = gens.reshape(-1, 3) * cone_length
    base = np.repeat(points, gens.shape[1], axis=0)
    ax.quiver(*base.T, *g.T, color="tab:red", alpha=0.5, linewidth=0.8, arrow_length_ratio=0.0,
              label="friction-cone generators (4 per point)")
    ax.quiver(*points.T, *(normals * cone_length).T, color="k", linewidth=1.2, arrow_length_ratio=0.2,
              label="normals")
  pts = [points]
  if com is not None:
    ax.scatter(*com, color=_MIN_COLOR, s=60, marker="o", label="CoM")
    pts.append(com[None])
    if com_vel is not None:
      d = com_vel * velocity_time
      ax.quiver(*com, *d, color=_MIN_COLOR, linewidth=2, arrow_length_ratio=0.15,
                label=f"CoM velocity (travel in {velocity_time:g} s)")
      pts.append((com + d)[None])
  _equal_3d(ax, np.concatenate(pts + [points + normals * cone_length]))
  ax.set_xlabel("x [m]")
  ax.set_ylabel("y [m]")
  ax.set_zlabel("z [m]")
  ax.set_title(title or f"{len(points)} contact points and their friction pyramids")
  ax.legend(loc="upper left", fontsize=7)
  return ax


def _equal_3d(ax, pts):
  """Equal scales on the three axes around the points ``(M, 3)``."""
  pts = np.asarray(pts, float).reshape(-1, 3)
  pts = pts[np.all(np.isfinite(pts), -1)]
  if not pts.size:
    return
  mid = 0.5 * (pts.min(0) + pts.max(0))
  r = 0.5 * max(float(np.max(pts.max(0) - pts.min(0))), 0.1)
  ax.set_xlim(mid[0] - r, mid[0] + r)
  ax.set_ylim(mid[1] - r, mid[1] + r)
  ax.set_zlim(mid[2] - r, mid[2] + r)
  ax.set_box_aspect((1, 1, 1))


def _polygon_xy(poly) -> np.ndarray:
  """The ``(count, 2)`` vertices of one :class:`capjax.Polygon`."""
  return _np(poly.vertices)[: int(poly.count)]


def plot_support_polygon(contacts: Contacts, com=None, com_vel=None, *, gravity=_GRAVITY, polygon=None, ax=None,
                         title: Optional[str] = None):
  """Top view: the contact points, their convex hull, the support polygon, the CoM and the capture point.

  The support polygon (:func:`capjax.support_polygon`) is the set of CoM ground
  positions that allow static equilibrium; the capture point is
  ``c_xy + dc_xy / omega`` (eq. 14, :func:`capjax.capture_point`). The legend
  gives the capture point's signed distance to both regions [m], positive
  inside (the paper's two baselines).

  Args:
    contacts: one state's :class:`capjax.Contacts` ``(K, ...)``.
    com: ``(3,)`` [m]; com_vel: ``(3,)`` [m/s] (the capture point needs both).
    polygon: a precomputed support polygon of these contacts.
  """
  ax = _axes(ax, (5.5, 5.0))
  points, *_ = _one_state(contacts)
  hull_poly = baselines.convex_hull(contacts)
  sp = polygon if polygon is not None else baselines.support_polygon(contacts, gravity)
  hull, sp_xy = _polygon_xy(hull_poly), _polygon_xy(sp)
  if len(sp_xy) >= 3:
    ax.fill(*sp_xy.T, color=_S_COLOR, alpha=0.25, label="support polygon (static equilibrium)")
  elif len(sp_xy):
    ax.plot(*sp_xy.T, color=_S_COLOR, lw=3, label="support polygon (degenerate)")
  if len(hull):
    closed = np.concatenate([hull, hull[:1]])
    ax.plot(*closed.T, "k--", lw=1, label="convex hull of the contacts")
  ax.scatter(points[:, 0], points[:, 1], color="k", s=14, zorder=3, label="contact points")
  if com is not None:
    com = _np(com).reshape(3)
    ax.scatter(*com[:2], color=_MIN_COLOR, marker="o", s=50, zorder=4, label="CoM (ground projection)")
    if com_vel is not None:
      com_vel = _np(com_vel).reshape(3)
      cp = _np(baselines.capture_point(com, com_vel, contacts, gravity))
      m_hull = float(baselines.capture_point_margin(com, com_vel, contacts, gravity=gravity, polygon=hull_poly))
      m_sp = float(baselines.capture_point_margin(com, com_vel, contacts, gravity=gravity, polygon=sp))
      ax.annotate("", xy=cp, xytext=com[:2], arrowprops=dict(arrowstyle="->", color=_MIN_COLOR))
      ax.scatter(*cp, color="tab:red", marker="*", s=160, zorder=5,
                 label=f"capture point: {m_hull:+.3f} m to hull, {m_sp:+.3f} m to support")
  ax.set_aspect("equal", adjustable="datalim")
  ax.set_xlabel("x [m]")
  ax.set_ylabel("y [m]")
  ax.set_title(title or "top view: support polygon and capture point")
  ax.legend(loc="best", fontsize=7)
  return ax


# ---------------------------------------------------------------------------
# The polygon and the walks.


def plot_alpha_polygon(polygon: AlphaPolygon, walks: Sequence[Walk] = (), result: Optional[Result] = None, *,
                       ax=None, title: Optional[str] = None):
  """The ``(alpha, ddalpha)`` polygon (Fig. 2) with the parts of its bounds the walks rode.

  Draws the feasible region between ``ddalpha_min(alpha)`` and
  ``ddalpha_max(alpha)`` with their breakpoints, the static interval ``S`` on the
  ``ddalpha = 0`` axis, and each walk (from :func:`walk`) as a thick stretch of
  its bound from ``alpha = 0`` to where it ended, its pieces' starts marked.
  With ``result`` (the engine's :class:`capjax.Result` of the same state) the
  engine's ``alpha_end`` is marked.
  """
  ax = _axes(ax)
  x, lo, hi = polygon.alpha, polygon.ddalpha_min, polygon.ddalpha_max
  xmin, xmax = _window(polygon, walks, result)
  view = (x >= xmin) & (x <= xmax)
  finite = np.concatenate([lo[view][np.isfinite(lo[view])], hi[view][np.isfinite(hi[view])], [0.0]])
  y0, y1 = finite.min(), finite.max()
  pad = 0.1 * max(y1 - y0, 1.0)
  ylim = (y0 - pad, y1 + pad)
  clip = lambda y: np.clip(y, *ylim)
  ax.fill_between(x, clip(lo), clip(hi), where=np.isfinite(lo) | np.isfinite(hi), color="0.85",
                  label="feasible (alpha, ddalpha)")
  for env, y, color, name in ((polygon.lower, lo, _MIN_COLOR, "ddalpha_min(alpha)"),
                              (polygon.upper, hi, _MAX_COLOR, "ddalpha_max(alpha)")):
    suffix = " = -inf" if env.unbounded and env.sign < 0 else (" = +inf" if env.unbounded else "")
    ax.plot(x, clip(y), color=color, lw=1.2, label=name + suffix)
    inner = env.breaks[1:-1]
    if inner.size:
      ax.plot(inner, clip(env(inner)), "o", color=color, ms=3)
  s = polygon.static
  if np.all(np.isfinite(s)):
    ax.plot(s, [0.0, 0.0], color=_S_COLOR, lw=5, solid_capstyle="butt",
            label=f"S = [{s[0]:.3f}, {s[1]:.3f}] m (ddalpha = 0 feasible)")
  for w in walks:
    env, color = (polygon.lower, _MIN_COLOR) if w.bound == "min" else (polygon.upper, _MAX_COLOR)
    stop = w.alpha[-1]
    if w.bound == "min" and _status_name(result) == "C1":
      stop = min(stop, float(result.alpha_end))  # the engine's walk ends at the C1 point
    if stop > w.alpha[0] and not env.unbounded:
      xs, ys = env.segment(w.alpha[0], stop, 64)
      ax.plot(xs, clip(ys), color=color, lw=4, alpha=0.6, label=f"walk on ddalpha_{w.bound}")
      starts = w.piece_alpha[w.piece_alpha <= stop]
      ax.plot(starts, clip(env(starts)), "s", color=color, ms=5, mfc="white")
  if result is not None:
    ax.axvline(float(result.alpha_end), color="k", ls=":", lw=1,
               label=f"engine: alpha_end = {float(result.alpha_end):.3f} m ({_status_name(result)})")
  ax.axhline(0.0, color="k", lw=0.6)
  ax.axvline(0.0, color="k", lw=0.6)
  ax.set_xlim(xmin, xmax)
  ax.set_ylim(*ylim)
  ax.set_xlabel(ALPHA_LABEL)
  ax.set_ylabel(DDALPHA_LABEL)
  ax.set_title(title or "(alpha, ddalpha) polygon of feasible accelerations (Fig. 2)")
  ax.legend(loc="best", fontsize=7)
  return ax


def plot_phase(polygon: AlphaPolygon, walks: Sequence[Walk], result: Optional[Result] = None, *, ax=None,
               title: Optional[str] = None):
  """The trajectories the algorithm integrates, in the phase plane ``(alpha, dalpha)``.

  Each walk starts at ``(0, |com_vel|)``; squares mark where a new linear piece
  of its bound begins. ``S`` is shaded and the polygon's closed ends (C2 beyond)
  are dashed. With ``result``, the engine's end ``(alpha_end, dalpha_end)`` is
  starred (with its status and margin), and the min-walk is dashed past it
  (after a C1 the speed only grows).
  """
  ax = _axes(ax)
  s = polygon.static
  if np.all(np.isfinite(s)):
    ax.axvspan(s[0], s[1], color=_S_COLOR, alpha=0.15, label="static interval S")
  for end, closed in zip(polygon.feasible, polygon.closed):
    if closed:
      ax.axvline(end, color="k", ls="--", lw=1)
  if polygon.closed.any():
    ax.plot([], [], "k--", lw=1, label="end of the polygon (C2 beyond)")
  a_end = None if result is None else float(result.alpha_end)
  for w in walks:
    color = _MIN_COLOR if w.bound == "min" else _MAX_COLOR
    name = f"walk on ddalpha_{w.bound} (Alg. {1 if w.bound == 'min' else 2})"
    cut = w.alpha.size
    if w.bound == "min" and a_end is not None and _status_name(result) == "C1":
      cut = int(np.searchsorted(w.alpha, a_end + 1e-12))
      ax.plot(w.alpha[cut - 1:], w.dalpha[cut - 1:], color=color, ls="--", lw=1,
              label="past C1: no deceleration left")
    ax.plot(w.alpha[:cut], w.dalpha[:cut], color=color, lw=2, label=name)
    ax.plot(w.piece_alpha, w.piece_dalpha, "s", color=color, ms=5, mfc="white")
  if result is not None:
    ax.plot([a_end], [float(result.dalpha_end)], "*", color="tab:red", ms=14, mec="k", zorder=5,
            label=f"engine: {_status_name(result)}, margin {float(result.margin):+.3f}")
  ax.axhline(0.0, color="k", lw=0.6)
  xmin, xmax = _window(polygon, walks, result)
  ax.set_xlim(xmin, xmax)
  ax.set_ylim(bottom=min(0.0, ax.get_ylim()[0]))
  ax.set_xlabel(ALPHA_LABEL)
  ax.set_ylabel(DALPHA_LABEL)
  ax.set_title(title or "the trajectory the algorithm integrates (phase plane)")
  ax.legend(loc="best", fontsize=7)
  return ax


def plot_algorithm(com, com_vel, contacts: Contacts, gravity=_GRAVITY, *, result: Optional[Result] = None, axes=None,
                   n: int = 201, config: Config = Config(), title: Optional[str] = None):
  """One state's polygon (:func:`plot_alpha_polygon`) and walks (:func:`plot_phase`), side by side.

  Runs the engine on the state unless ``result`` is given, computes the polygon
  and the walks of Fig. 3's branch (the min-walk; the max-walk up to ``s_min``
  when the min-walk stopped before ``S``). The titles start with ``title`` (if
  given) and the engine's status. Returns the two Axes.
  """
  if axes is None:
    _, axes = plt.subplots(1, 2, figsize=(13, 4.6))
  if result is None:
    result = capturability(com, com_vel, contacts, None, gravity, config=config)
  poly = alpha_polygon(com, com_vel, contacts, gravity, n=n, config=config)
  walks = _walks_for(poly)
  name = f"{title} ({_status_name(result)})" if title else _status_name(result)
  plot_alpha_polygon(poly, walks, result, ax=axes[0], title=f"{name}: (alpha, ddalpha) polygon (Fig. 2)")
  plot_phase(poly, walks, result, ax=axes[1], title=f"{name}: the walk in (alpha, dalpha)")
  return axes


# ---------------------------------------------------------------------------
# The decision tree (Fig. 3).

# (key, text, parent, statuses that end here). Leaves take one row each, top to
# bottom in this order; a branch sits at the mean row of its children.
_TREE = (
    ("walk", "walk on ddalpha_min (Alg. 1)", None, ()),
    ("C1", "C1: ddalpha_min >= 0, gamma >= 0", "walk", (Status.C1,)),
    ("C2", "C2: no feasible ddalpha", "walk", (Status.C2,)),
    ("C3", "C3: dalpha = 0 (stopped)", "walk", ()),
    ("C3.1", "C3.1: stopped in S", "C3", (Status.C3_1,)),
    ("C3.2", "C3.2: stopped before S", "C3", ()),
    ("C3.2.1", "C3.2.1: ddalpha_max reaches S", "C3.2", (Status.C3_2_1,)),
    ("C3.2.2", "C3.2.2: ddalpha_max stops first", "C3.2", (Status.C3_2_2,)),
    ("C3.3", "C3.3: stopped beyond S", "C3", ()),
    ("C3.3+", "restart with -v stops in S", "C3.3", (Status.C3_3_CAPTURABLE,)),
    ("C3.3-", "restart with -v falls", "C3.3", (Status.C3_3_NOT_CAPTURABLE,)),
    ("C3.3?", "unsettled (max_reversals)", "C3.3", (Status.C3_3,)),
    ("noS", "S is empty", "C3", (Status.NO_STATIC_REGION,)),
    ("unb", "ddalpha_min = -inf: stops at once", "walk", (Status.UNBOUNDED_DECELERATION,)),
)
_OFF_TREE = (Status.ZERO_VELOCITY, Status.MAX_ITERATIONS, Status.INVALID_INPUT, Status.NO_CONTACT)
_CAPTURABLE = (Status.C3_1, Status.C3_2_1, Status.C3_3_CAPTURABLE, Status.UNBOUNDED_DECELERATION)
_UNKNOWN = (Status.C3_3, Status.MAX_ITERATIONS)


def decision_path(status) -> list:
  """The keys of :data:`_TREE`'s nodes from the root to the leaf of ``status`` (empty if off the tree)."""
  parent = {k: p for k, _, p, _ in _TREE}
  leaf = [k for k, _, _, ss in _TREE if int(status) in [int(s) for s in ss]]
  path = []
  node = leaf[0] if leaf else None
  while node is not None:
    path.append(node)
    node = parent[node]
  return path[::-1]


def _layout():
  """``key -> (column, row)`` of the tree's nodes."""
  children = {k: [c for c, _, p, _ in _TREE if p == k] for k, _, _, _ in _TREE}
  pos, leaves = {}, [0]

  def place(k, depth):
    if not children[k]:
      pos[k] = (depth, -leaves[0])
      leaves[0] += 1
    else:
      rows = [place(c, depth + 1) for c in children[k]]
      pos[k] = (depth, float(np.mean(rows)))
    return pos[k][1]

  place("walk", 0)
  return pos


def _leaf_color(statuses) -> str:
  if any(s in _CAPTURABLE for s in statuses):
    return "#b7e4b0"
  if any(s in _UNKNOWN for s in statuses):
    return "0.8"
  return "#f4b6b0" if statuses else "#cfe0f5"


def plot_decision(status, *, ax=None, title: Optional[str] = None):
  """The decision tree of Fig. 3 with the branch taken.

  Args:
    status: one :class:`capjax.Status` (its path is highlighted) or an array of
      them (a batch: every node gives how many states passed through it).

  Leaves are green where capturable, red where not, grey where unknown; nodes
  no state reached are faded. Statuses outside the tree (zero velocity,
  iteration caps, invalid input) are counted below it.
  """
  ax = _axes(ax, (13.0, 7.0))
  codes = np.asarray(status).reshape(-1).astype(int)
  single = np.ndim(status) == 0
  counts = {int(s): int(np.sum(codes == int(s))) for s in Status}
  children = {k: [c for c, _, p, _ in _TREE if p == k] for k, _, _, _ in _TREE}
  statuses = {k: ss for k, _, _, ss in _TREE}

  def total(k):
    return sum(counts[int(s)] for s in statuses[k]) + sum(total(c) for c in children[k])

  pos = _layout()
  on_path = set(decision_path(codes[0])) if single else {k for k in pos if total(k) > 0}
  boxes = {}
  for k, text, parent, ss in _TREE:
    label = text + (" <- this state" if single and ss and k in on_path else "")
    label += "" if single else f"\nn = {total(k)}"
    live = k in on_path
    boxes[k] = ax.text(*pos[k], label, ha="center", va="center", fontsize=8, alpha=1.0 if live else 0.4,
                       bbox=dict(boxstyle="round,pad=0.3", fc=_leaf_color(ss), ec="k" if live else "0.7",
                                 lw=1.5 if live else 0.6))
  for k, _, parent, _ in _TREE:
    if parent is not None:
      live = k in on_path
      # Anchored to the boxes themselves: from the parent's right edge to the child's left edge.
      ax.annotate("", xy=(0.0, 0.5), xycoords=boxes[k], xytext=(1.0, 0.5), textcoords=boxes[parent],
                  arrowprops=dict(arrowstyle="->", color="k" if live else "0.75", lw=2.0 if live else 0.8,
                                  shrinkA=4, shrinkB=4))
  off = ", ".join(s.name + ("" if single else f" {counts[int(s)]}") for s in _OFF_TREE)
  if single and int(codes[0]) in [int(s) for s in _OFF_TREE]:
    off = f"this state: {Status(int(codes[0])).name}"
  rows = [p[1] for p in pos.values()]
  ax.text(1.5, min(rows) - 1.1, "off the tree: " + off, ha="center", va="center", fontsize=8)
  ax.set_xlim(-0.55, 3.55)
  ax.set_ylim(min(rows) - 1.6, max(rows) + 0.7)
  ax.set_xticks(range(4), ["Algorithm 1:\nwalk", "how the walk\nended", "the stop\nvs. S", "Algorithm 2 /\nreversal"])
  ax.set_yticks([])
  for side in ("top", "right", "left"):
    ax.spines[side].set_visible(False)
  ax.set_xlabel("stage of the algorithm (Fig. 3)")
  ax.set_ylabel("branch (n: number of states)")
  if title is None:
    title = (f"decision tree (Fig. 3): this state ended in {Status(int(codes[0])).name}" if single
             else f"decision tree (Fig. 3): where {codes.size} states ended")
  ax.set_title(title)
  return ax


def plot_status_counts(status, *, ax=None, title: Optional[str] = None):
  """A bar per :class:`capjax.Status` present in ``status`` (any shape): how many states ended there."""
  ax = _axes(ax, (6.5, 4.0))
  codes = np.asarray(status).reshape(-1).astype(int)
  present = [s for s in Status if np.any(codes == int(s))]
  n = [int(np.sum(codes == int(s))) for s in present]
  colors = [_leaf_color((s,)) for s in present]
  y = np.arange(len(present))
  ax.barh(y, n, color=colors, edgecolor="k")
  for yi, ni in zip(y, n):
    ax.text(ni, yi, f" {ni} ({100 * ni / codes.size:.1f}%)", va="center", fontsize=8)
  ax.set_yticks(y, [s.name for s in present])
  ax.invert_yaxis()
  ax.set_xlim(0, 1.25 * max(n + [1]))
  ax.set_xlabel("states [count]")
  ax.set_ylabel("Result.status [Fig. 3 branch]")
  ax.set_title(title or f"statuses of {codes.size} states (green: capturable, red: not)")
  return ax


# ---------------------------------------------------------------------------
# Series: rollouts, pushes, contact placement.


def plot_over_time(time, values, fell=None, *, ylabel: str, ax=None, title: Optional[str] = None,
                   symlog: Optional[float] = None, fall_time=None):
  """One line per rollout of ``values (n, T)`` over ``time (T,)`` [s], red where it fell, blue where not.

  Args:
    ylabel: the quantity and its unit (required: every axis says its unit).
    symlog: a symmetric-log y axis, linear within ``+-symlog``.
    fall_time: ``(n,)`` [s]; the fall is crossed on each fallen line.
  """
  ax = _axes(ax, (6.5, 4.0))
  t, y = _np(time), _np(values)
  fell = np.zeros(y.shape[0], bool) if fell is None else _np(fell).astype(bool)
  for i in range(y.shape[0]):
    ax.plot(t, y[i], color="tab:red" if fell[i] else _MIN_COLOR, lw=0.9, alpha=0.8)
    if fell[i] and fall_time is not None and np.isfinite(fall_time[i]):
      k = min(int(np.searchsorted(t, fall_time[i] - 1e-9)), len(t) - 1)
      ax.plot(t[k], y[i, k], "kx", ms=6)
  ax.plot([], [], color="tab:red", label=f"fell ({int(fell.sum())})")
  ax.plot([], [], color=_MIN_COLOR, label=f"did not fall ({int((~fell).sum())})")
  if symlog:
    ax.set_yscale("symlog", linthresh=symlog)
  ax.set_xlabel("time after the push [s]")
  ax.set_ylabel(ylabel)
  ax.set_title(title or f"{ylabel.split(' [')[0]} over time, {y.shape[0]} rollouts")
  ax.legend(loc="best", fontsize=8)
  return ax


def plot_margin_along(s, margin, status=None, *, s_star=None, ax=None, title: Optional[str] = None,
                      xlabel: str = "push size s along d [m/s]"):
  """The margin of ``com_vel + s d`` against ``s`` (a push study), coloured by status.

  Args:
    s: ``(m,)`` push sizes [m/s]; margin: ``(m,)`` the engine's margins there.
    status: ``(m,)`` their :class:`capjax.Status` codes (one colour each).
    s_star: the largest capturable push found (e.g. :func:`capjax.studies.max_push`), drawn as a line.
  """
  ax = _axes(ax, (6.5, 4.0))
  s, m = _np(s), _np(margin)
  codes = np.zeros(s.shape, int) if status is None else _np(status).astype(int)
  for c in np.unique(codes):
    sel = codes == c
    ax.plot(s[sel], m[sel], ".", ms=4, label=Status(int(c)).name if status is not None else "margin")
  if s_star is not None:
    ax.axvline(float(s_star), color="k", ls="--", lw=1, label=f"largest capturable push {float(s_star):.4f} m/s")
  ax.axhline(0.0, color="k", lw=0.6)
  ax.set_xlabel(xlabel)
  ax.set_ylabel(MARGIN_LABEL)
  ax.set_title(title or "capturability margin along a push")
  ax.legend(loc="best", fontsize=8)
  return ax


def plot_contact_search(grid, result=None, *, ax=None, title: Optional[str] = None,
                        value_label: str = "objective: mean clipped margin"):
  """The contact-placement objective on a grid (:func:`capjax.studies.grid_search_contact`) and an optimizer's path.

  Args:
    grid: a :class:`capjax.studies.GridResult`.
    result: a :class:`capjax.studies.ContactResult` (its iterates are drawn).
  """
  ax = _axes(ax, (6.5, 5.0))
  xs, zs, values = _np(grid.xs), _np(grid.zs), _np(grid.values)
  im = ax.pcolormesh(xs, zs, values, shading="nearest", cmap="viridis")
  ax.figure.colorbar(im, ax=ax, label=value_label + " [m/s^2 or m/s]")
  gp = _np(grid.p)
  ax.plot(*gp, "x", color="orange", ms=11, mew=2, label=f"grid best: {float(grid.value):.3f}")
  if result is not None:
    hp = _np(result.history_p)
    ax.plot(hp[:, 0], hp[:, 1], "w.-", lw=1, ms=3, label="optax iterates")
    ax.plot(*hp[0], "wo", ms=7, label=f"start: {float(result.value0):.3f}")
    ax.plot(*_np(result.p), "r*", ms=14, label=f"optax best: {float(result.value):.3f}")
  ax.set_xlabel("hand position along the wall [m]")
  ax.set_ylabel("hand height [m]")
  ax.set_title(title or "where to put the hand: objective and the optimizer's path")
  ax.legend(loc="lower right", fontsize=8)
  return ax


# ---------------------------------------------------------------------------
# A MuJoCo scene without a renderer.


def _box_edges(center, rot, half):
  """The 12 edges ``(12, 2, 3)`` of a box [m]."""
  s = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
  corners = center + (s * half) @ rot.T
  pairs = [(a, b) for a in range(8) for b in range(a + 1, 8) if np.sum(s[a] != s[b]) == 1]
  return np.array([[corners[a], corners[b]] for a, b in pairs])


def plot_mujoco_scene(model, data, *, contacts: Optional[Contacts] = None, ax=None, title: Optional[str] = None,
                      floor_half: float = 1.0):
  """A stick drawing of a MuJoCo scene from its geoms: where no offscreen renderer is available.

  Capsules and cylinders are segments, spheres and ellipsoids points, boxes
  wireframes; a plane is drawn as a square of half size ``floor_half`` [m]
  where its size is 0 (infinite). Robot geoms (those of the tree with the first
  free joint) are blue, the environment grey; ``contacts`` (e.g. from
  :func:`capjax.mjx.centroidal_state`) are red.

  Args:
    model: ``mujoco.MjModel``; data: ``mujoco.MjData`` after ``mj_forward``.
  """
  import mujoco  # only here: capjax.plot does not need MuJoCo otherwise

  from capjax.mjx.bridge import robot_geoms

  ax = _axes(ax, (6.0, 6.0), "3d")
  robot = robot_geoms(model)
  gt = mujoco.mjtGeom
  pts = []
  for g in range(model.ngeom):
    kind, size = int(model.geom_type[g]), np.asarray(model.geom_size[g])
    c, rot = np.asarray(data.geom_xpos[g]), np.asarray(data.geom_xmat[g]).reshape(3, 3)
    color = _MIN_COLOR if robot[g] else "0.55"
    if kind in (gt.mjGEOM_CAPSULE, gt.mjGEOM_CYLINDER):
      ends = np.stack([c - size[1] * rot[:, 2], c + size[1] * rot[:, 2]])
      ax.plot(*ends.T, color=color, lw=max(1.0, 60 * size[0]), solid_capstyle="round")
      pts.append(ends)
    elif kind == gt.mjGEOM_BOX:
      for e in _box_edges(c, rot, size):
        ax.plot(*e.T, color=color, lw=0.8)
      pts.append(c[None])
    elif kind == gt.mjGEOM_PLANE:
      half = np.where(size[:2] > 0, size[:2], floor_half)
      for e in _box_edges(c, rot, np.array([half[0], half[1], 0.0]))[::2]:
        ax.plot(*e.T, color=color, lw=0.6, alpha=0.6)
    else:
      ax.scatter(*c, color=color, s=max(4.0, 4000 * size[0] ** 2))
      pts.append(c[None])
  if contacts is not None:
    p = _np(contacts.points)[_np(contacts.mask).astype(bool)]
    ax.scatter(*p.T, color="tab:red", s=20, label=f"{len(p)} contact points")
    ax.legend(loc="upper left", fontsize=8)
  robot_pts = np.asarray(data.xipos)[np.asarray(model.body_rootid) != 0] if model.nbody > 1 else np.zeros((0, 3))
  _equal_3d(ax, np.concatenate(pts + [robot_pts]) if pts else robot_pts)
  ax.set_xlabel("x [m]")
  ax.set_ylabel("y [m]")
  ax.set_zlabel("z [m]")
  ax.set_title(title or "the scene's geoms (blue: robot, grey: environment)")
  return ax


def close(ax_or_fig=None) -> None:
  """Closes the figure of ``ax_or_fig`` (an Axes, an array of them or a Figure), or all figures."""
  if ax_or_fig is None:
    plt.close("all")
    return
  first = np.asarray(ax_or_fig, dtype=object).reshape(-1)[0]
  plt.close(first.figure if hasattr(first, "figure") else first)
