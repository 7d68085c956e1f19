"""The exported C runtime compiled with gcc for the host and loaded by ctypes (tests only)."""

from __future__ import annotations

import ctypes
import shutil
import subprocess
from pathlib import Path

import numpy as np

from spfinger.calib.export import export_params
from spfinger.planners.control import StepResult
from spfinger.planners.task import TaskPlanner

SHIM = Path(__file__).with_name("c_runtime_shim.c")
F3 = ctypes.c_float * 3
F5 = ctypes.c_float * 5
F9 = ctypes.c_float * 9


def _f(values, n):
    return (ctypes.c_float * n)(*[float(v) for v in np.ravel(values)])


class Runtime:
    """The C functions on numpy arrays (float64 in and out; float32 inside)."""

    def __init__(self, params, folder: Path) -> None:
        cc = shutil.which("gcc") or shutil.which("cc")
        if cc is None:
            raise RuntimeError("the C runtime tests need gcc")
        export_params(params, "c", folder / "spfinger_params.h")
        lib = folder / "runtime.so"
        subprocess.run([cc, "-std=c99", "-O2", "-Wall", "-Werror", "-Wdouble-promotion",
                        "-Wno-unused-parameter",
                        "-Wno-unused-function", "-shared", "-fPIC", f"-I{folder}", str(SHIM),
                        "-o", str(lib), "-lm"], check=True, capture_output=True, text=True)
        self.lib = ctypes.CDLL(str(lib))
        self.lib.t_hall.restype = ctypes.c_float
        self.lib.t_hall.argtypes = [ctypes.c_float]
        self.lib.t_paper_init.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int,
                                          ctypes.c_float]
        self.lib.t_plan_min.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p,
                                        ctypes.c_float, ctypes.c_int]

    def _call(self, fn, arg, n_in, n_out):
        out = (ctypes.c_float * n_out)()
        rc = fn(_f(arg, n_in), out)
        return rc, np.array(out, dtype=float)

    def fk(self, m):
        X, J = F3(), F9()
        rc = self.lib.t_fk(_f(m, 3), X, J)
        return rc, np.array(X, dtype=float), np.array(J, dtype=float).reshape(3, 3).T

    def joints_from_motors(self, m):
        return self._call(self.lib.t_m2q, m, 3, 5)

    def motors_from_joints(self, q):
        return self._call(self.lib.t_q2m, q, 5, 3)

    def joints_from_tip(self, X):
        return self._call(self.lib.t_x2q, X, 3, 5)

    def motors_from_tip(self, X):
        return self._call(self.lib.t_ik, X, 3, 3)

    def m1_from_reading(self, r):
        return float(self.lib.t_hall(float(r)))

    def backlash_state(self):
        return ctypes.create_string_buffer(self.lib.t_sizeof_backlash())

    def backlash_joint(self, state, reading):
        out = F3()
        self.lib.t_backlash(state, _f(reading, 3), out)
        return np.array(out, dtype=float)

    def motor_velocities(self, J, xdot, m):
        mdot, scale = F3(), ctypes.c_float()
        rc = self.lib.t_velocities(_f(np.asarray(J).T, 9), _f(xdot, 3), _f(m, 3), mdot,
                                   ctypes.byref(scale))
        return rc, np.array(mdot, dtype=float), float(scale.value)

    def plan_min(self, m_cur, q_goal, dt, n_max=100_000):
        plan = ctypes.create_string_buffer(self.lib.t_sizeof_plan())
        n = self.lib.t_plan_min(plan, _f(m_cur, 3), _f(q_goal, 5), dt, n_max)
        if n <= 0:
            return n, None
        pts = np.empty((n + 1, 3))
        out = F3()
        for k in range(n + 1):
            assert self.lib.t_plan_point(plan, k, out) == 0
            pts[k] = np.array(out)
        return n, pts


class PaperStepper:
    """Algorithm 2 in C on one path: init once, then one call per control period."""

    def __init__(self, runtime: Runtime, waypoints: np.ndarray, speed: float) -> None:
        self.rt = runtime
        self.wp = _f(waypoints, waypoints.size)    # kept alive: C holds the pointer
        self.state = ctypes.create_string_buffer(runtime.lib.t_sizeof_paper())
        self.rc_init = runtime.lib.t_paper_init(self.state, self.wp, len(waypoints), speed)

    def step(self, m, X, J):
        mdot, scale = F3(), ctypes.c_float()
        rc = self.rt.lib.t_paper_step(self.state, _f(m, 3), _f(X, 3), _f(np.asarray(J).T, 9),
                                      mdot, ctypes.byref(scale))
        return rc, np.array(mdot, dtype=float), float(scale.value)

    @property
    def waypoint(self) -> int:
        return int(self.rt.lib.t_paper_waypoint(self.state))


