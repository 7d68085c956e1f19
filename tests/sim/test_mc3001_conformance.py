"""CiA 301/402 conformance of the simulated MC3001, seen only through upstream ``canopen``.

The client side is canopen's own ``BaseNode402``/``RemoteNode`` (SDO client, PDO maps, NMT
master, EMCY consumer) built from the shipped EDS on python-can's ``virtual`` bus, which
hands every frame to another thread as a real adapter does. No spfinger code runs on the
client side; the drives run as in a process of their own (motors on wall-clock time).
Fault injection (an overcurrent EMCY) is the only use of the simulator's own API.
"""

from __future__ import annotations

import itertools
import struct
import time

import pytest

from spfinger.drivers.od import eds_path
from spfinger.sim.can_drives import SimulatedBusDrives
from spfinger.sim.drive import DriveEffects
from spfinger.sim.finger import SimulatedFinger
from spfinger.sim.truth import default_truth

canopen = pytest.importorskip("canopen")
can = pytest.importorskip("can")
_channels = itertools.count()


class Rig:
    """Simulated drives on one virtual channel, an upstream canopen master on another bus."""

    def __init__(self) -> None:
        ch = f"conformance-{next(_channels)}"
        self.master = canopen.Network()
        self.master.connect(interface="virtual", channel=ch)
        self.frames: list[tuple[float, int, bytes]] = []
        self.master.notifier.add_listener(self._record)
        self.sim_bus = can.Bus(interface="virtual", channel=ch)
        self.finger = SimulatedFinger(default_truth(), effects=DriveEffects.ideal())
        self.sim = SimulatedBusDrives(self.sim_bus, self.finger, clock="wall")
        self.eds = str(eds_path())

    def _record(self, msg) -> None:
        self.frames.append((time.monotonic(), msg.arbitration_id, bytes(msg.data)))

    def node(self, node_id: int = 2, cls=None):
        node = (cls or canopen.RemoteNode)(node_id, self.eds)
        self.master.add_node(node)
        node.sdo.RESPONSE_TIMEOUT = 0.3
        return node

    def count(self, cob: int, since: float) -> int:
        return sum(1 for t, c, _ in self.frames if c == cob and t >= since)

    def close(self) -> None:
        self.master.sync.stop()
        self.sim.close()
        self.master.disconnect()
        self.sim_bus.shutdown()


@pytest.fixture()
def rig():
    r = Rig()
    yield r
    r.close()


def wait_for(predicate, timeout=2.0, what="condition"):
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.005)


def abort_code(call) -> int:
    with pytest.raises(canopen.SdoAbortedError) as err:
        call()
    return err.value.code


# -- CiA 301: boot-up, NMT, heartbeat, identity -----------------------------------------------

def test_boots_like_a_device_and_nmt_states_gate_pdo_and_sdo(rig):
    # every drive sent its boot-up frame (0x700 + id, one byte 0) when it came up
    for nid in (1, 2, 3):
        assert (0x700 + nid, b"\x00") in [(c, d) for _, c, d in rig.frames]
    node = rig.node(2)
    node.sdo[0x1017].raw = 20                          # heartbeat producer, ms
    assert node.nmt.wait_for_heartbeat(1.0) == "PRE-OPERATIONAL"
    # pre-operational: SYNC gets no TPDO
    rig.master.sync.start(0.01)
    t0 = time.monotonic()
    time.sleep(0.1)
    assert rig.count(0x282, t0) == 0
    node.nmt.state = "OPERATIONAL"
    wait_for(lambda: node.nmt.state == "OPERATIONAL" and rig.count(0x282, t0) >= 3,
             what="TPDO2 in operational")
    node.nmt.wait_for_heartbeat(1.0)
    assert node.nmt.state == "OPERATIONAL"
    # stopped: no PDO, no SDO, but the heartbeat says "stopped"
    node.nmt.state = "STOPPED"
    time.sleep(0.05)
    t1 = time.monotonic()
    time.sleep(0.1)
    assert rig.count(0x282, t1) == 0
    node.nmt.wait_for_heartbeat(1.0)
    assert node.nmt.state == "STOPPED"
    with pytest.raises(canopen.SdoCommunicationError):
        node.sdo.upload(0x1000, 0)
    node.nmt.state = "PRE-OPERATIONAL"
    assert node.sdo[0x1000].raw == 0x00420192        # answers SDO again


