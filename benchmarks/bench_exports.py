"""The calibrated finger where users run it, measured: MuJoCo, URDF, the C runtime.

For a drawn truth with every joint axis tilted 1° (a calibrated, tilted finger) and a marker:

- MuJoCo: the exported MJCF loaded by ``mujoco``; from the home keyframe the actuators are
  set to each of ``--poses`` random motor triples of the box and the model is stepped
  ``--steps`` times (its own constraint solver closes the rods), then ``mj_forward``; the
  fingertip site against ``spfinger fk``: max and median difference, and MuJoCo's time.
- URDF: the exported tree loaded by ``yourdfpy``; its FK at the joint angles spfinger
  computes against spfinger's fingertip at the same poses; the ``<mimic>`` coupling's worst
  error (stated in the file, and measured here through yourdfpy).
- C runtime: the exported header compiled with gcc for this host, each function against the
  Python it mirrors over the box; a flexion square through the C Algorithm 2 in a closed loop
  with the simulated finger against the Python planner's run; the Cortex-M4 build's flash,
  static RAM and worst stack (Debian's arm-none-eabi-gcc, newlib-nano).

Run from the repository (it uses the tests' C harness):

    python benchmarks/bench_exports.py [--poses 200] [--steps 4000]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _machine import describe

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _mujoco(params, model, M, steps, folder):
    import mujoco

    from spfinger.calib.export import export_params

    export_params(params, "mjcf", folder / "finger.xml")
    m = mujoco.MjModel.from_xml_path(str(folder / "finger.xml"))
    d = mujoco.MjData(m)
    want = model.tip_from_motors(M)
    err, times = [], []
    for motors, w in zip(M, want, strict=True):
        t = time.perf_counter()
        mujoco.mj_resetDataKeyframe(m, d, 0)
        d.ctrl[:] = [motors[0], motors[1] * 1e-3, motors[2] * 1e-3]
        for _ in range(steps):
            mujoco.mj_step(m, d)
        mujoco.mj_forward(m, d)
        times.append(time.perf_counter() - t)
        err.append(float(np.linalg.norm(d.site("fingertip").xpos * 1e3 - w)))
    print(f"MuJoCo {mujoco.__version__}: fingertip site vs spfinger fk over {len(M)} poses, "
          f"{steps} steps of {m.opt.timestep * 1e3:g} ms from home each: max "
          f"{max(err):.2e} mm, median {statistics.median(err):.2e} mm; "
          f"{statistics.median(times) * 1e3:.1f} ms per pose (median), "
          f"{statistics.median(times) / steps * 1e6:.1f} µs per step")


def _urdf(params, model, M, folder):
    import yourdfpy

    from spfinger.calib.export import export_params
    from spfinger.calib.robot_files import mimic_coupling
    from spfinger.kinematics.tree import joint_values_from_motors

    export_params(params, "urdf", folder / "finger.urdf")
    export_params(params, "urdf", folder / "mimic.urdf", mimic=True)
    want = model.tip_from_motors(M)
    values = joint_values_from_motors(model, M)
    for name in ("finger", "mimic"):
        urdf = yourdfpy.URDF.load(str(folder / f"{name}.urdf"), load_meshes=False)
        err = []
        for i in range(len(M)):
            urdf.update_cfg({j: float(values[j][i]) * (1e-3 if j in ("m2", "m3") else 1.0)
                             for j in urdf.actuated_joint_names})
            got = urdf.get_transform("fingertip", "palm")[:3, 3] * 1e3
            err.append(float(np.linalg.norm(got - want[i])))
        what = "tree" if name == "finger" else "tree with q4 <mimic> of q3"
        print(f"URDF ({what}) in yourdfpy vs spfinger over {len(M)} poses: max "
              f"{max(err):.2e} mm")
    c = mimic_coupling(model)
    print(f"mimic coupling q4 = {c.multiplier:.6f}·q3 + {c.offset:.6f}: worst "
          f"{np.degrees(c.worst_joint_error):.2f}° in q4, {c.worst_tip_error:.2f} mm at the "
          f"fingertip over an 11³ grid of the box (stated in the file)")


def _c_runtime(folder):
    from tests.calib import test_c_runtime as t
    from tests.calib.c_runtime import Runtime, arm_build, square_python_and_c

    rt = Runtime(t.PARAMS, folder)
    M = t.box_samples(t.MODEL, 2000, seed=1)[8:]
    one = t.MODEL.one_pose
    tip = joint = q2m = ik = 0.0
    for m in M:
        _, q = rt.joints_from_motors(m)
        joint = max(joint, float(np.abs(q - one.joints_from_motors(m)).max()))
        _, X, _ = rt.fk(m)
        tip = max(tip, float(np.linalg.norm(X - t.MODEL.tip_from_motors(m))))
        _, back = rt.motors_from_joints(one.joints_from_motors(m))
        q2m = max(q2m, float(np.abs(back - m).max()))
        Xt = t.MODEL.tip_from_motors(m)
        _, mi = rt.motors_from_tip(Xt)
        ik = max(ik, float(np.linalg.norm(t.MODEL.tip_from_motors(mi) - Xt)))
    print(f"C runtime (float, gcc, tilted finger) vs Python over {len(M)} poses: FK tip "
          f"{tip:.1e} mm, M2Q joints {joint:.1e} rad, Q2M motors {q2m:.1e} (rad/mm), "
          f"IK tip {ik:.1e} mm")
    # the closed loop, as the test runs it
    from spfinger.sim.truth import default_truth

    truth = default_truth()
    sub = folder / "truth"
    sub.mkdir()
    runs = square_python_and_c(truth, Runtime(truth, sub))
    tips = {which: run[0] for which, run in runs.items()}
    n = min(len(tips["python"]), len(tips["c"]))
    diff = np.linalg.norm(tips["python"][:n] - tips["c"][:n], axis=1)
    print(f"flexion square, C Algorithm 2 in the loop vs Python's, true tip: max "
          f"{diff.max():.2e} mm over {n} periods ({len(tips['python'])} vs {len(tips['c'])})")
    arm = folder / "arm"
    arm.mkdir()
    try:
        r = arm_build(t.PARAMS, arm)
    except FileNotFoundError as exc:
        print(f"Cortex-M4: not built ({exc})")
        return
    print(f"Cortex-M4 (-Os, hard float, newlib-nano, all entry points linked): flash "
          f"{r['flash'] / 1024:.1f} KB of 256 KB, static RAM {r['ram_static']} B, worst stack "
          f"{r['stack']} B (libm frames not counted) of 32 KB RAM; software-double routines: "
          f"{r['doubles'] or 'none'}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--poses", type=int, default=200)
    ap.add_argument("--steps", type=int, default=4000)
    args = ap.parse_args()
    print(describe("start"))
    from tests.calib.test_robot_files import MODEL, PARAMS
    from tests.conftest import box_samples

    M = box_samples(MODEL, args.poses, seed=1)[8:]
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        _mujoco(PARAMS, MODEL, M, args.steps, folder)
        _urdf(PARAMS, MODEL, M, folder)
        (folder / "c").mkdir()
        _c_runtime(folder / "c")
    print(describe("end"))


if __name__ == "__main__":
    main()
