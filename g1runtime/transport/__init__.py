"""Transports: framed CDR bytes under topic names, latest-value semantics (see `base`).

    with open_transport("dds", Role.CONTROLLER, iface="eth0", domain=0) as wire:
        wire.publish(Topic.LOWCMD, cmd_bytes)
        state = wire.latest(Topic.LOWSTATE)

`dds`, `zenoh` and `rpc` are imported only when asked for (the message types load CycloneDDS's
library anyway; zenoh's is loaded only by a process that opens a zenoh transport).
"""

from __future__ import annotations

from g1runtime.transport.base import (
    FRAMED_SIZE,
    PUBLISHES,
    SUBSCRIBES,
    TOPIC_TYPES,
    EndpointBase,
    LatestSlot,
    Role,
    Sample,
    Topic,
    Transport,
    TransportError,
    WriterInfo,
)
from g1runtime.transport.inproc import InprocBus, InprocEndpoint

KINDS = ("dds", "zenoh", "inproc")


def open_transport(kind: str, role: Role, **opts) -> Transport:
    """Open a `Transport` of `kind` for `role`.

    "dds": `open_dds(role, iface=..., domain=..., ...)`; "zenoh": `open_zenoh(role, mode=...,
    connect=..., listen=..., key_prefix=...)`; "inproc": needs `bus=InprocBus()`. Every kind takes
    `tag=` (what this endpoint's writers say they are, see `Transport.writers`).
    """
    if kind == "dds":
        from g1runtime.transport.dds import open_dds

        return open_dds(role, **opts)
    if kind == "zenoh":
        from g1runtime.transport.zenoh import open_zenoh

        return open_zenoh(role, **opts)
    if kind == "inproc":
        bus = opts.pop("bus", None)
        tag = opts.pop("tag", "")
        if not isinstance(bus, InprocBus) or opts:
            raise TypeError(
                "open_transport('inproc', role, bus=InprocBus()) takes the options bus "
                f"and tag; got {sorted(['bus', *opts]) if bus else sorted(opts)}"
            )
        return bus.endpoint(role, tag=tag)
    raise ValueError(f"unknown transport kind {kind!r}; expected one of {', '.join(KINDS)}")


__all__ = [
    "FRAMED_SIZE",
    "KINDS",
    "PUBLISHES",
    "SUBSCRIBES",
    "TOPIC_TYPES",
    "EndpointBase",
    "InprocBus",
    "InprocEndpoint",
    "LatestSlot",
    "Role",
    "Sample",
    "Topic",
    "Transport",
    "TransportError",
    "WriterInfo",
    "open_transport",
]