def test_resets_restore_defaults_and_boot_again(rig):
    node = rig.node(1)
    node.sdo[0x6081].raw = 12345                       # application object
    node.sdo[0x1017].raw = 30                          # communication object
    t0 = time.monotonic()
    node.nmt.state = "RESET COMMUNICATION"
    wait_for(lambda: any(c == 0x701 and d == b"\x00" and t >= t0 for t, c, d in rig.frames),
             what="boot-up after reset communication")
    assert node.sdo[0x1017].raw == 0 and node.sdo[0x6081].raw == 12345
    t1 = time.monotonic()
    node.nmt.state = "RESET"
    wait_for(lambda: any(c == 0x701 and d == b"\x00" and t >= t1 for t, c, d in rig.frames),
             what="boot-up after reset node")
    assert node.sdo[0x6081].raw == node.object_dictionary[0x6081].default
    # the other drives heard nothing addressed to them
    assert not any(c == 0x702 and d == b"\x00" and t >= t0 for t, c, d in rig.frames)


def test_mandatory_objects_identity_and_access_rights(rig):
    node = rig.node(3)
    od = canopen.import_od(rig.eds, 3)
    assert node.sdo[0x1000].raw == 0x00420192                  # CiA 402 servo drive
    assert node.sdo[0x1001].raw == 0
    assert node.sdo[0x1018][1].raw == od[0x1018][1].default   # vendor
    assert node.sdo[0x1018][2].raw == od[0x1018][2].default   # product
    assert node.sdo[0x1008].raw == od[0x1008].default
    assert node.sdo[0x1014].raw == 0x83                        # $NODEID + 0x80
    # read-only objects refuse writes (CiA 301 abort 0x06010002)
    for index in (0x1000, 0x6041, 0x6064, 0x6502, 0x6061):
        raw = od[index].encode_raw(1)
        assert abort_code(lambda i=index, r=raw: node.sdo.download(i, 0, r)) == 0x06010002
    assert abort_code(lambda: node.sdo.upload(0x2100, 0)) == 0x06020000    # no object
    assert abort_code(lambda: node.sdo.upload(0x607D, 3)) == 0x06090011    # no sub-index
    assert abort_code(lambda: node.sdo.upload(0x1016, 2)) == 0x06090011
    assert abort_code(lambda: node.sdo.download(0x6007, 0, struct.pack("<h", 7))) \
        == 0x06090031                                                       # above range
    assert abort_code(lambda: node.sdo.download(0x6060, 0, struct.pack("<b", 10))) \
        == 0x06090030                                                       # no torque mode
    assert abort_code(lambda: node.sdo.download(0x6040, 0, b"\x06")) == 0x06070010


# objects whose value is the drive's state, not a setting: read live, not as the EDS's default
_LIVE = {0x1001, 0x1003, 0x603F, 0x6041, 0x6061, 0x6064, 0x606C, 0x6077, 0x2320, 0x1010,
         0x1011, 0x6040}


def test_an_upstream_client_reads_every_eds_default_from_the_booted_drive(rig):
    """Every object the shipped EDS states a value for reads back by SDO from the booted
    simulated drive as stated, through canopen's own RemoteNode: device type, the four
    PDOs' communication and mapping, the error mask, the factor group, the limits."""
    node = rig.node(2)
    od = canopen.import_od(rig.eds, 2)
    checked, wrong = 0, []
    for index in od:
        obj = od[index]
        if index in _LIVE:
            continue
        subs = [obj[k] for k in obj.subindices] if hasattr(obj, "subindices") else [obj]
        for var in subs:
            if var.default is None or not var.readable:
                continue
            sub = var.subindex if hasattr(obj, "subindices") else 0
            got = var.decode_raw(node.sdo.upload(index, sub))
            checked += 1
            if got != var.default:
                wrong.append((hex(index), sub, got, var.default))
    assert not wrong, wrong
    assert checked > 100
    assert node.sdo[0x1000].raw == 0x00420192 and node.sdo[0x6502].raw & 0x200     # CST
    assert node.sdo[0x1A03][2].raw == 0x60770010 and node.sdo[0x1603][2].raw == 0x60710010
    assert node.sdo[0x2321][1].raw == 0xFFFF
    # a VAR has no sub-index 1; a store needs its signature
    assert abort_code(lambda: node.sdo.upload(0x6041, 1)) == 0x06090011
    assert abort_code(lambda: node.sdo.download(0x1010, 1, struct.pack("<I", 1))) \
        == 0x08000020
    node.sdo[0x1010][1].raw = 0x65766173                                   # "save"


