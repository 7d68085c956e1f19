"""The simulated MC3001's own mechanisms (``spfinger.sim.mc3001.SimulatedMC3001``), driven
through an upstream canopen client on the synchronous in-process bus: PDO tables rebuilt
when a master maps them (once, on the way to "operational", or at once while operational),
its own reads of its objects agreeing with what the SDO server answers, and the watch
callback. The CiA 301/402 behaviour a master sees is in ``test_mc3001_conformance.py``."""

from __future__ import annotations

import itertools

import pytest

from spfinger.drivers.bus import open_bus, stop_notifier
from spfinger.drivers.od import OD, SYNC_ID, object_dictionary
from spfinger.sim.drive import DriveEffects
from spfinger.sim.finger import SimulatedFinger
from spfinger.sim.mc3001 import SimulatedMC3001
from spfinger.sim.truth import default_truth

canopen = pytest.importorskip("canopen")
_channels = itertools.count()


class Rig:
    """One simulated drive (node 1) and an upstream canopen master on a synchronous bus."""

    def __init__(self) -> None:
        ch = f"mc3001-{next(_channels)}"
        self.sim_net, self.master = canopen.Network(open_bus("synchronous", ch)), \
            canopen.Network(open_bus("synchronous", ch))
        self.sim_net.connect()
        self.master.connect()
        self.armed = 0
        finger = SimulatedFinger(default_truth(), effects=DriveEffects.ideal())
        self.drive = SimulatedMC3001(self.sim_net, 1, finger.axes[0], finger.axes[0].units,
                                     on_armed=self._armed)
        self.node = canopen.RemoteNode(1, object_dictionary(1))
        self.master.add_node(self.node)
        self.node.sdo.RESPONSE_TIMEOUT = 0.2
        self.tpdos: list[bytes] = []
        self.master.subscribe(0x181, lambda cob, data, t: self.tpdos.append(bytes(data)))

    def _armed(self) -> None:
        self.armed += 1

    def syncs(self, n: int) -> int:
        """Send n SYNCs; how many TPDO1 frames came back."""
        before = len(self.tpdos)
        for _ in range(n):
            self.master.send_message(SYNC_ID, b"")
            self.drive.on_sync()        # the bus-level glue does this after the physics
        return len(self.tpdos) - before

    def close(self) -> None:
        for net in (self.sim_net, self.master):
            stop_notifier(net)
            net.bus.shutdown()


@pytest.fixture()
def rig():
    r = Rig()
    yield r
    r.close()


def _map_tpdo1_statusword(node, ttype: int) -> None:
    """TPDO1 ← the statusword, on every ``ttype``-th SYNC (CiA 301: invalid while mapped)."""
    comm, mapping = OD.TPDO_COMM, OD.TPDO_MAP
    node.sdo[comm][1].raw = 0x80000181
    node.sdo[mapping][0].raw = 0
    node.sdo[mapping][1].raw = (OD.STATUSWORD << 16) | 16
    node.sdo[mapping][0].raw = 1
    node.sdo[comm][2].raw = ttype
    node.sdo[comm][1].raw = 0x181


def test_a_pdo_mapped_before_operational_runs_once_operational(rig):
    rig.master.nmt.send_command(0x80)               # pre-operational
    _map_tpdo1_statusword(rig.node, 2)
    assert rig.syncs(4) == 0                        # no PDO outside "operational"
    rig.master.nmt.send_command(0x01)               # operational: the tables are built
    assert rig.syncs(6) == 3                        # every second SYNC
    assert all(len(d) == 2 for d in rig.tpdos)      # the statusword alone


def test_a_pdo_remapped_while_operational_takes_effect_at_once(rig):
    rig.master.nmt.send_command(0x80)
    _map_tpdo1_statusword(rig.node, 1)
    rig.master.nmt.send_command(0x01)
    assert rig.syncs(4) == 4
    _map_tpdo1_statusword(rig.node, 3)              # remapped without leaving operational
    assert rig.syncs(6) == 2


def test_the_drives_own_reads_agree_with_its_sdo_server(rig):
    """``value`` reads the store directly (not through the server's path): it must give
    what an SDO upload gives, for every object, defaults, written values and live ones."""
    rig.node.sdo[OD.SOFTWARE_LIMITS][1].raw = -12345          # a written value
    rig.node.sdo[OD.CONSUMER_HEARTBEAT][1].raw = (0x7F << 16) | 500
    od = rig.drive.od
    checked = 0
    for index in od:
        obj = od[index]
        subs = [(s, obj[s]) for s in obj.subindices] if hasattr(obj, "subindices") \
            else [(0, obj)]
        for sub, var in subs:
            if not var.readable or var.data_type not in canopen.objectdictionary.INTEGER_TYPES:
                continue
            try:
                raw = rig.node.sdo.upload(index, sub)
            except canopen.SdoAbortedError:
                continue
            assert rig.drive.value(index, sub) == var.decode_raw(raw), (hex(index), sub)
            checked += 1
    assert checked > 100
    assert rig.drive.value(OD.SOFTWARE_LIMITS, 1) == -12345


def test_arming_a_watch_calls_back(rig):
    before = rig.armed
    rig.node.sdo[OD.CONSUMER_HEARTBEAT][1].raw = (0x7F << 16) | 60     # heartbeat consumer
    assert rig.armed > before
    before = rig.armed
    rig.node.sdo[OD.CYCLE_PERIOD].raw = 10_000                          # the SYNC watch
    assert rig.armed > before
    assert rig.drive.shortest_watch() == pytest.approx(0.06)
