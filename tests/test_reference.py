"""Tests of the independent float64 reference (capjax.reference).

Three kinds of evidence, none of which can pass by accident:

* the 400 labelled states of tests/data (an outside method: cdd
  H-representation + DOP853 integration);
* hand-made scenes with closed-form answers (flat-ground LIPM, tilted
  friction cones, hanging CoM, vertical motion), one per status of the
  decision tree, including C3.2.1 / C3.2.2 built on purpose;
* the closed-form piece integration against scipy's solve_ivp, and the whole
  walk against a numerical integration whose right-hand side is an LP solved
  at every step (no pieces at all), on scenes with per-contact mu, given
  tangents and a tilted gravity.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import linprog

from capjax.reference import (
    STATUSES,
    ReferenceResult,
    integrate_lds,
    reference_capturability,
    reference_generators,
    reference_static_equilibrium,
)

G = 9.81
DATA = Path(__file__).resolve().parent / "data" / "capturability_cases.npz"
SETTINGS = ("s2c", "s2", "s3", "s4")
CASE_TO_STATUS = {"C1": "C1", "C2": "C2", "C3.1": "C3.1", "C3.3": "C3.3",
                  "unbounded-decel": "UNBOUNDED_DECELERATION"}
LABEL_TO_CAPTURABLE = {"capturable": True, "not_capturable": False, "unhandled": False}


def close(a, b, rel=1e-9, abs_=1e-12):
    return abs(a - b) <= rel * abs(b) + abs_


# ---------------------------------------------------------------------------
# Scene helpers
# ---------------------------------------------------------------------------
def rect(x1, x2, y1, y2, z=0.0, n=(0.0, 0.0, 1.0)):
    """4 corner points of an axis-aligned rectangle at height z, one normal."""
    P = np.array([[x1, y1, z], [x2, y1, z], [x2, y2, z], [x1, y2, z]], float)
    return P, np.tile(np.asarray(n, float), (4, 1))


def lipm(x0, d, mu=1.0, h=1.0, x1=0.0, x2=0.2, **kw):
    """Flat foot x in [x1, x2], |y| <= 0.07; CoM at (x0, 0, h) moving +x at d.

    With the 4-generator pyramid (t1 = -x, t2 = -y) the friction limit along
    x is |ddx| <= mu/sqrt(2) g, and the zero-moment condition gives the
    linear inverted pendulum: ddalpha in [g/h (alpha + x0 - x2), g/h (alpha + x0 - x1)].
    """
    P, N = rect(x1, x2, -0.07, 0.07)
    return reference_capturability([x0, 0.0, h], [d, 0.0, 0.0], P, N, mu, **kw)


def load_data():
    if not DATA.exists():
        pytest.skip(f"test data not found at {DATA}")
    return np.load(DATA)


def data_state(d, s, i):
    return dict(com=d[s + "_com"][i], com_vel=d[s + "_com_vel"][i], points=d[s + "_points"][i],
                normals=d[s + "_normals"][i], mu=float(d[s + "_mu"][i]))


# ---------------------------------------------------------------------------
# Friction cones and static equilibrium
# ---------------------------------------------------------------------------
def test_generators_conventions():
    mu = 0.6
    n = np.array([[0.0, 0.0, 2.0], [0.0, 1.0, 0.0], [0.3, -0.2, 0.9]])
    U = reference_generators(n, mu)
    assert U.shape == (3, 4, 3)
    np.testing.assert_allclose(np.linalg.norm(U, axis=2), 1.0, rtol=0, atol=1e-15)
    nh = n / np.linalg.norm(n, axis=1, keepdims=True)
    # every generator lies on the circular cone of half-angle atan(mu)
    cos = np.einsum("kgi,ki->kg", U, nh)
    np.testing.assert_allclose(np.sqrt(1 - cos**2) / cos, mu, rtol=1e-12)
    # n = z: t1 = z x y = -x, t2 = z x t1 = -y; order (+,+), (+,-), (-,+), (-,-)
    k = mu / math.sqrt(2)
    expect = np.array([[-k, -k, 1], [-k, k, 1], [k, -k, 1], [k, k, 1]])
    expect /= np.linalg.norm(expect, axis=1, keepdims=True)
    np.testing.assert_allclose(U[0], expect, atol=1e-15)
    # n = y: n x y = 0 -> fallback t1 = y x x = -z, t2 = y x (-z) = -x
    expect = np.array([[-k, 1, -k], [k, 1, -k], [-k, 1, k], [k, 1, k]])
    expect /= np.linalg.norm(expect, axis=1, keepdims=True)
    np.testing.assert_allclose(U[1], expect, atol=1e-15)
    # given tangents are projected orthogonally to n: (1, 0, 0.5) -> t1 = x
    Ut = reference_generators(n[:1], [mu], tangents=[[1.0, 0.0, 0.5]])
    expect = np.array([[k, k, 1], [k, -k, 1], [-k, k, 1], [-k, -k, 1]])
    expect /= np.linalg.norm(expect, axis=1, keepdims=True)
    np.testing.assert_allclose(Ut[0], expect, atol=1e-15)


def test_static_equilibrium():
    P, N = rect(0.0, 0.2, -0.07, 0.07)
    assert reference_static_equilibrium([0.1, 0.0, 1.0], P, N, 0.5)
    assert reference_static_equilibrium([0.199, 0.069, 1.0], P, N, 0.5)
    assert not reference_static_equilibrium([0.201, 0.0, 1.0], P, N, 0.5)
    assert not reference_static_equilibrium([0.1, 0.08, 1.0], P, N, 0.5)
    assert not reference_static_equilibrium([0.1, 0.0, 1.0], P, N, 0.5, mask=np.zeros(4, bool))
    # a vertical wall alone cannot hold the CoM (no horizontal force to balance)
    Pw, Nw = rect(0.0, 0.2, -0.07, 0.07, z=0.0, n=(1.0, 0.0, 0.0))
    assert not reference_static_equilibrium([0.1, 0.0, 1.0], Pw, Nw, 0.5)
    # tilted gravity moves the support region: CoM above the far edge falls
    assert reference_static_equilibrium([0.15, 0.0, 1.0], P, N, 0.5, gravity=(0.3, 0, -9.81))
    assert not reference_static_equilibrium([0.15, 0.0, 1.0], P, N, 0.5, gravity=(1.0, 0, -9.81))


# ---------------------------------------------------------------------------
# Outside test data
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("setting", SETTINGS)
def test_testdata(setting):
    d = load_data()
    errors = []
    n = d[setting + "_com"].shape[0]
    for i in range(n):
        st = data_state(d, setting, i)
        r = reference_capturability(mass=float(d[setting + "_mass"][i]), **st)
        case = str(d[setting + "_case"][i])
        label = str(d[setting + "_label"][i])
        margin = float(d[setting + "_margin"][i])
        alpha_end = float(d[setting + "_alpha_end"][i])
        dalpha_end = float(d[setting + "_dalpha_end"][i])
        msg = (f"{setting}[{i}]: case {case} label {label} margin {margin!r} alpha_end {alpha_end!r} | "
               f"ref {r.status} cap {r.capturable} margin {r.margin!r} alpha_end {r.alpha_end!r}")
        if r.status != CASE_TO_STATUS[case] or r.capturable != LABEL_TO_CAPTURABLE[label]:
            errors.append("status " + msg)
            continue
        if math.isfinite(margin):
            if not close(r.margin, margin, 1e-6, 1e-8):
                errors.append("margin " + msg)
        elif case == "unbounded-decel" and r.margin != math.inf:
            errors.append("margin " + msg)
        if math.isfinite(alpha_end) and not close(r.alpha_end, alpha_end, 1e-6, 1e-8):
            errors.append("alpha_end " + msg)
        if math.isfinite(dalpha_end) and not close(r.dalpha_end, dalpha_end, 1e-6, 1e-8):
            errors.append("dalpha_end " + msg)
    assert not errors, f"{len(errors)} mismatches:\n" + "\n".join(errors)


def test_result_fields_consistent():
    d = load_data()
    for s in SETTINGS:
        for i in range(0, 100, 7):
            st = data_state(d, s, i)
            r = reference_capturability(**st)
            assert isinstance(r, ReferenceResult) and r.status in STATUSES
            v = st["com_vel"] / np.linalg.norm(st["com_vel"])
            np.testing.assert_allclose(r.final_com, st["com"] + r.alpha_end * v, atol=1e-15)
            np.testing.assert_allclose(r.final_com_vel, r.dalpha_end * v, atol=1e-15)
            if r.capturable:
                assert r.margin >= 0 and r.dalpha_end == 0.0
            else:
                assert r.margin <= 0
            assert r.n_lps >= 1 and r.stop_time >= 0
            if r.status in ("C1", "C2"):
                assert r.margin == -r.dalpha_end
            with pytest.raises(Exception):
                r.status = "C1"  # frozen


# ---------------------------------------------------------------------------
# Invariances
# ---------------------------------------------------------------------------
def _pick_states(d, per_case=2):
    picked, seen = [], {}
    for s in SETTINGS:
        for i, case in enumerate(d[s + "_case"]):
            case = str(case)
            if seen.get(case, 0) < per_case:
                seen[case] = seen.get(case, 0) + 1
                picked.append((s, i))
    return picked


def test_mass_invariance():
    d = load_data()
    for s, i in _pick_states(d, 1):
        st = data_state(d, s, i)
        ref = reference_capturability(mass=1.0, **st)
        for mass in (75.0, 1e4):
            r = reference_capturability(mass=mass, **st)
            assert r.status == ref.status and r.margin == ref.margin and r.alpha_end == ref.alpha_end
            assert r.stop_time == ref.stop_time
    with pytest.raises(ValueError):
        reference_capturability(mass=0.0, **data_state(d, "s2", 0))


def test_translation_invariance():
    d = load_data()
    shift = np.array([1000.0, -500.0, 3.0])
    for s, i in _pick_states(d, 3):
        st = data_state(d, s, i)
        ref = reference_capturability(**st)
        st["com"] = st["com"] + shift
        st["points"] = st["points"] + shift
        r = reference_capturability(**st)
        tag = f"{s}[{i}] {ref.status}"
        assert r.status == ref.status, tag
        if math.isfinite(ref.margin):
            assert close(r.margin, ref.margin, 1e-8, 1e-10), tag
        else:
            assert r.margin == ref.margin, tag
        assert close(r.alpha_end, ref.alpha_end, 1e-8, 1e-10), tag
        np.testing.assert_allclose(r.final_com - shift, ref.final_com, atol=1e-9)


# ---------------------------------------------------------------------------
# Hand-made scenes with closed-form answers
# ---------------------------------------------------------------------------
def test_zero_velocity():
    P, N = rect(0.0, 0.2, -0.07, 0.07)
    r = reference_capturability([0.1, 0.0, 1.0], [0.0, 0.0, 0.0], P, N, 0.5)
    assert r.status == "ZERO_VELOCITY" and r.capturable and r.margin == 0.0
    assert r.alpha_end == 0.0 and r.dalpha_end == 0.0 and r.stop_time == 0.0
    np.testing.assert_array_equal(r.final_com, [0.1, 0.0, 1.0])
    r = reference_capturability([0.3, 0.0, 1.0], [1e-10, 0.0, 0.0], P, N, 0.5)
    assert r.status == "ZERO_VELOCITY" and not r.capturable and r.margin == 0.0
    # just above the threshold it is a real walk: from x = 0.3 the CoM falls (C1)
    r = reference_capturability([0.3, 0.0, 1.0], [1e-6, 0.0, 0.0], P, N, 0.5)
    assert r.status == "C1" and not r.capturable


def test_lipm_c1_and_c31():
    # C1: x0 = 0.1, far edge at 0.2, ddalpha_min = g (alpha - 0.1) reaches 0 at 0.1
    d = 0.5
    r = lipm(0.1, d)
    assert r.status == "C1" and not r.capturable
    assert close(r.alpha_end, 0.1, 1e-9)
    assert close(r.margin, -math.sqrt(d * d - G * 0.01), 1e-9)
    assert r.n_pieces == 1
    # C3.1: orbital energy d^2 < g 0.1^2: stops before the edge
    d = 0.2
    r = lipm(0.1, d)
    root = math.sqrt(0.01 - d * d / G)
    assert r.status == "C3.1" and r.capturable
    assert close(r.alpha_end, 0.1 - root, 1e-9)
    assert close(r.margin, G * root, 1e-9)
    w = math.sqrt(G)
    assert close(r.stop_time, math.atanh(d * w / (G * 0.1)) / w, 1e-9)
    assert close(r.s_min, -0.1, 1e-9) and close(r.s_max, 0.1, 1e-9)
    # friction-limited deceleration first (gamma = 0 piece), then the pendulum:
    # mu = 0.2 -> |ddx| <= 0.1414 g; x0 = 0.0 (CoM over the back edge),
    # ddalpha_min = max(-0.1414 g, g (alpha - 0.2)): switch at alpha = 0.2 - 0.1414
    mu = 0.2
    fr = mu / math.sqrt(2) * G
    a_sw = 0.2 - mu / math.sqrt(2)
    d = 0.5
    v_sw = math.sqrt(d * d - 2 * fr * a_sw)       # speed at the breakpoint
    r = lipm(0.0, d, mu=mu)
    u0 = a_sw - 0.2
    root = math.sqrt(u0 * u0 - v_sw * v_sw / G)
    assert r.status == "C3.1" and r.n_pieces == 2
    assert close(r.alpha_end, 0.2 - root, 1e-9)
    assert close(r.margin, G * root, 1e-9)


@pytest.mark.parametrize("d, status", [(0.5, "C3.2.1"), (0.2, "C3.2.2")])
def test_c32_built_on_purpose(d, status):
    """CoM 0.1 m behind a flat foot [0, 0.2] (outside S = [0.1, 0.3]) moving
    toward it.  ddalpha_min = g (alpha - 0.3) (ZMP at the far edge) stops it
    before S for d < 0.94; ddalpha_max = g (alpha - 0.1) (ZMP at the near
    edge) reaches s_min = 0.1 iff d^2 > g 0.1^2 (orbital energy)."""
    r = lipm(-0.1, d)
    u = math.sqrt(0.09 - d * d / G)
    assert 0.3 - u < 0.1                                   # min walk stops before S
    assert close(r.s_min, 0.1, 1e-9) and close(r.s_max, 0.3, 1e-9)
    assert r.status == status
    w = math.sqrt(G)
    if status == "C3.2.1":
        assert r.capturable
        assert close(r.alpha_end, 0.1, 1e-9) and r.dalpha_end == 0.0
        assert close(r.margin, G * 0.2, 1e-9)              # -ddalpha_min(0.1) = -g (0.1 - 0.3)
        v1 = math.sqrt(d * d - G * 0.01)                   # speed at s_min on the max walk
        assert close(r.stop_time, -math.log(v1 / (d + 0.1 * w)) / w, 1e-9)
    else:
        assert not r.capturable and r.margin == 0.0
        root = math.sqrt(0.01 - d * d / G)
        assert close(r.alpha_end, 0.1 - root, 1e-9)        # where the max walk stops
        assert close(r.stop_time, math.atanh(d * w / (G * 0.1)) / w, 1e-9)
    assert r.n_pieces == 2
    # same scene far from the origin, heavier robot
    shift = np.array([1000.0, -500.0, 3.0])
    P, N = rect(0.0, 0.2, -0.07, 0.07)
    rs = reference_capturability(np.array([-0.1, 0.0, 1.0]) + shift, [d, 0.0, 0.0], P + shift, N,
                                 1.0, mass=75.0)
    assert rs.status == r.status and close(rs.alpha_end, r.alpha_end, 1e-8, 1e-10)
    assert close(rs.margin, r.margin, 1e-8, 1e-10)


def test_unbounded_deceleration_and_vertical_motion():
    P1, N1 = rect(-0.1, 0.1, 0.05, 0.19)
    P2, N2 = rect(-0.1, 0.1, -0.19, -0.05)
    P, N = np.vstack([P1, P2]), np.vstack([N1, N2])
    r = reference_capturability([0.0, 0.0, 0.9], [0.0, 0.0, -0.5], P, N, 0.5)
    assert r.status == "UNBOUNDED_DECELERATION" and r.capturable and r.margin == math.inf
    assert r.alpha_end == 0.0 and r.dalpha_end == 0.0 and r.stop_time == 0.0
    assert r.s_min == -math.inf and r.s_max == math.inf   # g x v = 0: S is the whole line
    # moving straight up: best deceleration is free fall, gamma = 0 exactly
    d = 0.5
    r = reference_capturability([0.0, 0.0, 0.9], [0.0, 0.0, d], P, N, 0.5)
    assert r.status == "C3.1" and r.capturable
    assert close(r.alpha_end, d * d / (2 * G), 1e-12) and close(r.margin, G, 1e-12)
    assert close(r.stop_time, d / G, 1e-12)
    # with the right foot masked the CoM (y = 0) is beside the only foot: the
    # only feasible acceleration is free fall (zero force), ddalpha = +g: C1
    mask = np.r_[np.ones(4, bool), np.zeros(4, bool)]
    r = reference_capturability([0.0, 0.0, 0.9], [0.0, 0.0, -0.5], P, N, 0.5, mask=mask)
    assert r.status == "C1" and r.margin == -0.5 and r.alpha_end == 0.0


def _tilted_foot():
    """Flat foot x in [0, 0.6] whose friction cones are tilted 30 deg toward
    -x, steeper than the pyramid's x-z half-angle phi = atan(mu/sqrt 2):
    every force pushes toward -x, so ddalpha_max <= -g tan(30deg - phi) < 0."""
    th = math.radians(30.0)
    phi = math.atan(0.5 / math.sqrt(2.0))
    P, N = rect(0.0, 0.6, -0.07, 0.07, n=(-math.sin(th), 0.0, math.cos(th)))
    return P, N, th, phi


def test_c2_right_end():
    P, N, th, phi = _tilted_foot()
    # ddalpha_min = g (alpha - 0.5) (ZMP at the far edge); the polygon closes at
    # g (alpha - 0.5) = -g tan(th - phi) with ddalpha < 0: C2, not C1.
    d = 2.0
    r = reference_capturability([0.1, 0.0, 1.0], [d, 0.0, 0.0], P, N, 0.5)
    a_end = 0.5 - math.tan(th - phi)
    assert r.status == "C2" and not r.capturable
    assert close(r.alpha_end, a_end, 1e-9)
    assert close(r.margin, -math.sqrt(d * d + G * ((a_end - 0.5) ** 2 - 0.25)), 1e-9)
    # slower: it stops, but no alpha allows ddalpha = 0
    d = 1.0
    r = reference_capturability([0.1, 0.0, 1.0], [d, 0.0, 0.0], P, N, 0.5)
    assert r.status == "NO_STATIC_REGION" and not r.capturable and r.margin == 0.0
    assert close(r.alpha_end, 0.5 - math.sqrt(0.25 - d * d / G), 1e-9)
    assert math.isnan(r.s_min) and math.isnan(r.s_max)


def test_c2_at_start():
    P, N = rect(0.0, 0.2, -0.07, 0.07)
    # CoM 0.43 m beside the foot moving along x: the ZMP would have to be at
    # y = 0.5 for every alpha, so no ddalpha is feasible
    r = reference_capturability([0.1, 0.5, 1.0], [0.3, 0.0, 0.0], P, N, 0.5)
    assert r.status == "C2" and not r.capturable and r.margin == -0.3
    assert r.alpha_end == 0.0 and r.n_pieces == 0
    # no active contact at all
    r = reference_capturability([0.1, 0.0, 1.0], [0.3, 0.0, 0.0], P, N, 0.5, mask=np.zeros(4, bool))
    assert r.status == "C2" and r.margin == -0.3


def test_no_static_region_ceiling():
    # only a ceiling above the CoM (normal down): the CoM moving up can be
    # pushed down without bound, but nothing can hold it against gravity
    P, N = rect(-0.1, 0.1, -0.1, 0.1, z=2.0, n=(0.0, 0.0, -1.0))
    r = reference_capturability([0.0, 0.0, 1.0], [0.0, 0.0, 0.3], P, N, 0.5)
    assert r.status == "NO_STATIC_REGION" and not r.capturable and r.margin == 0.0


def test_c33_hanging():
    """Hands on a ledge 1 m above the CoM (normals up): a pendulum.
    ddalpha_min = -g (alpha + 0.1) (gamma < 0), S = [-0.1, 0.1]; the CoM
    swings past S before stopping: C3.3 (unhandled -> not capturable)."""
    P, N = rect(-0.1, 0.1, -0.1, 0.1, z=1.0)
    d = 1.0
    r = reference_capturability([0.0, 0.0, 0.0], [d, 0.0, 0.0], P, N, 0.5)
    a_zv = -0.1 + math.sqrt(0.01 + d * d / G)
    assert r.status == "C3.3" and not r.capturable and r.margin == 0.0
    assert close(r.alpha_end, a_zv, 1e-9)
    assert close(r.s_min, -0.1, 1e-9) and close(r.s_max, 0.1, 1e-9)
    w = math.sqrt(G)
    assert close(r.stop_time, math.atan2(d * w, G * 0.1) / w, 1e-9)
    # slowly: stops inside S, capturable, margin = g (a_zv + 0.1)
    d = 0.2
    r = reference_capturability([0.0, 0.0, 0.0], [d, 0.0, 0.0], P, N, 0.5)
    a_zv = -0.1 + math.sqrt(0.01 + d * d / G)
    assert r.status == "C3.1" and close(r.alpha_end, a_zv, 1e-9)
    assert close(r.margin, G * (a_zv + 0.1), 1e-9)


def test_mask_tangents_mu_array():
    d = load_data()
    st = data_state(d, "s3", 3)
    K = st["points"].shape[0]
    ref = reference_capturability(**st)
    # masked extra contacts far away == no extra contacts
    extra_p = st["points"] + np.array([3.0, 0.0, 0.0])
    r = reference_capturability(st["com"], st["com_vel"], np.vstack([st["points"], extra_p]),
                                np.vstack([st["normals"], st["normals"]]), st["mu"],
                                mask=np.r_[np.ones(K, bool), np.zeros(K, bool)])
    assert r.status == ref.status and r.margin == ref.margin and r.alpha_end == ref.alpha_end
    # per-contact mu array equal to the scalar, and the default tangents passed explicitly
    n = st["normals"] / np.linalg.norm(st["normals"], axis=1, keepdims=True)
    t1 = np.cross(n, [0.0, 1.0, 0.0])
    r = reference_capturability(st["com"], st["com_vel"], st["points"], st["normals"],
                                np.full(K, st["mu"]), tangents=t1 + 0.3 * n)
    assert r.status == ref.status and close(r.margin, ref.margin, 1e-10, 1e-12)
    assert close(r.alpha_end, ref.alpha_end, 1e-10, 1e-12)
    # tangents rotated by 45 deg about z on flat ground: the friction limit
    # along x becomes mu/sqrt(2) * sqrt(2) = mu; friction-limited case of
    # test_lipm_c1_and_c31 with mu = 0.2 / sqrt(2) rotated gives the same result
    P, N = rect(0.0, 0.2, -0.07, 0.07)
    tang = np.tile([1.0, 1.0, 0.0], (4, 1))
    r45 = reference_capturability([0.0, 0.0, 1.0], [0.5, 0.0, 0.0], P, N, 0.2 / math.sqrt(2),
                                  tangents=tang)
    r0 = lipm(0.0, 0.5, mu=0.2)
    assert r45.status == r0.status == "C3.1"
    assert close(r45.alpha_end, r0.alpha_end, 1e-9) and close(r45.margin, r0.margin, 1e-9)


# ---------------------------------------------------------------------------
# Closed-form piece integration vs solve_ivp
# ---------------------------------------------------------------------------
def _ivp_piece(a0, d0, beta, gamma, abar, t_max):
    def stop(t, y):
        return y[1]
    stop.terminal, stop.direction = True, -1

    def end(t, y):
        return y[0] - abar
    end.terminal, end.direction = True, 1
    # max_step: DOP853 integrates polynomials exactly, so without it a single
    # step can jump over both crossings of alpha = abar.
    sol = solve_ivp(lambda t, y: [y[1], beta + gamma * y[0]], (0.0, t_max), [a0, d0],
                    method="DOP853", rtol=1e-11, atol=1e-13, events=[stop, end], max_step=0.02)
    assert sol.status == 1, "no event reached"
    if sol.t_events[0].size:
        return sol.y_events[0][0][0], 0.0, sol.t_events[0][0], True
    return abar, sol.y_events[1][0][1], sol.t_events[1][0], False


def test_integration_vs_solve_ivp():
    rng = np.random.default_rng(12345)
    n_stop = n_end = 0
    checked = 0
    while checked < 300:
        a0 = rng.uniform(-1, 1)
        d0 = rng.uniform(0.05, 2.0)
        mode = rng.integers(4)
        gamma = [rng.uniform(-30, -0.1), rng.uniform(0.1, 30), 0.0,
                 rng.choice([-1, 1]) * 10 ** rng.uniform(-12, -6)][mode]
        beta = rng.uniform(-10, 10)
        acc = beta + gamma * a0
        if gamma >= 0 and acc >= 0:
            continue  # never integrated by the walks (C1)
        abar = a0 + rng.uniform(0.01, 1.0)
        if gamma > 0 and beta + gamma * abar > 0:
            abar = -beta / gamma  # C1 truncation, as the walk does
        ae, de, t, stopped = integrate_lds(a0, d0, beta, gamma, abar)
        ia, idv, it, istop = _ivp_piece(a0, d0, beta, gamma, abar, 200.0)
        tag = (a0, d0, beta, gamma, abar)
        assert stopped == istop, tag
        assert abs(ae - ia) <= 1e-8 * (1 + abs(ia)), tag
        assert abs(de - idv) <= 1e-8 * (1 + abs(idv)), tag
        assert abs(t - it) <= 1e-8 * (1 + abs(it)), tag
        if stopped:
            assert de == 0.0
            n_stop += 1
        else:
            assert ae == abar
            n_end += 1
        checked += 1
    assert n_stop > 50 and n_end > 50


def test_integration_small_gamma_continuity():
    for beta, d0, L in [(-2.0, 1.0, 10.0), (-2.0, 1.0, 0.1), (-0.5, 0.3, 0.05)]:
        ref = integrate_lds(0.0, d0, beta, 0.0, L)
        for g in (1e-13, -1e-13, 1e-9, -1e-9):
            r = integrate_lds(0.0, d0, beta, g, L)
            assert r[3] == ref[3]
            for x, y in zip(r[:3], ref[:3]):
                assert abs(x - y) <= 1e-7 * (1 + abs(y))


# ---------------------------------------------------------------------------
# Whole walk vs a piece-free integration (LP at every right-hand-side call)
# ---------------------------------------------------------------------------
def _rot(r, p, y):
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return (np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
            @ np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
            @ np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]]))


def _random_scene(rng, gravity):
    P, N, T = [], [], []
    for _ in range(rng.integers(2, 4)):
        pos = rng.uniform([-0.5, -0.5, 0.0], [0.5, 0.5, 0.4])
        R = _rot(*rng.uniform(-0.6, 0.6, 3))
        loc = np.array([[0.1, 0.07, 0], [0.1, -0.07, 0], [-0.1, -0.07, 0], [-0.1, 0.07, 0]])
        P.append(pos + loc @ R.T)
        N.append(np.tile(R[:, 2], (4, 1)))
        T.append(np.tile(R[:, 0], (4, 1)))      # rectangle's own x axis as first tangent
    P, N, T = np.vstack(P), np.vstack(N), np.vstack(T)
    mu = rng.uniform(0.3, 0.9, P.shape[0])
    for _ in range(300):
        c = rng.uniform([-0.4, -0.4, 0.6], [0.4, 0.4, 1.2])
        if reference_static_equilibrium(c, P, N, mu, gravity=gravity, tangents=T):
            return P, N, T, mu, c
    return None


def _lp_ddalpha_min(com, v, P, N, T, mu, gravity):
    """ddalpha_min(alpha) by a fresh LP (written here, independent of core)."""
    U = reference_generators(N, mu, T).reshape(-1, 3)
    r = np.repeat(P - com, 4, axis=0)
    W = np.vstack([U.T, np.cross(r, U).T])
    g = np.asarray(gravity, float)

    def f(alpha):
        A = np.hstack([-np.r_[v, 0, 0, 0][:, None], W])
        b = np.r_[-g, alpha * np.cross(g, v)]
        c = np.zeros(A.shape[1])
        c[0] = 1.0
        res = linprog(c, A_eq=A, b_eq=b, bounds=[(None, None)] + [(0, None)] * W.shape[1],
                      method="highs")
        if res.status == 2:
            # beyond the right end of the polygon: only trial stages of a step
            # that overshoots the C1 event land here; a steep wall makes the
            # step-size control reject them.
            return 1e3
        assert res.status == 0, res.message
        return res.fun
    return f


def test_walk_vs_lp_rhs_integration():
    rng = np.random.default_rng(7)
    gravity = (0.6, -0.3, -9.7)
    done = {"C1": 0, "C3.1": 0}
    for _ in range(200):
        if min(done.values()) >= 2:
            break
        scene = _random_scene(rng, gravity)
        if scene is None:
            continue
        P, N, T, mu, c = scene
        vel = rng.uniform(-1, 1, 3)
        r = reference_capturability(c, vel, P, N, mu, gravity=gravity, tangents=T)
        if r.status not in done or done[r.status] >= 2:
            continue
        done[r.status] += 1
        v = vel / np.linalg.norm(vel)
        f = _lp_ddalpha_min(c, v, P, N, T, mu, gravity)

        def stop(t, y):
            return y[1]
        stop.terminal, stop.direction = True, -1

        def c1(t, y):
            return f(y[0])
        c1.terminal, c1.direction = True, 1
        sol = solve_ivp(lambda t, y: [y[1], f(y[0])], (0.0, 100.0), [0.0, np.linalg.norm(vel)],
                        method="DOP853", rtol=1e-10, atol=1e-12, events=[stop, c1])
        assert sol.status == 1
        if r.status == "C3.1":
            assert sol.t_events[0].size == 1
            a_end = sol.y_events[0][0][0]
            assert abs(r.alpha_end - a_end) <= 1e-6 * abs(a_end) + 1e-8
            assert abs(r.margin + f(a_end)) <= 1e-6 * abs(r.margin) + 1e-8
            assert abs(r.stop_time - sol.t_events[0][0]) <= 1e-6 * sol.t_events[0][0] + 1e-8
        else:
            assert sol.t_events[1].size == 1
            a_end, da_end = sol.y_events[1][0]
            assert abs(r.alpha_end - a_end) <= 1e-6 * abs(a_end) + 1e-8
            assert abs(r.margin + da_end) <= 1e-6 * abs(da_end) + 1e-8
    assert min(done.values()) >= 2, done


def test_integration_near_critical_and_forced_paths():
    # gamma > 0 just below the critical speed: stops (very late) near the
    # saddle alpha = -a/gamma = 1/3; must stay finite
    out = integrate_lds(0.0, 1.0, -3.0 * (1 + 1e-15), 9.0, 10.0)
    assert out[3] and abs(out[0] - 1 / 3) < 1e-6 and math.isfinite(out[2]) and out[2] > 3
    # just above: passes the saddle region and reaches alpha_bar = 0.3 < 1/3
    out = integrate_lds(0.0, 1.0, -3.0 * (1 - 1e-12), 9.0, 0.3)
    assert not out[3] and out[0] == 0.3 and out[1] > 0


def test_fallback_paths(monkeypatch):
    """Force the numerical fallbacks (no slope from the dual LP; no progress
    from the extent LP) once each: the secant step must keep the answer."""
    from capjax.reference import core

    ref = lipm(0.1, 0.2)
    for name in ("slope", "extent"):
        orig = getattr(core._Problem, name)
        calls = {"n": 0}

        def broken(self, *args, _orig=orig, _calls=calls):
            _calls["n"] += 1
            return math.nan if _calls["n"] == 1 else _orig(self, *args)
        monkeypatch.setattr(core._Problem, name, broken)
        before = core._DIAGNOSTICS["secant"]
        r = lipm(0.1, 0.2)
        assert core._DIAGNOSTICS["secant"] == before + 1
        assert r.status == ref.status == "C3.1"
        assert close(r.alpha_end, ref.alpha_end, 1e-7) and close(r.margin, ref.margin, 1e-7)
        monkeypatch.setattr(core._Problem, name, orig)