def test_an_rpdo_written_target_reads_back_by_sdo(rig):
    node = _enable_moving(rig, 2)
    frame = struct.pack("<Hib", 0x0F, 12_345, 9)                 # RPDO3: cw, 0x60FF, mode
    rig.master.send_message(0x402, frame)
    wait_for(lambda: node.sdo[0x60FF].raw == 12_345, what="0x60FF from the RPDO")


# -- PDO mapping, transmission types, COB-IDs ----------------------------------------------

def test_pdo_remapping_transmission_types_and_cob_ids_are_honoured(rig):
    node = rig.node(2)
    node.tpdo.read()
    tp = node.tpdo[3]
    tp.clear()
    tp.add_variable(0x6041)
    tp.add_variable(0x6064)
    tp.add_variable(0x6061)                                 # 56 bits
    tp.trans_type = 2                                       # every second SYNC
    tp.enabled = True
    node.tpdo[1].cob_id = 0x1F2                             # statusword TPDO moved
    node.tpdo.save()
    node.tpdo.read()
    assert [v.index for v in node.tpdo[3]] == [0x6041, 0x6064, 0x6061]
    node.nmt.state = "OPERATIONAL"
    drive = rig.sim.drive(2)
    s0 = drive.syncs_seen
    t0 = time.monotonic()
    rig.master.sync.start(0.01)
    wait_for(lambda: rig.count(0x382, t0) >= 10, what="remapped TPDO3")
    syncs = drive.syncs_seen - s0          # (a virtual bus does not echo the master's own)
    assert abs(rig.count(0x382, t0) - syncs / 2) <= 1.5      # every second SYNC
    assert next(len(d) for t, c, d in rig.frames if c == 0x382 and t >= t0) == 7
    pos = node.sdo[0x6064].raw
    node.tpdo[3].wait_for_reception(1.0)
    assert abs(node.tpdo[3]["Position actual value"].raw - pos) <= 2
    # the statusword TPDO now comes on its new COB-ID (event-driven: on a change)
    node.sdo[0x6040].raw = 0x06
    wait_for(lambda: any(c == 0x1F2 for t, c, _ in rig.frames if t >= t0), what="0x1F2")
    assert not any(c == 0x182 for t, c, _ in rig.frames if t >= t0)


def test_invalid_pdo_changes_are_refused_with_the_cia301_codes(rig):
    node = rig.node(1)
    w = node.sdo.download
    # changing a valid PDO's COB-ID, or its mapping while valid
    assert abort_code(lambda: w(0x1801, 1, struct.pack("<I", 0x2A1))) == 0x06090030
    assert abort_code(lambda: w(0x1A01, 1, struct.pack("<I", 0x60640020))) == 0x06010000
    w(0x1801, 1, struct.pack("<I", 0x80000281))                     # invalidate
    assert abort_code(lambda: w(0x1A01, 1, struct.pack("<I", 0x60640020))) == 0x06010000
    w(0x1A01, 0, b"\x00")                                           # sub 0 first
    # not mappable, not in the dictionary, wrong length, too many bits
    assert abort_code(lambda: w(0x1A01, 1, struct.pack("<I", 0x60810020))) == 0x06040041
    assert abort_code(lambda: w(0x1A01, 1, struct.pack("<I", 0x21000010))) == 0x06040041
    assert abort_code(lambda: w(0x1A01, 1, struct.pack("<I", 0x60640010))) == 0x06040041
    for k in (1, 2, 3):
        w(0x1A01, k, struct.pack("<I", 0x60640020))
    assert abort_code(lambda: w(0x1A01, 0, b"\x03")) == 0x06040042   # 96 bits
    # an RPDO cannot carry a read-only object; reserved transmission types
    w(0x1400, 1, struct.pack("<I", 0x80000201))
    w(0x1600, 0, b"\x00")
    assert abort_code(lambda: w(0x1600, 1, struct.pack("<I", 0x60410010))) == 0x06040041
    assert abort_code(lambda: w(0x1800, 2, b"\xf5")) == 0x06090030
    assert abort_code(lambda: w(0x1800, 1, struct.pack("<I", 0x20000181))) == 0x06090030


# -- CiA 402 with canopen's BaseNode402 --------------------------------------------------------

