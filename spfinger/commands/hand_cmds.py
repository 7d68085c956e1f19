"""``spfinger hand-check``: a hand file read, its fingers placed, its bus planned."""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any

from spfinger.commands._args import add_nice_option, in_path, int_at_least, number_in, out_path


def register(sub: Any) -> None:
    p = sub.add_parser(
        "hand-check", help="check a hand file: fingers, node ids, mounts, the bus schedule",
        description="Read a hand file (schema spfinger.hand/1: each finger's mechanism, "
                    "parameter file, node ids and mount in the palm frame; the bus bitrate "
                    "and period), place every finger at its motor zeros, and plan the bus: "
                    "one SYNC and every drive's RPDO, TPDO and heartbeat each period; check "
                    "neighbouring fingers' swept links for collisions (capsules over a grid "
                    "of each motor box). Exit 1 when the bus cannot carry the hand at its "
                    "period (the line says which bitrate or period would) or two fingers "
                    "can collide. Nothing is sent on a bus.")
    p.add_argument("hand", type=in_path, metavar="HAND.yaml", help="the hand file")
    p.set_defaults(func=run_hand_check)

    p = sub.add_parser(
        "calibrate-hand", help="calibrate every finger, its mount and the registration from "
                               "one take",
        description="Fit each finger's geometry (its mechanism's parameters, by their "
                    "parameter-file names) and its mount in the palm, and the palm's pose in "
                    "the device frame, in one MAP least-squares fit of a hand take (CSV: "
                    "finger, the motor columns by name, x, y, z in mm, optional sigma). "
                    "Priors: the printed finger's manufacturing tolerances and the stated "
                    "mounting tolerance; σ of each finger's points estimated from its "
                    "residuals (a stated sigma is a floor under it). Writes "
                    "OUT/<finger>.json, OUT/hand.yaml (the hand with calibrated files and "
                    "fitted mounts) and "
                    "OUT/hand_calibration.json, all or nothing.")
    p.add_argument("hand", type=in_path, metavar="HAND.yaml", help="the hand file (its "
                   "parameter files are the nominal fingers)")
    p.add_argument("take", type=in_path, metavar="TAKE.csv", help="the hand take")
    p.add_argument("--out", type=out_path, required=True, metavar="DIR",
                   help="folder for the calibrated hand")
    p.add_argument("--validate", type=in_path, metavar="TAKE.csv",
                   help="a second take of the session, never fitted: held-out RMS per finger")
    p.add_argument("--palm-frame", action="store_true",
                   help="the points are in the palm frame already (a tracker's palm rigid "
                        "body): no registration is fitted")
    p.add_argument("--mount-tol", type=_mount_tolerance, default=(1.0, 1.0),
                   metavar="MM,DEG", help="1-σ mounting tolerance about each drawn mount "
                   "(default 1,1)")
    p.add_argument("--axes", action="store_true",
                   help="fit the joint axes' tilts too (default: held as the files state)")
    p.set_defaults(func=run_calibrate_hand)

    p = sub.add_parser(
        "sim-hand", help="a simulated take of a hand with hidden true geometry",
        description="Draw a hidden true hand (every finger's geometry and zeros from its "
                    "nominal with the printed finger's tolerances, every mount moved from its "
                    "drawn pose, the tracker anywhere) and record a take: random poses in "
                    "each finger's motor box, the marker seen with --noise-mm per axis. "
                    "Writes the take (CSV, the format calibrate-hand reads); the truth only "
                    "to --truth-out, kept apart from the data.")
    p.add_argument("hand", type=in_path, metavar="HAND.yaml", help="the hand file")
    p.add_argument("--out", type=out_path, required=True, metavar="TAKE.csv",
                   help="the take to write (the hand-take CSV calibrate-hand reads)")
    p.add_argument("--poses", type=int_at_least(4, 100_000), default=60, metavar="N",
                   help="poses per finger (default 60)")
    p.add_argument("--noise-mm", type=number_in(0.0, 10.0, "noise σ", "mm"), default=0.1,
                   help="marker noise σ per axis (default 0.1 mm)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the poses and the noise (default 0)")
    p.add_argument("--truth-seed", type=int, default=2026,
                   help="seed of the hidden hand (default 2026)")
    p.add_argument("--validation-out", type=out_path, metavar="TAKE.csv",
                   help="also a noise-free held-out take of 300 poses per finger (scoring)")
    p.add_argument("--truth-out", type=out_path, metavar="TRUTH.json",
                   help="write the hidden hand (default: not written)")
    p.set_defaults(func=run_sim_hand)
    register_run(sub)


