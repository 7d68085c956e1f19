"""The numpy model: closure, round trips, Jacobians, structure, errors."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from spfinger.kinematics import FingerModel, LimitError, LoopClosureError, UnreachableError
from spfinger.kinematics.params import N_PARAMS, PARAM_NAMES
from tests.conftest import box_samples


def axis(model: FingerModel, joint: str) -> np.ndarray:
    """The joint's unit axis from the parameter file's tilts, written out here: the drawn
    axis e turned by t = |(a, b)| towards a·u + b·z (u = y for flexion, x for abduction)."""
    a, b = model.params.axis_angles[("q1", "q2", "beta", "q3", "q4").index(joint)]
    e, u = (np.array([0.0, 1, 0]), np.array([1.0, 0, 0])) if joint == "q1" else \
        (np.array([1.0, 0, 0]), np.array([0.0, 1, 0]))
    t = np.hypot(a, b)
    if t == 0:
        return e
    return np.cos(t) * e + np.sin(t) * (a * u + b * np.array([0.0, 0, 1])) / t


def turn(n: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues: the rotation matrix by ``angle`` about the unit axis n."""
    K = np.array([[0, -n[2], n[1]], [n[2], 0, -n[0]], [-n[1], n[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def loop_residuals(model: FingerModel, m, q) -> np.ndarray:
    """The four loop equations of docs/kinematics.md written out directly (independent of the
    solver's reduced forms), about each joint's axis as tilted: rod length minus the
    distance between its ends, mm."""
    g = model.params.vectors
    L = model.params.lengths
    o = model.params.offsets
    q1, q2, q3, q4, b = q
    n1, n2, nb, n3, n4 = (axis(model, j) for j in ("q1", "q2", "beta", "q3", "q4"))
    Rp = turn(n1, q1) @ turn(n2, q2)
    A = Rp @ g["OA"]
    B = A + Rp @ turn(nb, b) @ g["AB"]
    S2 = g["P2"] + (m[1] - o[1]) * np.array([0, 0, 1])
    S3 = g["P3"] + (m[2] - o[2]) * np.array([0, 0, 1])
    C = g["OA"] + turn(nb, b) @ g["AC"]
    F = g["OD"] + turn(n3, q3) @ g["DF"]
    E = g["OD"] + g["DE"]
    H = g["OD"] + turn(n3, q3) @ (g["DG"] + turn(n4, q4) @ g["GH"])
    return np.array([np.linalg.norm(S2 - A) - L["l2"], np.linalg.norm(S3 - B) - L["l3"],
                     np.linalg.norm(F - C) - L["l4"], np.linalg.norm(H - E) - L["l5"]])


def proximal(model: FingerModel, q1: float, q2: float) -> np.ndarray:
    """The proximal frame's rotation in the base frame."""
    return turn(axis(model, "q1"), q1) @ turn(axis(model, "q2"), q2)


def tip_direct(model: FingerModel, q) -> np.ndarray:
    g = model.params.vectors
    n3, n4 = axis(model, "q3"), axis(model, "q4")
    return proximal(model, q[0], q[1]) @ (
        g["OD"] + turn(n3, q[2]) @ (g["DG"] + turn(n4, q[3]) @ g["GI"]))


def test_home_is_straight_finger(nominal_model):
    ev = nominal_model.evaluate(nominal_model.params.offsets)
    np.testing.assert_allclose(ev.joints[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(ev.tip[0], [0, 0, 93.0], atol=1e-12)


def test_loops_close_and_tip_matches_serial_chain(model):
    M = box_samples(model, 300)
    ev = model.evaluate(M)
    assert np.all(ev.margin < 1.0)
    for m, q, x in zip(M, ev.joints, ev.tip, strict=True):
        assert np.max(np.abs(loop_residuals(model, m, q))) < 1e-10
        np.testing.assert_allclose(x, tip_direct(model, q), atol=1e-10)
    assert np.all(np.abs(ev.joints[:, 0] - model.r * (M[:, 0] - model.o[0])) < 1e-15)


def test_m2q_q2m_round_trip(model):
    M = box_samples(model, 2000, seed=1)
    Q = model.joints_from_motors(M)
    np.testing.assert_allclose(model.motors_from_joints(Q), M, atol=1e-9, rtol=0)
    # from (q1, q2, q3) alone, β is taken on the home branch of loop 3: exact where β lies
    # on that side of the loop's turning point
    turn = _beta_turning_point(model)
    side = Q[:, 4] < turn
    assert side.mean() > 0.9
    np.testing.assert_allclose(model.motors_from_joints(Q[side, :3]), M[side], atol=1e-9,
                               rtol=0)


def _beta_turning_point(model):
    betas = np.linspace(-1.2, 0.5, 4001)
    # q3 as a function of β through loop 3: find where dq3/dβ changes sign
    n = betas.size
    from spfinger.kinematics import _loops as L

    AC = np.broadcast_to(model.AC, (n, 3))
    Fb, F3 = model._frames0[2], model._frames0[3]
    U3 = L.rotate_about(Fb, np.cos(betas), np.sin(betas), AC, None, None)[0] + model.OA \
        - model.OD
    sol = L.solve_loop(L.in_frame(F3, U3, None)[0], None,
                       L.in_frame(F3, model.DF[None, :], None)[0], None, model.l4, None,
                       model.branches[2])
    d = np.diff(sol.theta)
    i = np.argmax(d > 0) if d[0] < 0 else np.argmax(d < 0)
    return betas[i]


def test_fk_ik_round_trip(model):
    M = box_samples(model, 2000, seed=2)
    X = model.tip_from_motors(M)
    Q = model.joints_from_tip(X)
    X2 = model.tip_from_motors(model.motors_from_joints(Q))
    assert np.max(np.linalg.norm(X2 - X, axis=1)) < 1e-9
    # the solution is the one FK came from wherever the IK is unique: q3 past the straight
    # pose (|p(q3)| peaks there), β on the home side of loop 3's turning point (beyond
    # it two m3 give the same q3, hence the same tip), and away from the abduction axis
    # (within |p_x| of it both roots of the q2 equation are exact solutions)
    peak = model._distal_scan()[0][0]
    Q0 = model.joints_from_motors(M)
    flexed = ((Q0[:, 2] > peak + 1e-6) & (Q0[:, 4] < _beta_turning_point(model) - 1e-6)
              & (np.hypot(X[:, 0], X[:, 2]) > 3.0))
    assert flexed.mean() > 0.85
    np.testing.assert_allclose(Q[flexed], Q0[flexed], atol=1e-9)
    Mi = model.motors_from_tip(X[flexed])
    np.testing.assert_allclose(Mi, M[flexed], atol=1e-9)


def test_ik_when_home_sits_before_the_straight_finger(nominal_model):
    # a calibrated geometry can leave home a few mrad into hyperextension, on the rising
    # side of |p(q3)|; the IK table must then start at the maximum, not collapse to one row
    p = nominal_model.params
    v = p.to_vector()
    v[PARAM_NAMES.index("DEy")] -= 0.2
    model = FingerModel(p.with_vector(v))
    grid, radius = model._distal_scan()
    assert model.home_joints[2] < grid[0] - 1e-3          # the case this test is about
    assert grid.size > 1000 and np.all(np.diff(radius) < 0)
    M = box_samples(model, 300, seed=5)
    X = model.tip_from_motors(M)
    Q = model.joints_from_tip(X)
    X2 = model.tip_from_motors(model.motors_from_joints(Q))
    assert np.max(np.linalg.norm(X2 - X, axis=1)) < 1e-9


def test_distal_chain_from_q3(model):
    M = box_samples(model, 200, seed=7)
    Q = model.joints_from_motors(M)
    q4, p, dp = model.distal_from_q3(Q[:, 2])
    np.testing.assert_allclose(q4, Q[:, 3], atol=1e-12)
    X = np.einsum("nij,nj->ni", np.stack([proximal(model, a, b) for a, b in Q[:, :2]]), p)
    np.testing.assert_allclose(X, model.tip_from_motors(M), atol=1e-10)
    h = 1e-6
    fd = (model.distal_from_q3(Q[:, 2] + h)[1] - model.distal_from_q3(Q[:, 2] - h)[1]) / (2 * h)
    np.testing.assert_allclose(dp, fd, atol=1e-6)
    q4_one, p_one, _ = model.distal_from_q3(float(Q[0, 2]))
    assert q4_one.shape == (1,) and p_one.shape == (1, 3)


def _central(f, x, h):
    cols = []
    for j in range(x.size):
        e = np.zeros_like(x)
        e[j] = h
        cols.append((f(x + e) - f(x - e)) / (2 * h))
    return np.stack(cols, axis=-1)


def test_motion_jacobian_against_central_differences(model):
    M = box_samples(model, 40, seed=3)
    J = model.jacobian_tip_motors(M)
    for m, Jm in zip(M, J, strict=True):
        Jfd = _central(model.tip_from_motors, m, 1e-5)
        assert np.max(np.abs(Jm - Jfd)) <= 1e-7 * np.max(np.abs(Jm))


def test_param_jacobian_against_central_differences(model):
    M = box_samples(model, 6, seed=4)[-6:]
    D = model.jacobian_tip_params(M)
    p0 = model.p

    def tips(p):
        return FingerModel(model.params.with_vector(p).replace(
            branches=model.branches)).tip_from_motors(M)

    Dfd = _central(lambda p: tips(p).ravel(), p0, 1e-5).reshape(M.shape[0], 3, N_PARAMS)
    assert np.max(np.abs(D - Dfd)) <= 1e-7 * np.max(np.abs(D))
    # the offsets, the ratio and the axis tilts are in it and matter
    for name in ("o1", "o2", "o3", "abduction_ratio", "tilt_q1_a", "tilt_q2_b", "tilt_q4_a"):
        j = PARAM_NAMES.index(name)
        assert np.max(np.abs(D[:, :, j])) > 1e-3


def test_structure_q3_depends_on_beta_only_and_q4_on_q3(model):
    M = box_samples(model, 200, seed=5)
    ev = model.evaluate(M, motor_jacobian=True, param_jacobian=True)
    dQ = ev.d_joints_d_motors
    dQp = ev.d_joints_d_params
    beta_row, q3_row, q4_row = dQ[:, 4], dQ[:, 2], dQ[:, 3]
    # dq3/dM is parallel to dβ/dM (q3 = f(β)), dq4/dM parallel to dq3/dM (q4 = g(q3))
    assert np.max(np.abs(np.cross(beta_row, q3_row))) < 1e-12
    assert np.max(np.abs(np.cross(q3_row, q4_row))) < 1e-12
    # the loop-1/2 parameters reach q3 only through β: same ratio as for the motors
    idx = [PARAM_NAMES.index(n) for n in ("P2x", "P2z", "P3y", "l2", "l3", "o2", "o3")]
    ratio = q3_row[:, 2] / beta_row[:, 2]
    np.testing.assert_allclose(dQp[:, 2, idx], ratio[:, None] * dQp[:, 4, idx], atol=1e-10)
    # q1 is direct drive: only m1 moves it
    np.testing.assert_allclose(dQ[:, 0], np.tile([model.r, 0, 0], (len(M), 1)), atol=0)


def test_jacobian_singular_at_straight_finger(nominal_model):
    smin, cond = nominal_model.singularity(nominal_model.params.offsets)
    assert smin < 1e-6 * 100 and cond > 1e6
    _smin2, cond2 = nominal_model.singularity([0.1, -9.0, -6.0])
    assert cond2 < 100


def test_single_and_batch_agree(model):
    M = box_samples(model, 5, seed=6)
    Xb = model.tip_from_motors(M)
    for m, x in zip(M, Xb, strict=True):
        assert model.tip_from_motors(m).shape == (3,)
        # a matrix product of one row may round differently from one of five
        np.testing.assert_allclose(model.tip_from_motors(m), x, rtol=0, atol=1e-12)
    assert model.jacobian_tip_motors(M[0]).shape == (3, 3)
    assert model.jacobian_tip_params(M[0]).shape == (3, N_PARAMS)


def test_non_closing_pose_raises_typed_error(nominal_model):
    with pytest.raises(LoopClosureError) as exc:
        nominal_model.tip_from_motors([0.0, 30.0, 0.0])
    assert exc.value.loop == 1 and exc.value.gap_mm > 0
    assert "loop 1" in str(exc.value) and "mm" in str(exc.value)
    batch = np.array([[0, 0, 0], [0, 0, 60.0], [0, 0, 0]])
    with pytest.raises(LoopClosureError) as exc:
        nominal_model.evaluate(batch)
    assert exc.value.index == 1 and exc.value.loop == 2
    ev = nominal_model.evaluate(batch, on_fail="mask")
    assert ev.failed_loop.tolist() == [0, 2, 0]
    assert np.isnan(ev.tip[1]).all() and np.isfinite(ev.tip[[0, 2]]).all()


def test_clamped_open_loops_are_continuous_with_exact_jacobians(nominal_model):
    model = nominal_model
    # loop 2 opens as m3 passes its closable end: walk across the boundary
    m3 = np.linspace(5.0, 60.0, 400)
    M = np.column_stack([np.zeros_like(m3), np.full_like(m3, -5.0), m3])
    ev = model.evaluate(M, on_fail="clamp", motor_jacobian=True, param_jacobian=True)
    mask = model.evaluate(M, on_fail="mask")
    opened = ev.failed_loop > 0
    assert opened.any() and not opened.all()
    np.testing.assert_array_equal(ev.failed_loop, mask.failed_loop)
    np.testing.assert_array_equal(ev.tip[~opened], mask.tip[~opened])
    assert np.isfinite(ev.tip).all() and np.isfinite(ev.d_tip_d_params).all()
    # no jump where the loop opens: steps there are as small as the closed side's
    i = int(np.argmax(opened))
    steps = np.linalg.norm(np.diff(ev.tip, axis=0), axis=1)
    assert steps[i - 1] < 20 * np.median(steps[:i - 1])
    # on the open side the Jacobians are those of the dead-centre configuration
    Mo = M[opened][5:8]

    def tip(m):
        return model.evaluate(m[None, :], on_fail="clamp").tip[0]

    for m, Jm in zip(Mo, ev.d_tip_d_motors[opened][5:8], strict=True):
        np.testing.assert_allclose(Jm, _central(tip, m, 1e-6), atol=1e-6 * np.abs(Jm).max())

    def tips(p):
        return FingerModel(model.params.with_vector(p).replace(branches=model.branches)) \
            .evaluate(Mo, on_fail="clamp").tip

    D = model.evaluate(Mo, on_fail="clamp", param_jacobian=True).d_tip_d_params
    Dfd = _central(lambda p: tips(p).ravel(), model.p, 1e-6).reshape(len(Mo), 3, N_PARAMS)
    assert np.max(np.abs(D - Dfd)) <= 1e-5 * np.max(np.abs(D))


def test_unreachable_point_and_limits(nominal_model):
    with pytest.raises(UnreachableError, match="outside the workspace"):
        nominal_model.joints_from_tip([0, 0, 120.0])
    with pytest.raises(UnreachableError, match="motor limits"):
        nominal_model.motors_from_tip([10.0, -20.0, 70.0])
    with pytest.raises(LimitError, match="m2"):
        nominal_model.check_limits([[0, 0, 0], [0, -30.0, 0]])
    assert nominal_model.within_limits([[0, 0, 0], [0, -30.0, 0]]).tolist() == [True, False]


_LIM = None


def _limits():
    global _LIM
    if _LIM is None:
        from spfinger.kinematics import nominal_params

        _LIM = nominal_params().limits
    return _LIM


@settings(max_examples=200, deadline=None)
@given(st.tuples(*(st.floats(0.0, 1.0) for _ in range(3))))
def test_property_inside_limits(u):
    from tests.conftest import perturbed_params

    global _PM
    try:
        model = _PM
    except NameError:
        model = _PM = FingerModel(perturbed_params())
    lim = model.params.limits
    m = lim[:, 0] + np.array(u) * (lim[:, 1] - lim[:, 0])
    ev = model.evaluate(m, motor_jacobian=True)
    q = ev.joints[0]
    assert np.max(np.abs(loop_residuals(model, m, q))) < 1e-10
    assert np.max(ev.margin) < 1.0
    X = ev.tip[0]
    X2 = model.tip_from_motors(model.motors_from_joints(model.joints_from_tip(X)))
    assert np.linalg.norm(X2 - X) < 1e-9
    np.testing.assert_allclose(model.motors_from_joints(q), m, atol=1e-9)


@pytest.mark.parametrize("deg", [1.0, 3.0])
def test_ik_reaches_every_pose_of_a_tilted_finger(nominal_model, deg):
    """Near full reach a point is at the same distance slightly hyperextended and flexed;
    as drawn both sides reach it, tilted only one may (the flexed side missed 73 of 200 000
    random poses at 1° before the IK tried the other one). Every pose comes back, both
    batched and one at a time."""
    from spfinger.kinematics.params import TILT_INDEX

    p = nominal_model.params
    v = p.to_vector()
    phi = np.random.default_rng(1).uniform(0, 2 * np.pi, 5)
    v[TILT_INDEX:] = np.radians(deg) * np.column_stack([np.cos(phi), np.sin(phi)]).ravel()
    model = FingerModel(p.with_vector(v))
    M = box_samples(model, 40000, seed=0)
    X = model.tip_from_motors(M)
    Q = model.joints_from_tip(X)                      # raises if any point is refused
    assert np.max(np.linalg.norm(model.tip_from_motors(model.motors_from_joints(Q)) - X,
                                 axis=1)) < 1e-9
    other = np.flatnonzero(np.abs(Q[:, 2] - model.joints_from_motors(M)[:, 2]) > 1e-6)
    assert other.size > 0                             # the case this test is about occurs
    one = model.one_pose
    for i in other[:60]:
        m_one = one.motors_from_tip(X[i], check_limits=False)
        np.testing.assert_allclose(model.tip_from_motors(m_one), X[i], atol=1e-9)