def drive402(rig, node_id: int):
    """A BaseNode402 set up the way canopen's documentation does it. canopen takes a TPDO
    it has received twice for a periodic one and then waits for it: the statusword TPDO
    (event-driven) gets an event timer well inside canopen's 0.2 s wait."""
    node = rig.node(node_id, canopen.BaseNode402)
    node.nmt.state = "PRE-OPERATIONAL"
    node.tpdo.read()
    node.tpdo[1].event_timer = 50                           # ms
    node.tpdo[1].save()
    node.setup_402_state_machine()
    # the drive profiles and brakes by its own settings (the EDS's defaults are a slow
    # drive out of the box): what a master sets before it moves anything
    node.sdo[0x6081].raw = 100_000                          # profile velocity, counts/s
    node.sdo[0x6085].raw = 10_000_000                       # quick-stop deceleration
    node.nmt.state = "OPERATIONAL"
    return node


def test_basenode402_enables_switches_modes_moves_homes_and_disables(rig):
    node = drive402(rig, 2)
    assert node.tpdo[1].event_timer == 50
    node.state = "OPERATION ENABLED"
    assert node.state == "OPERATION ENABLED"
    # profile position: a set-point on the rising edge of bit 4, "target reached" after
    node.op_mode = "PROFILED POSITION"
    assert node.op_mode == "PROFILED POSITION"
    start = node.sdo[0x6064].raw
    move = 20_000                                            # counts (0.15 mm on m2)
    node.sdo[0x607A].raw = start - move
    node.controlword = 0x1F                                  # enable + new set-point
    wait_for(lambda: node.statusword & 0x1000, what="set-point acknowledge")
    node.controlword = 0x0F
    wait_for(lambda: node.statusword & 0x0400, timeout=3.0, what="target reached")
    assert abs(node.sdo[0x6064].raw - (start - move)) <= 4
    # profile velocity: it moves at the commanded speed
    node.op_mode = "PROFILED VELOCITY"
    assert node.op_mode == "PROFILED VELOCITY"
    node.sdo[0x60FF].raw = 50_000
    p0, t0 = node.sdo[0x6064].raw, time.monotonic()
    time.sleep(0.3)
    p1, t1 = node.sdo[0x6064].raw, time.monotonic()
    assert 0.6 * 50_000 < (p1 - p0) / (t1 - t0) < 1.3 * 50_000
    node.sdo[0x60FF].raw = 0
    # homing on the current position: position actual becomes the home offset
    node.sdo[0x607C].raw = 1000
    node.sdo[0x6098].raw = 37
    assert node.homing(timeout=2.0)
    assert node.op_mode == "HOMING"
    assert abs(node.sdo[0x6064].raw - 1000) <= 4
    # and back down the state machine
    node.state = "SWITCHED ON"
    node.state = "READY TO SWITCH ON"
    node.state = "SWITCH ON DISABLED"
    assert node.state == "SWITCH ON DISABLED"


def test_homing_to_the_mechanical_stop(rig):
    node = drive402(rig, 3)
    node.sdo[0x6098].raw = -1                               # to the stop below
    node.sdo[0x6099][1].raw = 600_000                       # counts/s (4.6 mm/s)
    node.sdo[0x607C].raw = 0
    axis = rig.finger.axes[2]
    assert node.homing(timeout=5.0)
    assert axis.x == pytest.approx(axis.dyn.travel[0], abs=1e-6)    # on the stop
    assert abs(node.sdo[0x6064].raw) <= 4                  # which reads as the home offset


def test_the_factor_group_sets_the_position_unit(rig):
    node = rig.node(2)
    before = node.sdo[0x6064].raw
    node.sdo[0x6092][1].raw = 2 * node.sdo[0x6092][1].raw     # twice the feed per rev
    assert abs(node.sdo[0x6064].raw - 2 * before) <= 2        # twice the user units
    node.sdo[0x6091][1].raw = 2                                # 2:1 gear: back to 1
    assert abs(node.sdo[0x6064].raw - before) <= 2
    assert abort_code(lambda: node.sdo.download(0x6091, 2, struct.pack("<I", 0))) \
        == 0x06090030