class CPaperPlanner(TaskPlanner):
    """Algorithm 2 run by the C step, on the C FK and Jacobian of the readings (what the
    microcontroller computes); the start is reached by the C Algorithm 1 plan."""

    name = "paper-c"

    def __init__(self, finger, kin, path, speed, log, rt):
        super().__init__(finger, kin, path, speed, log)
        self.rt = rt
        self.stepper = PaperStepper(rt, path.waypoints, speed)
        assert self.stepper.rc_init == 0

    def reach_start(self, joint_method):
        rc, q_goal = self.rt.joints_from_tip(self.path.waypoints[0])
        assert rc == 0
        n, pts = self.rt.plan_min(self.finger.read_encoders(), q_goal, self.finger.period)
        assert n > 0
        for m in list(pts[1:]) + [pts[-1]] * int(round(0.3 / self.finger.period)):
            self.finger.command_positions(m)
            self.finger.sync()

    def step(self, m, X, J, t):
        rc, Xc, Jc = self.rt.fk(m)
        assert rc == 0
        rc, mdot, scale = self.stepper.step(m, Xc, Jc)
        if rc == 0:
            self.log.waypoints_reached = self.stepper.waypoint - 1
            return None
        assert rc == 1
        return StepResult(mdot, scale, 0.0, False, np.zeros(3, bool)), \
            self.path.waypoints[self.stepper.waypoint]



def square_python_and_c(truth, runtime: Runtime) -> dict:
    """The flexion square on the simulated finger (seed 3), once with the Python Algorithm
    2 and once with the C one (``runtime``: the header of ``truth`` compiled), both with
    ``truth``'s own model in the controller. Returns ``{"python"|"c": (true tips of the
    task phase (k, 3), the log)}``."""
    from spfinger.kinematics import FingerModel
    from spfinger.planners.control import Kinematics
    from spfinger.planners.paths import paper_path, paper_speed
    from spfinger.planners.task import PaperPlanner, TrialLog, run_planner
    from spfinger.sim.finger import SimulatedFinger

    kin = Kinematics(FingerModel(truth))
    path = paper_path("square", "flexion")
    speed = paper_speed("flexion", "square")
    runs = {}
    for which in ("python", "c"):
        finger = SimulatedFinger(truth, seed=3)
        log = TrialLog()
        planner = (PaperPlanner(finger, kin, path, speed, log) if which == "python"
                   else CPaperPlanner(finger, kin, path, speed, log, runtime))
        run_planner(planner, dwell_s=0.2)
        a = log.arrays()
        runs[which] = (finger.tips_at(a["t"][a["phase"] == 1]), log)
    return runs


FIRMWARE = Path(__file__).with_name("c_runtime_firmware.c")
ARM_FLAGS = ["-std=c99", "-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16",
             "-Os", "-Wall", "-Werror", "-Wdouble-promotion", "-Wno-unused-parameter",
             "-Wno-unused-function", "-ffunction-sections", "-fdata-sections",
             "-fstack-usage", "-fcallgraph-info=su", "-Wl,--gc-sections",
             "--specs=nano.specs", "--specs=nosys.specs"]


def arm_build(params, folder: Path) -> dict:
    """Cross-compile the firmware-shaped program for a Cortex-M4 (the Uno R4's RA4M1) with
    Debian's arm-none-eabi-gcc and newlib-nano; returns its sizes (bytes), the worst stack
    of main's call graph (bytes, the project's code; libm's own frames not counted), and the
    software-double routines linked in (none wanted: the M4's FPU is single precision)."""
    import re

    cc = shutil.which("arm-none-eabi-gcc")
    if cc is None:
        raise FileNotFoundError("arm-none-eabi-gcc (Debian: apt-get install gcc-arm-none-eabi)")
    export_params(params, "c", folder / "spfinger_params.h")
    elf = folder / "fw.elf"
    subprocess.run([cc, *ARM_FLAGS, f"-I{folder}", str(FIRMWARE), "-o", str(elf), "-lm"],
                   check=True, capture_output=True, text=True, cwd=folder)
    size = subprocess.run([cc.replace("gcc", "size"), "-A", str(elf)], check=True,
                          capture_output=True, text=True).stdout
    sections = {m.group(1): int(m.group(2)) for m in
                re.finditer(r"^(\.\w+)\s+(\d+)", size, flags=re.MULTILINE)}
    nm = subprocess.run([cc.replace("gcc", "nm"), str(elf)], check=True, capture_output=True,
                        text=True).stdout
    doubles = sorted(set(re.findall(r"\b(__aeabi_d\w+|__\w+df\d)\b", nm)))
    ci = next(folder.glob("*.ci")).read_text()
    frame = {m.group(1): int(m.group(2)) for m in re.finditer(
        r'node: \{ title: "([^"]+)" label: "[^"]*?\\n(\d+) bytes', ci)}
    calls: dict[str, list[str]] = {}
    for m in re.finditer(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"', ci):
        calls.setdefault(m.group(1), []).append(m.group(2))

    def worst(fn: str, seen: frozenset[str]) -> int:
        if fn in seen:          # recursion would make the bound unknown; there is none
            raise ValueError(f"recursion through {fn}")
        return frame.get(fn, 0) + max((worst(c, seen | {fn}) for c in calls.get(fn, [])),
                                      default=0)

    main = next(t for t in frame if t == "main" or t.endswith(":main"))
    flash = sections.get(".text", 0) + sections.get(".rodata", 0) + sections.get(".data", 0)
    ram = sections.get(".data", 0) + sections.get(".bss", 0)
    return {"flash": flash, "ram_static": ram, "stack": worst(main, frozenset()),
            "doubles": doubles, "sections": sections}