def register_run(sub: Any) -> None:
    p = sub.add_parser(
        "run-hand", help="run every finger of a hand at once on one simulated CAN bus",
        description="Check the hand (the bus schedule at its bitrate and period, the "
                    "neighbours' swept links), then drive a simulated hand — hidden true "
                    "fingers and mounts behind simulated MC3001 drives, all on one "
                    "in-process CAN bus: one SYNC, one host heartbeat, every drive's RPDO and "
                    "TPDO each period — through one coordinated motion: every finger from "
                    "its zeros through two poses of its motor box and back, all starting and "
                    "arriving together (minimum-jerk segments, the slowest axis sets each "
                    "duration). Prints each finger's tracking (true tip against the true tip "
                    "at the commanded motors, as the simulator shows it), the loop's rate, "
                    "jitter and overruns, and the bus load measured from every frame against "
                    "the budget.")
    p.add_argument("hand", type=in_path, metavar="HAND.yaml", help="the hand file")
    p.add_argument("--truth-seed", type=int, default=2026,
                   help="seed of the hidden hand (default 2026, as sim-hand's)")
    p.add_argument("--trials", type=int_at_least(1, 100), default=1,
                   help="in-process: the motion this many times back to back; prints each "
                        "finger's end error per trial and its repeatability (default 1)")
    p.add_argument("--no-pace", action="store_true",
                   help="run the loop as fast as it goes instead of at the hand's period "
                        "(default: paced to wall-clock time)")
    p.add_argument("--out", type=out_path, metavar="RUN.json",
                   help="write the measurements as JSON (default: printed only)")
    p.add_argument("--interface", default=None,
                   help="drive the hand on this python-can interface instead of in-process "
                        "simulated drives: udp_multicast to 'spfinger sim-drives --hand' in "
                        "another process, or a real adapter (default: in-process)")
    p.add_argument("--channel", default=None,
                   help="with --interface: its channel (a multicast group for udp_multicast; "
                        "default: the interface's own)")
    p.add_argument("--bus-kwargs", nargs="*", default=[], metavar="KEY=VALUE",
                   help="with --interface: more python-can bus arguments, e.g. port=43250 "
                        "(default: none)")
    p.add_argument("--heartbeat-timeout", type=number_in(0.02, 5.0, "--heartbeat-timeout",
                                                         "s"), default=0.2, metavar="S",
                   help="with --interface: how long the drives wait for this host's "
                        "heartbeat (sent every 20 ms) before they stop (default 0.2 s)")
    add_nice_option(p)
    p.set_defaults(func=run_run_hand)


def run_run_hand(args: argparse.Namespace) -> int:
    import json
    from dataclasses import asdict

    import numpy as np

    from spfinger.hand import bus_plan, clearances, load_hand, sim_fingers
    from spfinger.hand_run import run_simulated_hand
    from spfinger.kinematics.fileio import atomic_write_text, writable_check
    from spfinger.sim.hand import draw_hand_truth

    if args.out:
        writable_check(args.out)
    hand = load_hand(args.hand)
    why = _refusal(bus_plan(hand), clearances(hand))
    if why is not None:
        print(f"spfinger run-hand: {args.hand}: {why}: nothing moved", file=sys.stderr)
        return 1
    where = ("simulated drives in this process, hidden truth" if args.interface is None
             else f"drives on {args.interface} {args.channel or ''}".rstrip())
    print(f"hand {hand.name}: {hand.drives} drives on one {hand.bitrate // 1000} kbit/s bus, "
          f"{1e3 * hand.period_s:g} ms period ({'unpaced' if args.no_pace else 'paced'}); "
          f"{where}")
    say = lambda t: print(t, file=sys.stderr)  # noqa: E731
    if args.interface is None:
        truth = draw_hand_truth(sim_fingers(hand), args.truth_seed)
        run = run_simulated_hand(hand, truth, realtime=not args.no_pace, trials=args.trials,
                                 progress=say)
    else:
        from spfinger.drivers.bus import parse_bus_kwargs
        from spfinger.hand_run import run_hand_on_bus

        run = run_hand_on_bus(hand, args.interface, args.channel,
                              parse_bus_kwargs(args.bus_kwargs), realtime=not args.no_pace,
                              heartbeat_timeout_s=args.heartbeat_timeout, progress=say)
    for name, f in run.fingers.items():
        ends = f["end_mm"]
        rep = (f"; over {len(ends)} trials the end error {np.mean(ends):.2f} ± "
               f"{np.std(ends):.2f} mm, repeatability {f['repeatability_mm']:.3f} mm"
               if len(ends) > 1 else "")
        print(f"  {name:10s} tracking: max {f['max_mm']:.2f} mm, RMS {f['rms_mm']:.2f} mm, "
              f"at the end {f['final_mm']:.2f} mm{rep}")
    t = run.timing
    rate = f"{t['rate_hz']:.1f} Hz" if "rate_hz" in t else "?"
    jitter = (f", jitter p50 {1e3 * t['jitter_p50_s']:.2f} ms / p99 "
              f"{1e3 * t['jitter_p99_s']:.2f} ms" if "jitter_p99_s" in t else "")
    print(f"  loop: {t['cycles']} cycles at {rate}{jitter}, {t['overruns']} overruns; "
          f"{1e3 * run.cpu_s_per_cycle:.2f} ms CPU per cycle in this process")
    if t["overruns"] and t.get("paced") and args.nice is None:
        print("  (cycles a whole period late: on a shared host, --nice -10 gives the loop "
              "its wake-ups)")
    kinds = ", ".join(f"{k} {v}" for k, v in run.frames.items())
    print(f"  bus: {sum(run.frames.values())} frames ({kinds}); load "
          f"{100 * run.bus_load:.1f} % measured, {100 * run.budget_load:.1f} % budgeted")
    if args.out:
        atomic_write_text(args.out, json.dumps(asdict(run), indent=1) + "\n")
        print(f"wrote {args.out}")
    return 0