def test_state_table_details_fault_reaction_and_edge_triggered_reset(rig):
    node = drive402(rig, 1)
    node.state = "OPERATION ENABLED"
    node.op_mode = "PROFILED VELOCITY"
    node.sdo[0x60FF].raw = 4_000                             # 0.5 rad/s: 26 ms to stop
    time.sleep(0.1)                                          # moving
    rig.sim.drive(1).send_emcy(0x2310)                       # overcurrent (fault injection)
    assert node.sdo[0x6041].raw & 0x4F == 0x0F               # "fault reaction active"
    wait_for(lambda: any(e.code == 0x2310 for e in node.emcy.log), what="the EMCY")
    assert next(e for e in node.emcy.log if e.code == 0x2310).register & 0x01
    wait_for(lambda: node.state == "FAULT", what="fault")    # once stopped
    assert node.sdo[0x603F].raw == 0x2310 and node.sdo[0x1001].raw & 0x01
    assert node.sdo[0x1003][1].raw == 0x2310
    node.controlword = 0x80                                  # rising edge: reset
    wait_for(lambda: node.state == "SWITCH ON DISABLED", what="fault reset")
    assert node.sdo[0x1001].raw == 0
    rig.sim.drive(1).send_emcy(0x2310)
    wait_for(lambda: node.state == "FAULT", what="second fault")
    node.controlword = 0x80                                  # level, no edge: stays
    time.sleep(0.1)
    assert node.state == "FAULT"
    node.controlword = 0x00
    node.controlword = 0x80
    wait_for(lambda: node.state == "SWITCH ON DISABLED", what="reset on a new edge")
    node.controlword = 0x0E                                  # shutdown with bit 3 set
    wait_for(lambda: node.state == "READY TO SWITCH ON", what="shutdown")


def test_software_limits_hold_in_profile_position(rig):
    node = drive402(rig, 2)
    here = node.sdo[0x6064].raw
    node.sdo[0x607D][1].raw = here - 5_000
    node.sdo[0x607D][2].raw = here + 5_000
    node.state = "OPERATION ENABLED"
    node.op_mode = "PROFILED POSITION"
    node.sdo[0x607A].raw = here + 50_000
    node.controlword = 0x1F
    node.controlword = 0x0F
    wait_for(lambda: node.statusword & 0x0400, timeout=3.0, what="held at the limit")
    assert abs(node.sdo[0x6064].raw - (here + 5_000)) <= 4


# -- connection loss: heartbeat consumer, guarding, SYNC, with 0x6007 --------------------------

def _enable_moving(rig, node_id: int):
    node = drive402(rig, node_id)
    node.sdo[0x6007].raw = 3                                 # quick stop on a lost link
    node.state = "OPERATION ENABLED"
    node.op_mode = "PROFILED VELOCITY"
    node.sdo[0x60FF].raw = 20_000
    return node


@pytest.mark.parametrize(("option", "after", "resumes"), [
    (2, "SWITCH ON DISABLED", False), (1, "SWITCH ON DISABLED", False),
    (6, "QUICK STOP ACTIVE", True), (5, "QUICK STOP ACTIVE", True)])
def test_quick_stop_options_end_where_cia402_says(rig, option, after, resumes):
    """0x605A: 1/2 brake, then "switch on disabled", from where "enable operation" does
    nothing; 5/6 brake and hold "quick stop active", from where it resumes (transition
    16). Options 3, 4, 7, 8 (current limit, voltage limit) are refused."""
    node = _enable_moving(rig, 2)
    node.sdo[0x605A].raw = option
    node.sdo[0x6084].raw = 10_000_000                        # options 1, 5 brake on this
    time.sleep(0.05)
    node.controlword = 0x02                                  # quick stop
    wait_for(lambda: node.state == after, what=after)
    wait_for(lambda: node.sdo[0x606C].raw == 0, what="standstill")
    node.controlword = 0x0F                                  # enable operation
    time.sleep(0.05)
    assert (node.state == "OPERATION ENABLED") == resumes
    with pytest.raises(canopen.SdoAbortedError):
        node.sdo[0x605A].raw = 3


def test_a_quick_stop_brakes_on_0x6085_and_a_profile_runs_at_0x6081(rig):
    """From 20 000 counts/s at 0x6085 = 100 000 counts/s² the stop takes 0.2 s (not the
    motor's own limit); a profile move runs at its 0x6081."""
    node = _enable_moving(rig, 2)
    node.sdo[0x6085].raw = 100_000
    time.sleep(0.1)
    node.controlword = 0x02
    t0 = time.monotonic()
    wait_for(lambda: node.sdo[0x606C].raw == 0, what="standstill")
    assert time.monotonic() - t0 > 0.1           # (a lower bound: a loaded host is later)
    node.controlword = 0x00
    node.state = "OPERATION ENABLED"
    node.op_mode = "PROFILED POSITION"
    node.sdo[0x6081].raw = 5_000
    here = node.sdo[0x6064].raw
    node.sdo[0x607A].raw = here + 100_000
    node.controlword = 0x1F
    node.controlword = 0x0F
    speeds = []
    for _ in range(10):
        time.sleep(0.03)
        speeds.append(node.sdo[0x606C].raw)
    assert max(speeds) <= 5_000 * 1.01 and max(speeds) > 0.5 * 5_000, speeds


