"""DDS transport on real CycloneDDS 0.10 over loopback: config, SDK interop, padding, domains (the shared
contract: tests/test_transport_contract.py)."""

from __future__ import annotations

import pytest

from firmware_msgs.codec import decode_lowstate
from g1runtime.transport import Role, Topic, TransportError
from g1runtime.transport.dds import DdsConfig, config_xml, open_dds
from tests.support.loopback import publish_until
from tests.support.transport_peer import PeerProcess
from tests.support.vectors import load_vector

LOWSTATE_REMOTE = load_vector("lowstate_remote")
LOWCMD = load_vector("lowcmd_ramp")


# -- config and bad input (no network) -------------------------------------------------------------


def test_config_names_the_interface_and_never_autodetermines():
    lo = config_xml(DdsConfig(iface="lo", domain=7))
    assert '<NetworkInterface name="lo"' in lo
    assert "autodetermine" not in lo
    assert '<Peer address="127.0.0.1"/>' in lo and "<ParticipantIndex>auto" in lo
    assert "<AllowMulticast>false</AllowMulticast>" in lo
    eth = config_xml(DdsConfig(iface="eth0", domain=0))
    assert '<NetworkInterface name="eth0" priority="default" multicast="default"/>' in eth
    assert "autodetermine" not in eth and "<Peers>" not in eth  # multicast discovery, as the G1
    robot_peer = config_xml(DdsConfig(iface="eth0", peers=("192.168.123.161",)))
    assert '<Peer address="192.168.123.161"/>' in robot_peer


def test_unknown_interface_names_it_and_lists_the_available_ones(domain):
    with pytest.raises(
        TransportError,
        match=r"interface 'eth9' not found; available: .*\blo\b.*"
        r"; pass --iface",
    ):
        open_dds(Role.CONTROLLER, iface="eth9", domain=domain)


@pytest.mark.parametrize("bad", [233, -1, 1000, "0"])
def test_domain_out_of_range_is_a_clear_error(bad):
    with pytest.raises(
        TransportError,
        match=rf"DDS domain {bad!r} out of range: expected an "
        r"integer 0\.\.232",
    ):
        open_dds(Role.CONTROLLER, iface="lo", domain=bad)


def test_bad_peer_and_receive_mode_are_clear_errors():
    with pytest.raises(ValueError, match=r"discovery peer 'robot' is not an IPv4 address"):
        DdsConfig(iface="lo", peers=("robot",))
    with pytest.raises(ValueError, match=r"receive='poll': expected one of waitset, listener"):
        DdsConfig(iface="lo", receive="poll")


# -- two processes ------------------------------------------------------------------------------


def test_interop_with_the_sdk_typed_idlstruct_path(domain, tmp_path):
    """A plain typed DataWriter/DataReader (as Unitree's SDK uses) talks to our raw bytes."""
    with (
        PeerProcess(
            "--kind",
            "sdk",
            "--domain",
            str(domain),
            "--publish",
            "rt/lowstate=tests/vectors/lowstate_remote.cdr",
            "--expect",
            "rt/lowcmd",
            "--out",
            str(tmp_path),
        ) as sdk,
        open_dds(Role.CONTROLLER, iface="lo", domain=domain) as ctrl,
    ):
        sdk.wait_line("ready")
        state = publish_until(
            ctrl,
            Topic.LOWCMD,
            LOWCMD,
            lambda: ctrl.latest(Topic.LOWSTATE),
            "rt/lowstate from the typed SDK-style writer",
        )
        sdk.wait_line("got rt/lowcmd")
        assert sdk.stop() == 0, sdk.stderr
    assert state.data == LOWSTATE_REMOTE  # typed serialize() == the recorded SDK bytes
    assert decode_lowstate(state.data).crc_ok
    # our raw bytes deserialized into hg.LowCmd_ and re-serialized are the same bytes
    assert (tmp_path / "rt_lowcmd.bin").read_bytes() == LOWCMD


# -- semantics in one process (two participants on one domain; the shared contract is
#    tests/test_transport_contract.py) ----------------------------------------------------------


def test_padding_is_invisible_to_the_reader(domain):
    imu = b"\x00\x01\x00\x00" + bytes(range(54))  # IMUState_: 58 bytes, DDS pads to 60
    with (
        open_dds(Role.ROBOT, iface="lo", domain=domain) as robot,
        open_dds(Role.CONTROLLER, iface="lo", domain=domain) as ctrl,
    ):
        sample = publish_until(
            robot, Topic.SECONDARY_IMU, imu, lambda: ctrl.latest(Topic.SECONDARY_IMU), "rt/secondary_imu"
        )
    assert sample.data == imu


def test_same_domain_in_one_process_needs_the_same_config(domain):
    with open_dds(Role.ROBOT, iface="lo", domain=domain):
        with pytest.raises(
            TransportError,
            match=rf"DDS domain {domain} is already open in this "
            r"process with another config",
        ):
            open_dds(Role.CONTROLLER, iface="lo", domain=domain, peers=("127.0.0.2",))


def test_the_participant_of_a_closed_transport_is_an_error(domain):
    ctrl = open_dds(Role.CONTROLLER, iface="lo", domain=domain)
    assert ctrl.participant is not None  # RPC runs on it while open
    ctrl.close()
    with pytest.raises(TransportError, match="closed"):
        _ = ctrl.participant
