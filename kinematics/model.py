"""The finger's loop-closure kinematics (numpy, batched).

Conventions (docs/kinematics.md): base frame O at the MCP joint, finger along +z when straight,
flexion about local x, abduction about base y. Motors ``M = (m1 rad, m2 mm, m3 mm)``,
joints ``Q = (q1, q2, q3, q4, β)`` rad, fingertip ``X`` mm in the base frame.

Every map accepts one pose, shape (3,), or a batch, shape (n, 3), and returns the same
leading shape. A loop that cannot close raises :class:`~spfinger.kinematics.errors.LoopClosureError`
(never NaN), unless the caller asks for a failure mask with ``on_fail="mask"``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

from spfinger.kinematics import _loops as L
from spfinger.kinematics.errors import (
    InputError,
    LimitError,
    LoopClosureError,
    ParameterError,
    UnreachableError,
)
from spfinger.kinematics.params import (
    AXIS_JOINTS,
    N_PARAMS,
    PARAM_NAMES,
    TILT_INDEX,
    VECTOR_NAMES,
    FingerParams,
)

if TYPE_CHECKING:
    from spfinger.kinematics.single import SinglePose

__all__ = ["Evaluation", "FingerModel", "as_triples", "drawn_axis"]

OnFail = Literal["raise", "mask"]
EvalOnFail = Literal["raise", "mask", "clamp"]

_VEC_INDEX = {v: 3 * i for i, v in enumerate(VECTOR_NAMES)}
_LEN_INDEX = {n: PARAM_NAMES.index(n) for n in ("l2", "l3", "l4", "l5")}
_O_INDEX = PARAM_NAMES.index("o1")
_R_INDEX = PARAM_NAMES.index("abduction_ratio")


def as_triples(values: object, what: str = "motors") -> tuple[np.ndarray, bool]:
    """Validate an input of shape (3,) or (n, 3); return a finite (n, 3) array.

    Returns
    -------
    arr : numpy.ndarray, shape (n, 3), float
    single : bool
        True when the input was one triple (callers squeeze their results).
    """
    arr = np.asarray(values, dtype=float)
    single = arr.ndim == 1
    arr = np.atleast_2d(arr)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"{what} must have shape (3,) or (n, 3), got {np.shape(values)}")
    bad = ~np.isfinite(arr)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise InputError(f"{what} must be finite (pose {int(i)})", column=f"{what}[{j}]",
                         value=float(arr[i, j]))
    return arr, single



def drawn_axis(joint: str) -> np.ndarray:
    """The axis (3,) a joint of AXIS_JOINTS turns about as drawn: y for the abduction q1,
    x for the flexion joints."""
    return np.array([0.0, 1.0, 0.0]) if joint == "q1" else np.array([1.0, 0.0, 0.0])


@dataclass(frozen=True)
class Evaluation:
    """Everything one forward pass computes for a batch of n motor triples.

    Attributes
    ----------
    motors : (n, 3) rad, mm, mm.
    joints : (n, 5) ``q1, q2, q3, q4, β`` rad.
    tip : (n, 3) fingertip in the base frame, mm.
    margin : (n, 4) closure margin of each loop, ``|acos argument|`` (< 1 closes; 1 is
        the dead centre where the loop locks).
    failed_loop : (n,) int, 0 where every loop closed, else the first loop that did not
        (only with ``on_fail="mask"``; those rows hold NaN).
    gap : (n,) mm, how far the failing loop is from closing (0 where it closed).
    d_joints_d_motors : (n, 5, 3) or None.
    d_tip_d_motors : (n, 3, 3) or None, the motion Jacobian ``J = ∂X/∂M``.
    d_tip_d_params : (n, 3, 51) or None, the identification Jacobian ``∂X/∂p``.
    """

    motors: np.ndarray
    joints: np.ndarray
    tip: np.ndarray
    margin: np.ndarray
    failed_loop: np.ndarray
    gap: np.ndarray
    d_joints_d_motors: np.ndarray | None = None
    d_tip_d_motors: np.ndarray | None = None
    d_joints_d_params: np.ndarray | None = None
    d_tip_d_params: np.ndarray | None = None


class _Seeds:
    """Tangent seeds of a forward pass: 3 motor columns, then one column per parameter
    seeded (all 51, or a chosen few: a fit of a few parameters pays for those alone)."""

    NONE: _Seeds

    def __init__(self, motors: bool, params: bool | np.ndarray) -> None:
        self.k_m = 3 if motors else 0
        if params is True:
            idx = np.arange(N_PARAMS)
        elif params is False or params is None:
            idx = np.zeros(0, dtype=int)
        else:
            idx = np.asarray(params, dtype=int).ravel()
        self.params = idx.size > 0
        #: column of each of the 51 parameters among the seeds, -1 where not seeded
        self.col = np.full(N_PARAMS, -1)
        self.col[idx] = np.arange(idx.size)
        self.k = self.k_m + idx.size
        self.eye = np.eye(self.k) if self.k else None

    def vec(self, name: str) -> np.ndarray | None:
        """Tangent (1, 3, k) of the constant geometry vector ``name`` (None if no component
        of it is seeded)."""
        if not self.params:
            return None
        cols = self.col[_VEC_INDEX[name] : _VEC_INDEX[name] + 3]
        if np.all(cols < 0):
            return None
        out = np.zeros((1, 3, self.k))
        for c, j in enumerate(cols):
            if j >= 0:
                out[0, c, self.k_m + j] = 1.0
        return out

    def scalar(self, index: int) -> np.ndarray | None:
        """Tangent (k,) of the scalar parameter at ``index`` of the parameter vector."""
        j = self.col[index]
        return self.eye[self.k_m + j] if j >= 0 else None

    def motor(self, i: int) -> np.ndarray | None:
        """Tangent (1, k) of motor reading i."""
        return self.eye[i][None, :] if self.k_m else None


_Seeds.NONE = _Seeds(False, False)


class FingerModel:
    """The kinematic model of one finger (one parameter set).

    Parameters
    ----------
    params : FingerParams
        Geometry, motor calibration, limits. When ``params.branches`` is None the assembly
        mode is derived: in each loop the solution nearest zero at the motor offsets (the
        straight finger), as docs/kinematics.md fixes it.

    Raises
    ------
    ParameterError
        If the geometry cannot close all four loops at the motor offsets.
    """

    def __init__(self, params: FingerParams) -> None:
        self.params = params
        self.p = params.to_vector()
        self._unpack(self.p)
        home = np.asarray(params.offsets, dtype=float)[None, :]
        branches = params.branches
        if branches is None:
            branches = self._derive_branches(home)
        self.branches: tuple[int, int, int, int] = tuple(int(b) for b in branches)  # type: ignore[assignment]
        self._inverse_modes: tuple[float, float, int] | None = None
        self._ik_table: tuple[np.ndarray, np.ndarray] | None = None
        self._one_pose: SinglePose | None = None
        # the home pose on the one-pose path: a fit builds hundreds of models, and the
        # batched evaluation of one pose cost most of their construction
        try:
            self.home_joints = self.one_pose.joints_from_motors(home[0])
            self.home_tip = self.one_pose.tip_from_motors(home[0])
        except LoopClosureError as exc:
            raise ParameterError(f"geometry does not close at the motor offsets: {exc}") from None

    @property
    def _slider_side2(self) -> float:
        return self._inverse()[0]

    @property
    def _slider_side3(self) -> float:
        return self._inverse()[1]

    @property
    def _beta_branch(self) -> int:
        return self._inverse()[2]

    def _inverse(self) -> tuple[float, float, int]:
        """The side of each slider rod and the branch of loop 3 run backwards, which Q2M
        and IK need. Both follow from the home pose, so they are derived rather than
        stored; on first use, since a fit builds hundreds of models that never invert."""
        if self._inverse_modes is None:
            q1, q2, _, _, beta = self.home_joints
            A = self._point_A(np.array([q1]), np.array([q2]))
            B = self._point_B(A, np.array([q1]), np.array([q2]), np.array([beta]))
            self._inverse_modes = (1.0 if self.P2[2] - A[0, 2] >= 0 else -1.0,
                                   1.0 if self.P3[2] - B[0, 2] >= 0 else -1.0,
                                   self._derive_beta_branch(self.home_joints[2], beta))
        return self._inverse_modes

    @property
    def one_pose(self) -> SinglePose:
        """This finger's one-pose maps in plain floats (:class:`SinglePose`, built on first
        use): FK, M2Q, Q2M and IK of a single pose in tens of µs instead of milliseconds."""
        if self._one_pose is None:
            from spfinger.kinematics.single import SinglePose
            self._one_pose = SinglePose(self)
        return self._one_pose

    # -- set-up ----------------------------------------------------------------------------
    def _unpack(self, p: np.ndarray) -> None:
        for v, i in _VEC_INDEX.items():
            setattr(self, v, p[i : i + 3])
        self.l2, self.l3, self.l4, self.l5 = (float(p[_LEN_INDEX[n]])
                                              for n in ("l2", "l3", "l4", "l5"))
        self.o = p[_O_INDEX : _O_INDEX + 3]
        self.r = float(p[_R_INDEX])
        #: the joint axes' tilts (5, 2) rad, AXIS_JOINTS order
        self.tilts = p[TILT_INDEX:].reshape(len(AXIS_JOINTS), 2)
        self.tilted = bool(np.any(self.tilts != 0.0))
        #: each joint's axis frame (None where the axis is as drawn), without tangents
        self._frames0 = tuple(L.AxisFrame(t, j == 0) if np.any(t != 0.0) else None
                              for j, t in enumerate(self.tilts))

    def _frames(self, seeds: _Seeds) -> tuple[L.AxisFrame | None, ...]:
        """The axis frames of q1, q2, β, q3, q4 with the tilts' tangents where seeded."""
        if not seeds.params:
            return self._frames0
        out = []
        for j, t in enumerate(self.tilts):
            sa, sb = seeds.scalar(TILT_INDEX + 2 * j), seeds.scalar(TILT_INDEX + 2 * j + 1)
            out.append(self._frames0[j] if sa is None and sb is None
                       else L.AxisFrame(t, j == 0, (sa, sb)))
        return tuple(out)

    def _derive_branches(self, home: np.ndarray) -> tuple[int, int, int, int]:
        chosen: list[int] = []
        for loop in range(4):
            best = None
            for sign in (1, -1):
                self.branches = (*chosen, sign, *([1] * (3 - loop)))  # type: ignore[assignment]
                ev = self.evaluate(home, on_fail="mask")
                if ev.failed_loop[0] and ev.failed_loop[0] <= loop + 1:
                    raise ParameterError(
                        f"geometry does not close at the motor offsets: loop "
                        f"{ev.failed_loop[0]} is {abs(ev.gap[0]):.4g} mm from closing")
                angle = abs(ev.joints[0, [1, 4, 2, 3][loop]])
                if best is None or angle < best[0]:
                    best = (angle, sign)
            assert best is not None
            chosen.append(best[1])
        return tuple(chosen)  # type: ignore[return-value]

    def _derive_beta_branch(self, q3: float, beta: float) -> int:
        for sign in (1, -1):
            b = self._beta_from_q3(np.array([q3]), sign)
            if abs(b.theta[0] - beta) < 1e-8:
                return sign
        raise ParameterError("loop 3 cannot be inverted at the home pose")

    # -- forward ---------------------------------------------------------------------------
    def evaluate(self, motors: object, *, motor_jacobian: bool = False,
                 param_jacobian: bool | np.ndarray = False, on_fail: EvalOnFail = "raise"
                 ) -> Evaluation:
        """Run M2Q and FK on a batch, optionally with both Jacobians.

        Parameters
        ----------
        motors : array_like, shape (3,) or (n, 3)
            Motor readings (rad, mm, mm).
        motor_jacobian : bool
            Also compute ``∂Q/∂M`` (n, 5, 3) and ``J = ∂X/∂M`` (n, 3, 3).
        param_jacobian : bool or array of int
            Also compute ``∂Q/∂p`` (n, 5, 51) and ``∂X/∂p`` (n, 3, 51), every parameter of
            :data:`~spfinger.kinematics.params.PARAM_NAMES` (offsets, abduction ratio and
            axis tilts included); an index array computes the columns of those parameters
            alone, in its order (n, ·, len(index)).
        on_fail : {"raise", "mask", "clamp"}
            ``"raise"``: a loop that cannot close raises LoopClosureError naming the loop,
            the first failing pose and the gap. ``"mask"``: failing rows are NaN and
            reported in ``failed_loop``. ``"clamp"``: failing rows are reported the same
            way but hold the nearest configuration (each open loop at its dead centre) with
            its Jacobians, continuous across the closing boundary: what a fit stepping
            through geometries where a measured pose locks needs.

        Returns
        -------
        Evaluation
            Always batched (n rows), even for a single input triple.
        """
        M, _ = as_triples(motors)
        n = M.shape[0]
        seeds = _Seeds(motor_jacobian, param_jacobian)
        k, k_m = seeds.k, seeds.k_m
        pvec, pscalar, mseed = seeds.vec, seeds.scalar, seeds.motor

        failed = np.zeros(n, dtype=int)
        gap = np.zeros(n)
        margin = np.zeros((n, 4))

        clamp = on_fail == "clamp"
        F1, F2, Fb, F3, _ = frames = self._frames(seeds)

        def check(loop: int, sol: L.LoopSolution) -> None:
            margin[:, loop - 1] = np.abs(sol.ratio)
            bad = ~(np.abs(sol.ratio) <= 1.0) & (failed == 0)
            if bad.any():
                if on_fail == "raise":
                    i = int(np.argmax(bad))
                    raise LoopClosureError(loop, i if n > 1 else None, M[i], sol.gap[i],
                                           failed=bad)
                failed[bad] = loop
                gap[bad] = sol.gap[bad]

        # q1 = r (m1 - o1)
        d1 = M[:, 0] - self.o[0]
        q1 = self.r * d1
        do1, dr = pscalar(_O_INDEX), pscalar(_R_INDEX)
        dq1 = L.add(None if mseed(0) is None else self.r * mseed(0),
                    None if do1 is None else -self.r * do1[None, :],
                    None if dr is None else d1[:, None] * dr[None, :])
        c1, s1 = np.cos(q1), np.sin(q1)

        def slider(P: np.ndarray, idx: int, name: str) -> tuple[np.ndarray, np.ndarray | None]:
            S = np.repeat(P[None, :], n, axis=0)
            S[:, 2] += M[:, idx] - self.o[idx]
            dz = L.add(mseed(idx), None if pscalar(_O_INDEX + idx) is None
                       else -pscalar(_O_INDEX + idx)[None, :])
            dzv = None
            if dz is not None:
                dzv = np.zeros((n, 3, k))
                dzv[:, 2] = dz
            dS = L.add(pvec(name), dzv)
            return S, dS

        # loop 1: |Ry(-q1) S2 - Rx(q2) OA| = l2, in the J1 frame (rotations about tilted
        # axes: every loop is solved in its joint axis' frame)
        S2, dS2 = slider(self.P2, 1, "P2")
        U1, dU1 = L.rotate_about(F1, c1, s1, S2, dS2, dq1, sign=-1.0, about_y=True)
        U1, dU1 = L.in_frame(F2, U1, dU1)
        V1, dV1 = L.in_frame(F2, self.OA[None, :], pvec("OA"))
        sol = L.solve_loop(U1, dU1, V1, dV1, self.l2,
                           pscalar(_LEN_INDEX["l2"]), self.branches[0], clamp)
        check(1, sol)
        q2, dq2 = sol.theta, sol.dtheta
        c2, s2 = np.cos(q2), np.sin(q2)

        # loop 2: |Rx(-q2) Ry(-q1) S3 - OA - Rx(β) AB| = l3, in the proximal frame
        S3, dS3 = slider(self.P3, 2, "P3")
        T, dT = L.rotate_about(F1, c1, s1, S3, dS3, dq1, sign=-1.0, about_y=True)
        T, dT = L.rotate_about(F2, c2, s2, T, dT, dq2, sign=-1.0)
        U2, dU2 = L.in_frame(Fb, T - self.OA,
                             L.add(dT, None if pvec("OA") is None else -pvec("OA")))
        V2, dV2 = L.in_frame(Fb, self.AB[None, :], pvec("AB"))
        sol = L.solve_loop(U2, dU2, V2, dV2, self.l3,
                           pscalar(_LEN_INDEX["l3"]), self.branches[1], clamp)
        check(2, sol)
        beta, dbeta = sol.theta, sol.dtheta
        cb, sb = np.cos(beta), np.sin(beta)

        # loop 3: |OA + Rx(β) AC - OD - Rx(q3) DF| = l4 (depends on β only)
        AC = self.AC[None, :]       # a constant row broadcasts over the batch
        RAC, dRAC = L.rotate_about(Fb, cb, sb, AC, pvec("AC"), dbeta)
        U3, dU3 = L.in_frame(F3, RAC + (self.OA - self.OD), L.add(
            dRAC, pvec("OA"), None if pvec("OD") is None else -pvec("OD")))
        V3, dV3 = L.in_frame(F3, self.DF[None, :], pvec("DF"))
        sol = L.solve_loop(U3, dU3, V3, dV3, self.l4,
                           pscalar(_LEN_INDEX["l4"]), self.branches[2], clamp)
        check(3, sol)
        q3, dq3 = sol.theta, sol.dtheta
        c3, s3 = np.cos(q3), np.sin(q3)

        # loop 4 and the distal chain (depends on q3 only)
        sol4, tipm, dtipm = self._distal(c3, s3, dq3, seeds, clamp, frames)
        check(4, sol4)
        q4, dq4 = sol4.theta, sol4.dtheta

        # X = Ry(q1) Rx(q2) p(q3)
        w, dw = L.rotate_about(F2, c2, s2, tipm, dtipm, dq2)
        X, dX = L.rotate_about(F1, c1, s1, w, dw, dq1, about_y=True)

        joints = np.stack([q1, q2, q3, q4, beta], axis=1)
        dQ = None
        if k:
            zero = np.zeros((n, k))
            dQ = np.stack([np.broadcast_to(t, (n, k)) if t is not None else zero
                           for t in (dq1, dq2, dq3, dq4, dbeta)], axis=1)
            if dX is None:
                dX = np.zeros((n, 3, k))
            dX = np.broadcast_to(dX, (n, 3, k))
        return Evaluation(
            motors=M, joints=joints, tip=X, margin=margin, failed_loop=failed, gap=gap,
            d_joints_d_motors=None if not motor_jacobian else dQ[:, :, :3],
            d_tip_d_motors=None if not motor_jacobian else dX[:, :, :3],
            d_joints_d_params=None if not seeds.params else dQ[:, :, k_m:],
            d_tip_d_params=None if not seeds.params else dX[:, :, k_m:],
        )

    def _distal(self, c3: np.ndarray, s3: np.ndarray, dq3: np.ndarray | None,
                seeds: _Seeds, clamp: bool = False,
                frames: tuple[L.AxisFrame | None, ...] | None = None
                ) -> tuple[L.LoopSolution, np.ndarray, np.ndarray | None]:
        """Loop 4 and the fingertip in the proximal frame (both depend on q3 only).

        Loop 4 in the middle frame: ``|Rx(-q3) DE - DG - Rx(q4) GH| = l5``; then
        ``p = OD + Rx(q3)(DG + Rx(q4) GI)`` (Rx about each joint's axis as tilted).
        """
        F3, F4 = (frames or self._frames(seeds))[3:]
        DE = self.DE[None, :]
        RDE, dRDE = L.rotate_about(F3, c3, s3, DE, seeds.vec("DE"), dq3, sign=-1.0)
        dDG = seeds.vec("DG")
        U4, dU4 = L.in_frame(F4, RDE - self.DG, L.add(dRDE, None if dDG is None else -dDG))
        V4, dV4 = L.in_frame(F4, self.GH[None, :], seeds.vec("GH"))
        sol = L.solve_loop(U4, dU4, V4, dV4, self.l5,
                           seeds.scalar(_LEN_INDEX["l5"]), self.branches[3], clamp)
        q4, dq4 = sol.theta, sol.dtheta
        c4, s4 = np.cos(q4), np.sin(q4)
        GI = self.GI[None, :]
        w2, dw2 = L.rotate_about(F4, c4, s4, GI, seeds.vec("GI"), dq4)
        w3, dw3 = L.rotate_about(F3, c3, s3, w2 + self.DG, L.add(dw2, dDG), dq3)
        return sol, w3 + self.OD, L.add(dw3, seeds.vec("OD"))

    def distal_from_q3(self, q3: object) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The distal chain as a function of the PIP angle alone (loop 4 couples the DIP).

        Parameters
        ----------
        q3 : float or (n,) rad.

        Returns
        -------
        q4 : (n,) rad, the DIP angle (NaN where loop 4 cannot close).
        tip : (n, 3) mm, the fingertip in the proximal frame, ``OD + Rx(q3)(DG + Rx(q4) GI)``.
        d_tip_d_q3 : (n, 3) mm/rad, its derivative along q3 (through q4).
        """
        q = np.atleast_1d(np.asarray(q3, dtype=float)).ravel()
        sol, p, dp = self._distal(np.cos(q), np.sin(q), np.ones((q.size, 1)), _Seeds.NONE)
        assert dp is not None  # a q3 seed was given
        return sol.theta, p, dp[:, :, 0]

    # -- convenience maps ------------------------------------------------------------------
    def joints_from_motors(self, motors: object) -> np.ndarray:
        """M2Q: motor readings (3,) or (n, 3) → joints ``(q1, q2, q3, q4, β)`` rad."""
        ev = self.evaluate(motors)
        return ev.joints[0] if np.ndim(motors) == 1 else ev.joints

    def tip_from_motors(self, motors: object) -> np.ndarray:
        """FK: motor readings (3,) or (n, 3) → fingertip (3,) or (n, 3) mm, base frame."""
        ev = self.evaluate(motors)
        return ev.tip[0] if np.ndim(motors) == 1 else ev.tip

    def jacobian_tip_motors(self, motors: object) -> np.ndarray:
        """``J = ∂X/∂M``, shape (3, 3) or (n, 3, 3); columns per rad, mm, mm."""
        ev = self.evaluate(motors, motor_jacobian=True)
        J = ev.d_tip_d_motors
        return J[0] if np.ndim(motors) == 1 else J

    def jacobian_tip_params(self, motors: object) -> np.ndarray:
        """``∂X/∂p`` over :data:`~spfinger.kinematics.params.PARAM_NAMES`: (3, 51) or (n, 3, 51)."""
        ev = self.evaluate(motors, param_jacobian=True)
        D = ev.d_tip_d_params
        return D[0] if np.ndim(motors) == 1 else D

    def singularity(self, motors: object) -> tuple[np.ndarray, np.ndarray]:
        """Smallest singular value (mm/unit) and condition number of ``J`` per pose.

        Note that the columns of J mix units (mm/rad and mm/mm); the condition number is
        of J as it is, which is what RMRC inverts.
        """
        J = np.atleast_3d(self.evaluate(motors, motor_jacobian=True).d_tip_d_motors)
        sv = np.linalg.svd(J, compute_uv=False)
        smin = sv[:, -1]
        with np.errstate(divide="ignore"):
            cond = sv[:, 0] / smin
        if np.ndim(motors) == 1:
            return smin[0], cond[0]
        return smin, cond

    # -- inverse: joints → motors (closed form) --------------------------------------------
    def _turn(self, joint: int, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``v`` (n, 3) turned by q (n,) about joint ``joint``'s axis (AXIS_JOINTS index)."""
        v = np.broadcast_to(v, (q.shape[0], 3))
        return L.rotate_about(self._frames0[joint], np.cos(q), np.sin(q), v, None, None,
                              about_y=joint == 0)[0]

    def _to_base(self, q1: np.ndarray, q2: np.ndarray, v: np.ndarray) -> np.ndarray:
        """A vector of the proximal frame in the base frame: ``Ry(q1) Rx(q2) v``."""
        return self._turn(0, q1, self._turn(1, q2, v))

    def _point_A(self, q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
        return self._to_base(q1, q2, self.OA)

    def _point_B(self, A: np.ndarray, q1: np.ndarray, q2: np.ndarray, beta: np.ndarray
                 ) -> np.ndarray:
        return A + self._to_base(q1, q2, self._turn(2, beta, self.AB))

    def _beta_from_q3(self, q3: np.ndarray, sign: int) -> L.LoopSolution:
        F = self._turn(3, q3, self.DF) + self.OD
        Fb = self._frames0[2]
        U = L.in_frame(Fb, F - self.OA, None)[0]
        V = L.in_frame(Fb, self.AC[None, :], None)[0]
        return L.solve_loop(U, None, V, None, self.l4, None, sign)

    def motors_from_joints(self, joints: object, *, on_fail: OnFail = "raise"
                           ) -> np.ndarray:
        """Q2M in closed form: joints → motor readings.

        Parameters
        ----------
        joints : array_like, shape (5,) or (n, 5), or (3,) or (n, 3)
            ``(q1, q2, q3, q4, β)`` rad as M2Q returns them, or the independent joints
            ``(q1, q2, q3)``. The sliders set β, not q3, and loop 3 has a turning point
            (q3 passes a minimum near the straight pose, in the slight hyperextension the
            motor box allows), so from q3 alone β is taken on the branch through home; the
            5-vector form uses β as given and is exact everywhere. q4 is never an input.
        on_fail : {"raise", "mask"}
            With "mask", rows whose rods cannot reach come back as NaN.

        Returns
        -------
        numpy.ndarray, shape (3,) or (n, 3)
            Motor readings (rad, mm, mm). Limits are not applied here.
        """
        arr = np.asarray(joints, dtype=float)
        if arr.shape[-1:] == (5,):
            Q5 = np.atleast_2d(arr)
            Q, single = as_triples(Q5[:, :3], "joints")
            if not np.all(np.isfinite(Q5)):
                raise InputError("joints must be finite")
            beta = Q5[:, 4]
            bsol = None
        else:
            Q, single = as_triples(joints, "joints")
            bsol = self._beta_from_q3(Q[:, 2], self._beta_branch)
            beta = bsol.theta
        single = single or arr.ndim == 1
        q1, q2 = Q[:, 0], Q[:, 1]
        m1 = self.o[0] + q1 / self.r
        A = self._point_A(q1, q2)
        B = self._point_B(A, q1, q2, beta)
        out = np.empty_like(Q)
        out[:, 0] = m1
        for col, (P, pt, length, side, loop) in enumerate(
                ((self.P2, A, self.l2, self._slider_side2, 1),
                 (self.P3, B, self.l3, self._slider_side3, 2)), start=1):
            disc = length**2 - (P[0] - pt[:, 0]) ** 2 - (P[1] - pt[:, 1]) ** 2
            with np.errstate(invalid="ignore"):
                out[:, col] = self.o[col] + pt[:, 2] - P[2] + side * np.sqrt(disc)
            bad = ~np.isfinite(out[:, col])
            if bad.any() and on_fail == "raise":
                i = int(np.argmax(bad))
                lateral = np.hypot(P[0] - pt[i, 0], P[1] - pt[i, 1])
                raise LoopClosureError(loop, None if single else i, Q[i], length - lateral,
                                       failed=bad, what="joints")
        bad3 = ~np.isfinite(beta)
        if bsol is not None and bad3.any() and on_fail == "raise":
            i = int(np.argmax(bad3))
            raise LoopClosureError(3, None if single else i, Q[i], bsol.gap[i], failed=bad3,
                                   what="joints")
        return out[0] if single else out

    # -- inverse: fingertip → joints -------------------------------------------------------
    def _distal_scan(self) -> tuple[np.ndarray, np.ndarray]:
        """|p(q3)| on a fine grid over the connected q3 interval around home where loop 4
        closes; checked strictly monotone (that makes the IK root unique)."""
        if self._ik_table is None:
            grid = np.linspace(-np.pi / 2, np.pi, 4001)
            sol, p, _ = self._distal(np.cos(grid), np.sin(grid), None, _Seeds.NONE)
            ok = np.isfinite(sol.theta)
            h = int(np.argmin(np.abs(grid - self.home_joints[2])))
            lo = h
            while lo > 0 and ok[lo - 1]:
                lo -= 1
            hi = h
            while hi < grid.size - 1 and ok[hi + 1]:
                hi += 1
            g, r = grid[lo : hi + 1], np.linalg.norm(p[lo : hi + 1], axis=1)
            # keep the monotone (decreasing with flexion) stretch that contains home; a
            # calibrated geometry can put home a few mrad into hyperextension, before the
            # maximum of |p| (the straight finger): then the stretch starts at that maximum
            d = np.diff(r)
            hh = h - lo
            while hh < d.size and d[hh] >= 0:
                hh += 1
            a = hh
            while a > 0 and d[a - 1] < 0:
                a -= 1
            b = hh
            while b < d.size and d[b] < 0:
                b += 1
            g, r = g[a : b + 1].copy(), r[a : b + 1].copy()
            if a > 0:
                # the table starts at an interior maximum of |p| (the straight finger):
                # pin it down by bisection on the sign of d|p|/dq3
                lo_q, hi_q = g[0] - (g[1] - g[0]), g[1]
                for _ in range(60):
                    mid = np.array([0.5 * (lo_q + hi_q)])
                    _, pm, dpm = self._distal(np.cos(mid), np.sin(mid), np.ones((1, 1)),
                                              _Seeds.NONE)
                    if float(pm[0] @ dpm[0, :, 0]) > 0:
                        lo_q = mid[0]
                    else:
                        hi_q = mid[0]
                peak = np.array([0.5 * (lo_q + hi_q)])
                _, pm, _ = self._distal(np.cos(peak), np.sin(peak), None, _Seeds.NONE)
                g[0], r[0] = peak[0], float(np.linalg.norm(pm[0]))
            self._ik_table = (g, r)
        return self._ik_table

    def joints_from_tip(self, tip: object, *, on_fail: OnFail = "raise") -> np.ndarray:
        """X2Q: fingertip (3,) or (n, 3) mm, base frame → joints ``(q1, q2, q3, q4, β)``.

        Method: rotations preserve length, so ``|X| = |p(q3)|`` with
        ``p = OD + Rx(q3)(DG + Rx(q4(q3)) GI)``; this scalar equation is solved by Newton's
        method safeguarded by bisection inside a bracket from a tabulated ``|p|``. The table
        check makes ``|p(q3)|`` strictly monotone on the q3 interval, so the root is unique
        and the safeguarded iteration converges (quadratically once inside the bracket).
        Then q2 and q1 follow in closed form; of the two q2 roots the one with the smaller
        |q1| is kept (the other is the finger turned through 180° about y).

        Raises
        ------
        UnreachableError
            When ``|X|`` lies outside the reachable distance range or the height ``X_y``
            cannot be reached (naming the first failing point).
        """
        X, single = as_triples(tip, "tip")
        grid, radius = self._distal_scan()
        dist = np.linalg.norm(X, axis=1)
        bad = (dist > radius[0] + 1e-9) | (dist < radius[-1] - 1e-9)
        dist = np.clip(dist, radius[-1], radius[0])
        # initial guess and bracket from the table (radius decreasing in q3)
        idx = np.clip(np.searchsorted(-radius, -dist), 1, grid.size - 1)
        lo, hi = grid[idx - 1].copy(), grid[idx].copy()
        q3 = np.interp(-dist, -radius, grid)
        active = np.flatnonzero(~bad)
        for _ in range(60):
            if active.size == 0:
                break
            qa, lo_a, hi_a = q3[active], lo[active], hi[active]
            _, p, dp = self._distal(np.cos(qa), np.sin(qa), np.ones((qa.size, 1)),
                                    _Seeds.NONE)
            r = np.linalg.norm(p, axis=1)
            f = r - dist[active]
            dfdq = np.einsum("ni,ni->n", p, dp[:, :, 0]) / r
            # |p| decreases with q3: f > 0 means q3 is too small
            lo_a = np.where(f > 0, np.maximum(lo_a, qa), lo_a)
            hi_a = np.where(f <= 0, np.minimum(hi_a, qa), hi_a)
            with np.errstate(divide="ignore", invalid="ignore"):
                step = qa - f / dfdq
            inside = (step > lo_a) & (step < hi_a) & np.isfinite(step)
            new = np.where(inside, step, 0.5 * (lo_a + hi_a))
            q3[active], lo[active], hi[active] = new, lo_a, hi_a
            # converged: the step is at rounding level, or the bracket has collapsed (a test
            # on |f| would stop early near the straight finger, where f is flat in q3)
            done = (np.abs(new - qa) <= 1e-14) | (hi_a - lo_a <= 1e-14)
            active = active[~done]
        sol, p, _ = self._distal(np.cos(q3), np.sin(q3), None, _Seeds.NONE)
        q1, q2, high = self._q1_q2(X, p)
        far = bad.copy()
        bad |= high
        q1, q2, q3 = self._polish_ik(X, q1, q2, q3, bad)
        sol, p, _ = self._distal(np.cos(q3), np.sin(q3), None, _Seeds.NONE)
        q4 = sol.theta
        if self.tilted:
            q1, q2, q3, p, bad = self._other_side(X, q1, q2, q3, p, bad, far, grid[0])
            sol, p, _ = self._distal(np.cos(q3), np.sin(q3), None, _Seeds.NONE)
            q4 = sol.theta
        beta = self._beta_from_q3(q3, self._beta_branch).theta
        joints = np.stack([q1, q2, q3, q4, beta], axis=1)
        bad |= ~np.all(np.isfinite(joints), axis=1)
        if bad.any():
            if on_fail == "raise":
                i = int(np.argmax(bad))
                at = "" if single else f" {i}"
                raise UnreachableError(
                    f"fingertip point{at} {X[i].round(4).tolist()} mm is outside the "
                    f"workspace (distance from MCP {dist[i]:.3f} mm; reachable "
                    f"{radius[-1]:.3f}..{radius[0]:.3f} mm)", index=i, failed=bad)
            joints[bad] = np.nan
        return joints[0] if single else joints

    def joint_axis(self, joint: str) -> np.ndarray:
        """The unit axis (3,) of ``joint`` (one of AXIS_JOINTS) in its parent's frame: the
        drawn x (y for the abduction q1) turned by the ``axes`` section's tilt."""
        j = AXIS_JOINTS.index(joint)
        F = self._frames0[j]
        return drawn_axis(joint) if F is None else F.axis(abduction=j == 0)

    def _axes(self) -> tuple[np.ndarray, np.ndarray]:
        """The abduction and MCP flexion axes (3,) each (y and x as drawn)."""
        return self.joint_axis("q1"), self.joint_axis("q2")

    def _q1_q2(self, X: np.ndarray, p: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q1, q2 (n,) with ``X = R(n1, q1) R(n2, q2) p`` (|X| = |p|), and where no such
        turn exists (n,) bool: two turns about intersecting axes in closed form.

        The middle point ``c = R(n2, q2) p = R(n1, −q1) X`` keeps its components along
        both axes, so ``c = α n1 + β n2 ± γ n1×n2``; of the two solutions the one with the
        smaller |q1| is kept (the other is the finger turned through 180° about y).
        """
        n1, n2 = self._axes()
        d = float(n1 @ n2)
        det = 1.0 - d * d
        a1, a2 = X @ n1, p @ n2
        alpha, beta = (a1 - d * a2) / det, (a2 - d * a1) / det
        pp = np.einsum("ij,ij->i", p, p)
        g2 = (pp - alpha**2 - beta**2 - 2.0 * d * alpha * beta) / det
        # the height along the abduction axis out of reach; with tilted distal axes p's
        # component along n2 moves with q3, which |X| = |p(q3)| pins down poorly near the
        # straight finger (|p| is flat there): a slightly short γ is left to the polish
        high = ~(g2 >= -(1e-6 if self.tilted else 1e-12) * pp)
        g = np.sqrt(np.maximum(g2, 0.0))
        cross = np.cross(n1, n2)
        best = np.full(X.shape[0], np.inf)
        q1 = np.zeros(X.shape[0])
        q2 = np.zeros(X.shape[0])
        for sgn in (1.0, -1.0):
            c = alpha[:, None] * n1 + beta[:, None] * n2 + (sgn * g)[:, None] * cross
            c2 = np.arctan2(np.cross(p, c) @ n2, np.einsum("ij,ij->i", p, c) - a2 * (c @ n2))
            c1 = np.arctan2(np.cross(c, X) @ n1, np.einsum("ij,ij->i", c, X) - (c @ n1) * a1)
            take = np.abs(c1) < best
            best = np.where(take, np.abs(c1), best)
            q1 = np.where(take, c1, q1)
            q2 = np.where(take, c2, q2)
        return q1, q2, high

    def _other_side(self, X: np.ndarray, q1: np.ndarray, q2: np.ndarray, q3: np.ndarray,
                    p: np.ndarray, bad: np.ndarray, far: np.ndarray, peak: float
                    ) -> tuple[np.ndarray, ...]:
        """Rows the flexed solution misses, solved on the hyperextended side.

        A point near full reach is at the same distance from O slightly hyperextended
        (q3 below the straight finger, ``peak``) and flexed; as drawn both reach it exactly
        (the flexion plane's mirror), so the flexed one is returned. With tilted distal
        axes only one of them may: where the flexed one misses, ``|p(q3)| = |X|`` is solved
        by bisection on the hyperextended side (|p| rises towards the peak there; the IK
        table holds the other side only) and q1, q2 follow in closed form. Rows neither
        side reaches are out of the workspace (``far``: already known to be, by their
        distance from O)."""
        def misses(a, b, c, pp):
            with np.errstate(invalid="ignore"):
                return ~(np.linalg.norm(self._to_base(a, b, pp) - Xm, axis=1) <= 1e-7)

        rows = np.flatnonzero(~far)
        Xm = X[rows]
        miss = bad[rows] | misses(q1[rows], q2[rows], q3[rows], p[rows])
        if not miss.any():
            return q1, q2, q3, p, bad
        rows, Xm = rows[miss], Xm[miss]
        target = np.linalg.norm(Xm, axis=1)
        lo, hi = np.full(rows.size, peak - 0.2), np.full(rows.size, peak)
        for _ in range(55):          # 0.2 rad / 2⁵⁵: below rounding
            mid = 0.5 * (lo + hi)
            _, pm, _ = self._distal(np.cos(mid), np.sin(mid), None, _Seeds.NONE)
            short = ~(np.linalg.norm(pm, axis=1) >= target)   # NaN: loop 4 open, too far
            lo, hi = np.where(short, mid, lo), np.where(short, hi, mid)
        c = 0.5 * (lo + hi)
        _, pm, _ = self._distal(np.cos(c), np.sin(c), None, _Seeds.NONE)
        a, b, high = self._q1_q2(Xm, pm)
        a, b, c = self._polish_ik(Xm, a, b, c, high)
        _, pm, _ = self._distal(np.cos(c), np.sin(c), None, _Seeds.NONE)
        still = high | misses(a, b, c, pm)
        q1, q2, q3, p, bad = q1.copy(), q2.copy(), q3.copy(), p.copy(), bad.copy()
        good = rows[~still]
        q1[good], q2[good], q3[good], p[good] = a[~still], b[~still], c[~still], pm[~still]
        bad[good] = False
        bad[rows[still]] = True
        return q1, q2, q3, p, bad

    def _polish_ik(self, X: np.ndarray, q1: np.ndarray, q2: np.ndarray, q3: np.ndarray,
                   skip: np.ndarray, steps: int = 2
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Newton steps on ``X = Ry(q1) Rx(q2) p(q3)`` in (q1, q2, q3).

        The closed-form stages lose a few digits where an acos argument nears ±1; two full
        Newton steps bring the tip residual back to rounding level. Rows that are singular
        (straight finger, tip on the abduction axis) are left as they are.
        """
        ok = ~skip & np.isfinite(q1 + q2 + q3)
        if not ok.any():
            return q1, q2, q3
        q1, q2, q3 = q1.copy(), q2.copy(), q3.copy()
        Xo = X[ok]
        n1, n2 = self._axes()
        for _ in range(steps):
            a, b, c = q1[ok], q2[ok], q3[ok]
            _, p, dp = self._distal(np.cos(c), np.sin(c), np.ones((c.size, 1)), _Seeds.NONE)
            w = self._turn(1, b, p)
            Xq = self._turn(0, a, w)
            # columns: d/dq1 = n1 × X, d/dq2 = R1 (n2 × R2 p), d/dq3 = R1 R2 dp/dq3
            Jq = np.stack([L.cross(n1, Xq), self._turn(0, a, L.cross(n2, w)),
                           self._to_base(a, b, dp[:, :, 0])], axis=2)
            sv = np.linalg.svd(Jq, compute_uv=False)
            good = sv[:, -1] > 1e-8 * sv[:, 0]
            step = np.zeros((a.size, 3))
            if good.any():
                step[good] = np.linalg.solve(Jq[good], (Xo - Xq)[good][:, :, None])[:, :, 0]
            q1[ok], q2[ok], q3[ok] = a + step[:, 0], b + step[:, 1], c + step[:, 2]
        return q1, q2, q3

    def motors_from_tip(self, tip: object, *, check_limits: bool = True,
                        on_fail: OnFail = "raise") -> np.ndarray:
        """IK: fingertip (3,) or (n, 3) mm → motor readings, via X2Q and Q2M.

        Raises
        ------
        UnreachableError
            Outside the workspace, or (``check_limits``) outside the motor limits.
        """
        Q = self.joints_from_tip(tip, on_fail=on_fail)
        Q2 = np.atleast_2d(Q)
        ok = np.all(np.isfinite(Q2), axis=1)
        M = np.full((Q2.shape[0], 3), np.nan)
        if ok.any():
            M[ok] = self.motors_from_joints(Q2[ok, :3], on_fail=on_fail)
        if check_limits:
            out = ok & ~self.within_limits(np.where(ok[:, None], M, 0.0))
            if out.any():
                if on_fail == "raise":
                    i = int(np.argmax(out))
                    raise UnreachableError(
                        f"fingertip point {np.atleast_2d(tip)[i]} needs motors "
                        f"{M[i].round(4).tolist()} outside the motor limits "
                        f"{self.params.limits.tolist()}", index=i, failed=out)
                M[out] = np.nan
        return M[0] if np.ndim(tip) == 1 else M

    # -- limits ----------------------------------------------------------------------------
    def within_limits(self, motors: object, tol: float = 1e-9) -> np.ndarray:
        """Boolean mask (n,) of motor triples inside the declared limits (± tol)."""
        M, _ = as_triples(motors)
        lim = self.params.limits
        return np.all((M >= lim[:, 0] - tol) & (M <= lim[:, 1] + tol), axis=1)

    def check_limits(self, motors: object) -> np.ndarray:
        """Return the (n, 3) motors if inside the limits, else raise LimitError."""
        M, _ = as_triples(motors)
        ok = self.within_limits(M)
        if not ok.all():
            i = int(np.argmin(ok))
            lim = self.params.limits
            j = int(np.argmax((M[i] < lim[:, 0]) | (M[i] > lim[:, 1])))
            raise LimitError(f"motor m{j + 1} = {M[i, j]:.6g} at pose {i} is outside its "
                             f"limits [{lim[j, 0]:.6g}, {lim[j, 1]:.6g}]", index=i,
                             failed=~ok)
        return M
