"""The drives: ``identify-drives`` (their velocity loops, into a parameter file),
``can-check`` (a bus brought up step by step) and ``sim-drives`` (simulated drives served
for a driver or any CANopen tool in another process)."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from spfinger.commands._args import (
    add_can_options,
    add_nice_option,
    add_params_option,
    backend_from,
    in_path,
    out_path,
    positive_float,
)


def register(sub: Any) -> None:
    p = sub.add_parser(
        "identify-drives", help="identify the drives' velocity loops (lag, gain, delay)",
        description="From the middle of the motor box, run each motor through velocity steps "
                    "(+v, rest, -v, rest) while the others hold, and fit each velocity loop "
                    "as a gain, a first-order lag and a delay of whole control periods to "
                    "its readings. Writes a copy of --params with the result under 'drives', "
                    "which path following then uses (its commands go through the model's "
                    "inverse). Runs on the simulated finger (sim), over CAN (can, simulated "
                    "drives on the virtual bus by default) or on real drives.")
    add_params_option(p, "parameter file to add the drive model to (its limits bound the "
                         "test)", required=True)
    p.add_argument("--fraction", type=positive_float("", 1.0), default=0.25,
                   help="step speed as a fraction (0-1] of each speed limit (default 0.25)")
    p.add_argument("--hold", type=positive_float("s", 5.0), default=0.4,
                   help="seconds per step, 0.05-5 (default 0.4)")
    add_can_options(p)
    p.add_argument("--out", type=out_path, required=True,
                   help="output parameter file (JSON)")
    p.set_defaults(func=run)

    p = sub.add_parser(
        "can-check", help="bring a CAN bus of drives up step by step, a PASS/FAIL line each",
        description="Start the driver on the bus (NMT, PDO mapping, factor group, software "
                    "limits, heartbeat watch, enable), then check each drive: identity "
                    "(0x1018, against the configuration's expect), CiA 402 device type, the "
                    "cyclic modes, the factor group and the software limits read back, the "
                    "heartbeat watch armed; then a small jog of each motor (sign and scale "
                    "of the encoder's motion against the command; a wrong gear ratio or "
                    "pitch needs an external measure) and the paced control loop against "
                    "the configured period. Exit 0 when every check passes, 1 otherwise. "
                    "Without --interface: in-process simulated drives.")
    add_params_option(p, "parameter file whose limits the drives get (default: the shipped "
                         "nominal)")
    p.add_argument("--jog", type=positive_float("", 0.5), default=0.1,
                   help="jog speed as a fraction (0-0.5] of each speed limit (default 0.1)")
    p.add_argument("--jog-s", type=positive_float("s", 2.0), default=0.3,
                   help="seconds per jog direction, up to 2 (default 0.3)")
    add_can_options(p)
    p.set_defaults(func=run_check, backend="can")

    p = sub.add_parser(
        "sim-drives", help="serve the simulated finger's three drives until SIGINT/SIGTERM",
        description="Serve the simulated finger's three MC3001 drives on a python-can bus "
                    "(udp_multicast to reach a driver in another process) until SIGINT or "
                    "SIGTERM: they boot like real drives (boot-up frames, pre-operational), "
                    "answer every CANopen tool, and move their motors on their own real-time "
                    "clock whether or not SYNC comes, so a dead master is a real event for "
                    "them. Prints 'ready' on stdout once listening. Use a group and port of "
                    "your own (--channel, --bus-kwargs port=...) and the same on the other side.")
    p.add_argument("--interface", default=None,
                   help="python-can interface (default: the drive configuration's bus, "
                        "else udp_multicast)")
    p.add_argument("--channel", default=None,
                   help="python-can channel (default: the drive configuration's, else the "
                        "interface's default; for udp_multicast a multicast group)")
    p.add_argument("--bus-kwargs", nargs="*", default=[], metavar="KEY=VALUE",
                   help="more python-can bus arguments, e.g. port=43250 (default: the drive "
                        "configuration's, else none)")
    p.add_argument("--drives", type=in_path, metavar="DRIVES.yaml",
                   help="drive configuration: the bus, the node ids and the period "
                        "(default: the shipped defaults, nodes 1-3, 10 ms)")
    p.add_argument("--world", type=out_path, metavar="WORLD.csv",
                   help="write the true motor positions (joint side) against wall-clock "
                        "time here as the drives run: what the simulated lab's tracker "
                        "and camera film ('spfinger sim-lab')")
    p.add_argument("--truth", type=in_path,
                   help="the simulated finger's true geometry (default: the default truth)")
    p.add_argument("--ideal", action="store_true",
                   help="ideal drives: no lag, backlash, noise or Hall error (default: the "
                        "simulator's drive effects)")
    p.add_argument("--clock", choices=("wall", "sync"), default="wall",
                   help="wall (default): the motors move on wall-clock time, like real "
                        "drives; sync: one physics step per SYNC")
    p.add_argument("--unplug", metavar="NODE@S",
                   help="pull node NODE's cable S seconds after the first SYNC: it sends and "
                        "hears nothing from then on, and stops itself by its own watches")
    p.add_argument("--fault", metavar="NODE@S",
                   help="make node NODE fault S seconds after the first SYNC (a following "
                        "error: EMCY 0x8611, it brakes on its quick-stop ramp)")
    p.add_argument("--seconds", type=positive_float("s", 86_400.0), default=3600.0,
                   help="give up after this long (default 3600 s)")
    p.add_argument("--hand", type=in_path, metavar="HAND.yaml",
                   help="serve a whole hand's drives instead (its node ids, bitrate and "
                        "period; a hidden hand drawn with --truth-seed, as sim-hand and "
                        "run-hand draw it; default: one finger)")
    p.add_argument("--truth-seed", type=int, default=2026,
                   help="with --hand: seed of the hidden hand (default 2026)")
    add_nice_option(p)
    p.set_defaults(func=run_sim)

    p = sub.add_parser(
        "can-bridge", help="forward CAN frames between two buses, impaired like a real "
                           "adapter and bus (loss, latency, a babbler)",
        description="Forward every frame between the host's bus and the drives' bus (two "
                    "udp_multicast groups and ports, say: the host's command on one, "
                    "'spfinger sim-drives' on the other), losing frames by class "
                    "(nmt, sync, emcy, tpdo, rpdo, sdo, heartbeat, other), delaying each "
                    "direction in order by a latency plus a uniform random part, and "
                    "babbling low-priority frames on both sides. Prints 'ready' once both "
                    "buses are open, and on SIGINT/SIGTERM (or --seconds) what it "
                    "forwarded and lost per class. For tests and benchmarks of the driver "
                    "on an imperfect transport.")
    for side in ("host", "drives"):
        p.add_argument(f"--{side}-interface", default="udp_multicast",
                       help=f"python-can interface of the {side}' side (default "
                            "udp_multicast)")
        p.add_argument(f"--{side}-channel", required=True,
                       help=f"the {side}' side's channel (a multicast group)")
        p.add_argument(f"--{side}-bus-kwargs", nargs="*", default=[], metavar="KEY=VALUE",
                       help=f"more python-can arguments of the {side}' side, e.g. port=43250")
    p.add_argument("--loss", default="",
                   help="CLASS=P,... probabilities of losing a frame (e.g. "
                        "sync=0.01,rpdo=0.01,tpdo=0.01; all=P: sync, emcy, tpdo, rpdo and "
                        "heartbeat); default none")
    p.add_argument("--latency-ms", type=positive_float("ms", 1000.0, allow_zero=True),
                   default=0.0, help="fixed one-way delay, ms (default 0)")
    p.add_argument("--jitter-ms", type=positive_float("ms", 1000.0, allow_zero=True),
                   default=0.0, help="uniform random delay on top, ms (default 0)")
    p.add_argument("--babble-hz", type=positive_float("Hz", 20_000.0, allow_zero=True),
                   default=0.0, help="low-priority frames per second on each side "
                                     "(default 0)")
    p.add_argument("--cut", metavar="NODE@S",
                   help="drop every frame from and to node NODE from S seconds after the "
                        "first SYNC on (a drive's cable pulled mid-run)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--seconds", type=positive_float("s", 86_400.0), default=3600.0,
                   help="give up after this long (default 3600 s)")
    add_nice_option(p)
    p.set_defaults(func=run_bridge)


def run_check(args: argparse.Namespace) -> int:
    from spfinger.bringup import check_drives
    from spfinger.commands._args import params_or_nominal
    from spfinger.drivers.errors import DriveError
    from spfinger.kinematics import InputError
    from spfinger.sim.truth import resolve_truth

    if args.backend != "can":
        raise InputError("checks CAN drives: --backend can only", column="--backend",
                         value=args.backend)
    params = params_or_nominal(args.params)
    truth = resolve_truth(args.truth)[0]
    backend = backend_from(args)
    print(f"checking the drives on {backend.describe()} "
          f"(configuration: {backend.drives.source})", file=sys.stderr)
    checks = check_drives(backend, truth, params, jog_fraction=args.jog, jog_s=args.jog_s,
                          progress=lambda c: print(c.line(), flush=True))
    failed = [c for c in checks if not c.passed]
    if failed:
        raise DriveError(f"{len(failed)} of {len(checks)} checks failed (first: "
                         f"{failed[0].axis} {failed[0].name})")
    print(f"all {len(checks)} checks passed", file=sys.stderr)
    return 0


def run_sim(args: argparse.Namespace) -> int:
    import signal
    import threading

    from spfinger.commands._args import bus_settings
    from spfinger.drivers.bus import open_bus
    from spfinger.drivers.config import load_drive_config
    from spfinger.sim.can_server import serve
    from spfinger.sim.truth import resolve_truth

    cfg = load_drive_config(args.drives)
    truth = resolve_truth(args.truth)[0]
    hand_sim = None
    if args.hand is not None:
        from dataclasses import replace

        from spfinger.hand import load_hand, sim_fingers
        from spfinger.kinematics import InputError
        from spfinger.sim.drive import DriveEffects
        from spfinger.sim.hand import SimulatedHand, draw_hand_truth

        if args.world or args.truth:
            raise InputError("a hand's drives take neither --world nor --truth (the hidden "
                             "hand comes from --truth-seed)", column="--hand")
        hand = load_hand(args.hand)
        hand_truth = draw_hand_truth(sim_fingers(hand), args.truth_seed)
        hand_sim = SimulatedHand(hand_truth, period=hand.period_s,
                                 effects=DriveEffects.ideal() if args.ideal else None)
        cfg = replace(cfg, bitrate=hand.bitrate, period_s=hand.period_s)
        node_ids = tuple(i for f in hand.fingers for i in f.node_ids)
    else:
        node_ids = cfg.node_ids
    events = {}
    for option, text in (("--unplug", args.unplug), ("--fault", args.fault)):
        if text is None:
            continue
        events[option] = _node_at(text, option)
        if events[option][0] not in node_ids:
            from spfinger.kinematics import InputError

            raise InputError(f"is not one of the drives' node ids {node_ids}",
                             column=option, value=text)
    interface, channel, kwargs = bus_settings(args, cfg, default="udp_multicast")
    bus = open_bus(interface, channel, cfg.bitrate, **kwargs)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    try:
        syncs = serve(bus, truth, node_ids=node_ids, period=cfg.period_s, finger=hand_sim,
                      ideal=args.ideal, clock=args.clock, stop=stop, seconds=args.seconds,
                      on_ready=lambda: print("ready", flush=True), world=args.world,
                      truth_spec=args.truth, unplug=events.get("--unplug"),
                      fault=events.get("--fault"))
    finally:
        bus.shutdown()
    print(f"served {syncs} SYNC cycles", file=sys.stderr)
    return 0


def _node_at(text: str, option: str) -> tuple[int, float]:
    """``NODE@SECONDS`` → (node, seconds), checked."""
    from spfinger.kinematics import InputError

    node, _, after = text.partition("@")
    try:
        out = (int(node), float(after))
    except ValueError:
        raise InputError("is NODE@SECONDS (e.g. 2@3.5)", column=option, value=text) from None
    if not (1 <= out[0] <= 127 and 0 <= out[1] < 1e6):
        raise InputError("node 1..127, seconds >= 0", column=option, value=text)
    return out


def run_bridge(args: argparse.Namespace) -> int:
    import signal
    import threading

    from spfinger.drivers.bus import open_bus, parse_bus_kwargs
    from spfinger.kinematics import InputError
    from spfinger.sim.bridge import Impairment, parse_loss
    from spfinger.sim.bridge import run_bridge as bridge

    cut = None if args.cut is None else _node_at(args.cut, "--cut")
    try:
        imp = Impairment(loss=parse_loss(args.loss), latency_s=args.latency_ms / 1e3,
                         jitter_s=args.jitter_ms / 1e3, babble_hz=args.babble_hz,
                         seed=args.seed, cut=cut)
    except ValueError as exc:
        raise InputError(str(exc), column="--loss", value=args.loss) from None
    host = open_bus(args.host_interface, args.host_channel,
                    **parse_bus_kwargs(args.host_bus_kwargs))
    drives = open_bus(args.drives_interface, args.drives_channel,
                      **parse_bus_kwargs(args.drives_bus_kwargs))
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    timer = threading.Timer(args.seconds, stop.set)
    timer.daemon = True
    timer.start()
    try:
        stats = bridge(host, drives, imp, stop, on_ready=lambda: print("ready", flush=True))
    finally:
        timer.cancel()
        host.shutdown()
        drives.shutdown()
    print(f"bridge: {imp.describe()}", file=sys.stderr)
    for key in sorted(stats):
        print(f"  {key}: {stats[key]}", file=sys.stderr)
    return 0


def run(args: argparse.Namespace) -> int:
    from spfinger.calib.drives import AXES, identify_drives
    from spfinger.kinematics import InputError, load_params, save_params
    from spfinger.sim.truth import resolve_truth

    if not 0 < args.fraction <= 1:
        raise InputError("--fraction must be in (0, 1]", column="--fraction",
                         value=args.fraction)
    if not 0.05 <= args.hold <= 5:
        raise InputError("--hold must be 0.05-5 s", column="--hold", value=args.hold)
    params = load_params(args.params)
    truth = resolve_truth(args.truth)[0]
    backend = backend_from(args)
    with backend.open(truth, params) as (finger, _):
        print(f"identifying the drives on the {backend.describe()} backend", file=sys.stderr)
        ident = identify_drives(finger, params.limits, params.speed_limits,
                                fraction=args.fraction, hold_s=args.hold,
                                progress=lambda s: print(s, file=sys.stderr))
    source = f"spfinger identify-drives, {args.backend} backend" + (
        f" ({args.interface})" if args.backend == "can" else "")
    save_params(ident.applied_to(params, source), args.out)
    units = ("rad", "mm", "mm")
    print("motor   tau (ms)          velocity gain       delay   fit RMS")
    for a, u in zip(ident.axes, units, strict=True):
        print(f"{AXES[a.axis]:5s} {1000 * a.tau_s:7.2f} ± {1000 * a.tau_sigma_s:5.2f}   "
              f"{a.velocity_gain:.4f} ± {a.gain_sigma:.4f}   {a.delay_periods} T   "
              f"{a.rms:.2g} {u}")
    print(f"wrote {args.out}")
    return 0