def test_heartbeat_loss_runs_the_abort_connection_option(rig):
    node = _enable_moving(rig, 2)
    hb = rig.master.bus.send_periodic(
        can.Message(arbitration_id=0x77F, data=[5], is_extended_id=False), 0.01)
    # consume node 127's heartbeat, 200 ms (a loaded machine may stall the sender)
    node.sdo[0x1016][1].raw = (0x7F << 16) | 200
    time.sleep(0.4)
    assert node.state == "OPERATION ENABLED"                 # alive: nothing happens
    hb.stop()
    # (how soon is a timing, for benchmarks/bench_failsafe.py: here, that it happens)
    assert node.emcy.wait(0x8130, timeout=5.0) is not None
    wait_for(lambda: node.state == "SWITCH ON DISABLED", what="quick stop, then disabled")
    assert node.sdo[0x1001].raw & 0x10                       # communication error


def test_node_guarding_answers_with_the_toggle_bit_and_life_guarding_stops(rig):
    node = _enable_moving(rig, 3)
    answers = []
    rig.master.subscribe(0x703, lambda cid, data, ts: answers.append(data[0]))
    node.sdo[0x100C].raw = 50                                # guard time, ms
    node.sdo[0x100D].raw = 4                                 # life time 200 ms
    node.nmt.start_node_guarding(0.05)
    wait_for(lambda: len(answers) >= 4, what="guarding answers")
    assert {a & 0x7F for a in answers} == {5}                # operational
    assert {a & 0x80 for a in answers[:4]} == {0, 0x80}      # the toggle bit alternates
    assert node.state == "OPERATION ENABLED"
    node.nmt.stop_node_guarding()
    assert node.emcy.wait(0x8130, timeout=1.0) is not None
    wait_for(lambda: node.state == "SWITCH ON DISABLED", what="life guarding stop")


def test_a_lost_sync_stops_the_drive(rig):
    node = _enable_moving(rig, 1)
    # a 50 ms communication cycle declared (SYNC comes every 10 ms): the drive gives up
    # after 20 declared periods, 1 s, long past any stall of a loaded test machine
    node.sdo[0x1006].raw = 50_000
    rig.master.sync.start(0.01)
    time.sleep(0.3)
    assert node.sdo[0x6041].raw & 0x6F == 0x27                # operation enabled
    rig.master.sync.stop()
    assert node.emcy.wait(0x8100, timeout=10.0) is not None
    wait_for(lambda: node.state == "SWITCH ON DISABLED", what="SYNC-loss stop")


def test_nmt_stop_runs_the_abort_connection_option(rig):
    node = _enable_moving(rig, 2)
    node.nmt.state = "STOPPED"
    time.sleep(0.2)
    node.nmt.state = "PRE-OPERATIONAL"
    wait_for(lambda: node.sdo[0x6041].raw & 0x4F == 0x40, what="switch on disabled")
    assert abs(rig.finger.axes[1].v) < 1e-9


def test_the_driver_and_the_drives_read_the_same_eds():
    from spfinger.drivers.od import object_dictionary

    od = object_dictionary(2)
    fresh = canopen.import_od(str(eds_path()), 2)
    assert sorted(od.indices) == sorted(fresh.indices)
    assert {0x1000, 0x1001, 0x1018, 0x1017, 0x1016, 0x6007, 0x607D, 0x6098} <= set(od.indices)
    assert od[0x1800][1].default == 0x182 and od[0x6041].access_type == "ro"


def test_an_unplugged_drive_stops_itself_by_its_heartbeat_watch(rig):
    """Its cable pulled: it hears no heartbeat (and sends nothing, no EMCY either), so its
    consumer runs out and 0x6007 = 3 quick-stops it."""
    node = _enable_moving(rig, 2)
    hb = rig.master.bus.send_periodic(
        can.Message(arbitration_id=0x77F, data=[5], is_extended_id=False), 0.01)
    try:
        node.sdo[0x1016][1].raw = (0x7F << 16) | 100
        time.sleep(0.2)
        sim = rig.sim.drive(2)
        assert sim.state == "operation enabled"
        sim.unplug()
        wait_for(lambda: sim.state != "operation enabled", what="its own stop")
        assert sim.state in ("quick stop active", "switch on disabled")
        assert sim.error_code == 0x8130
    finally:
        hb.stop()
