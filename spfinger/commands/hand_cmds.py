"""``spfinger hand-check``: a hand file read, its fingers placed, its bus planned."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from spfinger.commands._args import in_path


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
    for c in clearances(hand):
        verdict = "clear" if c.clear else "COLLIDE (links closer than two radii)"
        print(f"  {c.a}–{c.b}: swept links come within {c.distance_mm:.1f} mm: {verdict}")
    plan = bus_plan(hand)
    print("bus: " + plan.text())
    hits = [c for c in clearances(hand) if not c.clear]
    if not plan.ok:
        print(f"spfinger hand-check: {args.hand}: {plan.text()}", file=sys.stderr)
        return 1
    if hits:
        c = hits[0]
        print(f"spfinger hand-check: {args.hand}: fingers {c.a} and {c.b} can collide "
              f"(swept links within {c.distance_mm:.1f} mm; move their mounts apart)",
              file=sys.stderr)
        return 1
    return 0
