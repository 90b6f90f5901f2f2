"""wireless_remote bytes: the recorded vector, round trips, edge detection."""

from __future__ import annotations

import pytest

from firmware_msgs import codec, remote
from firmware_msgs.remote import Key, KeyEdges, RemoteState
from tests.support.vectors import load_vector


def test_recorded_remote_vector():
    rec = codec.decode_lowstate(load_vector("lowstate_remote"))
    state = remote.decode(bytes(rec["wireless_remote"]))
    assert state.keys == Key.START | Key.A
    assert state.pressed(Key.START) and state.pressed(Key.A) and not state.pressed(Key.SELECT)
    assert (state.lx, state.rx, state.ry, state.ly) == (-0.5, 0.25, 0.0, 0.75)


def test_encode_matches_recorded_bytes():
    rec = codec.decode_lowstate(load_vector("lowstate_remote"))
    state = RemoteState(keys=Key.START | Key.A, lx=-0.5, rx=0.25, ry=0.0, ly=0.75)
    assert remote.encode(state) == bytes(rec["wireless_remote"])


def test_roundtrip_every_key():
    for key in Key:
        assert remote.decode(remote.encode(RemoteState(keys=key))).keys == key


def test_wrong_size():
    with pytest.raises(ValueError, match="got 39 bytes, expected 40"):
        remote.decode(b"\0" * 39)


def test_edges_fire_once_per_press():
    edges = KeyEdges()
    assert edges.update(Key.A) == Key.A
    assert edges.update(Key.A) == Key(0)
    assert edges.update(Key.A | Key.START) == Key.START
    assert edges.update(Key(0)) == Key(0)
    assert edges.update(Key.A) == Key.A
