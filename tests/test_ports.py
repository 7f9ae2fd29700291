"""Ports of instance i as in PX4 SITL (docs/architecture.md, "Processes and links"): exhaustively
over the valid instances 0..99, no port is shared except the GCS's 14550."""

from __future__ import annotations

import collections
import dataclasses

import pytest

from qafttc_mav.mavlink.ports import InstancePorts, instance_ports

INSTANCES = range(100)
OWN = ("gcs_local", "offboard_local", "companion")      # every port but the shared gcs_remote


def test_px4_ports_of_the_first_instances():
    assert instance_ports(0) == InstancePorts(0, 14550, 18570, 14580, 14540)
    p = instance_ports(9)
    assert (p.gcs_remote, p.gcs_local, p.offboard_local, p.companion) == (14550, 18579, 14589, 14549)
    assert p.sysid == 10
    p = instance_ports(10)
    assert (p.gcs_local, p.offboard_local, p.companion) == (18580, 14590, 14680)
    assert instance_ports(99).companion == 14769


def test_every_instance_shares_only_the_gcs_remote():
    assert {instance_ports(i).gcs_remote for i in INSTANCES} == {14550}
    owners = collections.defaultdict(list)
    for i in INSTANCES:
        p = instance_ports(i)
        for name in OWN:
            owners[getattr(p, name)].append((i, name))
    shared = {port: who for port, who in owners.items() if len(who) > 1}
    assert not shared, f"ports used twice: {shared}"
    assert 14550 not in owners, f"14550 used as {owners.get(14550)}"
    assert len(owners) == len(OWN) * len(INSTANCES)
    assert all(0 < port < 65536 for port in owners)


def test_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        instance_ports(0).companion = 1


@pytest.mark.parametrize("bad", [-1, 100, 1000, 1.5, "3", True, None])
def test_invalid_instance_is_a_clear_error(bad):
    with pytest.raises(ValueError, match=r"instance must be an integer in 0\.\.99"):
        instance_ports(bad)



def test_free_udp_port_never_hands_out_the_same_port_twice_in_a_row(monkeypatch):
    """The kernel may give one free port to two bind(0) calls in a row (a SITL and a companion
    then collide): free_udp_port skips a port it handed out within its last 64."""
    from qafttc_mav.orchestration import supervision
    given = iter([47001, 47001, 47001, 47002])          # what the kernel's bind(0) returns

    class FakeSocket:
        def __init__(self, *a):
            self.port = next(given)

        def bind(self, addr):
            assert addr == ("127.0.0.1", 0)

        def getsockname(self):
            return ("127.0.0.1", self.port)

        def close(self):
            pass

    monkeypatch.delenv(supervision.PORT_SHARE_ENV, raising=False)
    monkeypatch.setattr(supervision, "_HANDED_OUT", [])
    monkeypatch.setattr(supervision.socket, "socket", FakeSocket)
    assert [supervision.free_udp_port(), supervision.free_udp_port()] == [47001, 47002]


@pytest.mark.parametrize("share", ["0/2", "1/2", "2/3"])
def test_parallel_workers_hand_out_disjoint_ports(monkeypatch, share):
    """QAFTTC_PORT_SHARE=i/n (set for each pytest-xdist worker, inherited by what it starts):
    only ports p with p % n == i, so two workers never hand out one port."""
    from qafttc_mav.orchestration import supervision
    i, n = (int(a) for a in share.split("/"))
    monkeypatch.setenv(supervision.PORT_SHARE_ENV, share)
    monkeypatch.setattr(supervision, "_HANDED_OUT", [])
    ports = [supervision.free_udp_port() for _ in range(40)]
    assert len(set(ports)) == 40 and all(p % n == i for p in ports)


@pytest.mark.parametrize("bad", ["", "x", "1/0", "1/2/3"])
def test_an_unusable_port_share_is_no_share(monkeypatch, bad):
    from qafttc_mav.orchestration import supervision
    monkeypatch.setenv(supervision.PORT_SHARE_ENV, bad)
    assert supervision._port_share() == (0, 1)


def test_free_udp_ports_are_distinct_and_bindable():
    import socket
    from qafttc_mav.orchestration.supervision import free_udp_port
    ports = [free_udp_port() for _ in range(64)]
    assert len(set(ports)) == 64
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", ports[-1]))          # nothing is bound to it
    finally:
        s.close()