def _mount_tolerance(text: str) -> tuple[float, float]:
    parts = text.split(",")
    try:
        mm, deg = (float(v) for v in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected MM,DEG (got {text!r})") from None
    if not (mm > 0 and deg > 0 and math.isfinite(mm + deg)):
        raise argparse.ArgumentTypeError(f"both must be positive (got {text!r})")
    return mm, deg


def run_calibrate_hand(args: argparse.Namespace) -> int:
    from spfinger.hand_calib import calibrate_hand

    mm, deg = args.mount_tol
    cal = calibrate_hand(args.hand, args.take, args.out, validate=args.validate,
                         palm_frame=args.palm_frame, mount_tolerance=(mm, math.radians(deg)),
                         axes=args.axes, progress=lambda t: print(t, file=sys.stderr))
    s = cal.summary
    print(f"hand calibrated in {s['iterations']} iterations; points in the {s['frame']} frame")
    for name, f in s["fingers"].items():
        held = (f"; held-out {f['heldout_rms_mm']:.3f} mm RMS ({f['heldout_points']} poses)"
                if "heldout_rms_mm" in f else "")
        m = f["mount"]
        print(f"  {name:10s} {f['points']:4d} poses, RMS {f['rms_mm']:.3f} mm, σ "
              f"{f['sigma_mm']:.3f} mm ({f['sigma_from']}); mount moved "
              f"{m['moved_mm']:.2f} mm (σ {max(m['sigma_mm']):.2f}), turned "
              f"{m['turned_deg']:.2f}° (σ {max(m['sigma_deg']):.2f}){held}")
    print(f"wrote {args.out}/hand.yaml, hand_calibration.json and one parameter file per "
          "finger")
    return 0


def run_sim_hand(args: argparse.Namespace) -> int:
    import json

    from spfinger.hand import load_hand, sim_fingers
    from spfinger.hand_calib import write_take
    from spfinger.kinematics.fileio import atomic_write_text
    from spfinger.sim.hand import draw_hand_truth, simulate_take

    hand = load_hand(args.hand)
    truth = draw_hand_truth(sim_fingers(hand), args.truth_seed)
    take = simulate_take(truth, args.poses, sigma_mm=args.noise_mm, seed=args.seed)
    write_take(args.out, hand, take)
    print(f"wrote {args.out}: {len(hand.fingers)} fingers × {args.poses} poses, marker σ "
          f"{args.noise_mm:g} mm (hidden hand seed {args.truth_seed})")
    if args.validation_out:
        held = simulate_take(truth, 300, sigma_mm=0.0, seed=args.seed + 1_000_003)
        write_take(args.validation_out, hand, held)
        print(f"wrote {args.validation_out}: 300 noise-free held-out poses per finger")
    if args.truth_out:
        atomic_write_text(args.truth_out, json.dumps(truth.to_dict(), indent=1) + "\n")
        print(f"wrote {args.truth_out} (the hidden hand: keep it away from calibrate-hand)")
    return 0


def run_hand_check(args: argparse.Namespace) -> int:
    from spfinger.hand import bus_plan, clearances, load_hand

    hand = load_hand(args.hand)
    print(f"hand {hand.name}: {len(hand.fingers)} fingers, {hand.drives} drives; host node "
          f"{hand.host_id}")
    for f in hand.fingers:
        tip = f.tip_from_motors(f.mechanism.motor_zeros)
        print(f"  {f.name:10s} {f.mechanism.mechanism.name[:40]:40s} nodes "
              f"{','.join(map(str, f.node_ids)):12s} tip at the zeros "
              f"[{', '.join(f'{v:.1f}' for v in tip)}] mm (palm)")
    found = clearances(hand)
    for c in found:
        verdict = "clear" if c.clear else "COLLIDE (links closer than two radii)"
        print(f"  {c.a}–{c.b}: swept links come within {c.distance_mm:.1f} mm: {verdict}")
    plan = bus_plan(hand)
    print("bus: " + plan.text())
    why = _refusal(plan, found)
    if why is not None:
        print(f"spfinger hand-check: {args.hand}: {why}", file=sys.stderr)
        return 1
    return 0


def _refusal(plan: Any, found: Any) -> str | None:
    """Why a hand must not move: a bus that cannot carry it at its period, or two fingers
    whose swept links can meet (hand-check's verdict, and run-hand's before any motion)."""
    if not plan.ok:
        return plan.text()
    hits = [c for c in found if not c.clear]
    if hits:
        c = hits[0]
        return (f"fingers {c.a} and {c.b} can collide (swept links within "
                f"{c.distance_mm:.1f} mm; move their mounts apart)")
    return None
