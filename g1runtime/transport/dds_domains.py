"""Claiming a DDS domain id that nothing else on this machine uses.

A dry run starts its own mirror on a private domain so that it never meets another run: two
runs on one domain see each other's rt/lowcmd writer (a `foreign_writer` fault) or, worse, each
other's state. A random pick is a guess, and guesses collide (a mirror still shutting down, a
second test suite, a user's simulator on domain 1). A domain is taken here only when it is free:

- no process of this project holds it: each claim is a bound abstract Unix socket named after
  the domain (Linux; no file, nothing left behind, released by the kernel when the holder exits),
  and only one socket can have a name;
- no CycloneDDS participant of any program uses it: on loopback every participant binds its
  participant-index ports (7410 + 250·id + 2·index, index 0..9: `dds.config_xml`) and on a NIC
  the discovery port 7400 + 250·id; a port another socket holds cannot be bound again.

A claim is held for the life of the process that picked the id (`private_domain`): the children
it starts with `--domain N` (the mirror) live no longer than it does.
"""

from __future__ import annotations

import errno
import random
import socket
from dataclasses import dataclass

from g1runtime.transport.base import TransportError

PORT_BASE, DOMAIN_GAIN, UNICAST_OFFSET, PARTICIPANT_GAIN = 7400, 250, 10, 2
"""CycloneDDS's default RTPS port mapping (the OMG DDSI defaults PB, DG, d1, PG)."""
MAX_PARTICIPANT_INDEX = 9
"""CycloneDDS 0.10's default MaxAutoParticipantIndex: indices 0..9 on loopback."""
PRIVATE_DOMAINS = (100, 199)
"""Where a command that starts its own mirror picks a domain (0 is the robot's, 1 the simulators')."""
TEST_DOMAINS = (2, 99)
"""Where the test suite picks its domains: below every command's range."""

_held: list[DomainClaim] = []
"""Claims kept for the life of this process (`private_domain`)."""


@dataclass(eq=False)
class DomainClaim:
    """A domain id held by this process until `release()` (or its exit)."""

    domain: int
    _socket: socket.socket

    def release(self) -> None:
        self._socket.close()

    def __enter__(self) -> DomainClaim:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def _ports(domain: int) -> list[int]:
    base = PORT_BASE + DOMAIN_GAIN * domain
    return [base] + [base + UNICAST_OFFSET + PARTICIPANT_GAIN * i for i in range(MAX_PARTICIPANT_INDEX + 1)]


def _port_taken(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.bind(("0.0.0.0", port))  # no SO_REUSEADDR: fails while any socket holds the port
        except OSError as exc:
            if exc.errno in (errno.EADDRINUSE, errno.EACCES):
                return True
            raise
    return False


def participants_present(domain: int) -> bool:
    """Whether a CycloneDDS participant of any program holds one of `domain`'s ports here."""
    return any(_port_taken(port) for port in _ports(domain))


def claim_domain(domain: int) -> DomainClaim | None:
    """`domain` for this process if no claim and no participant holds it, else None."""
    holder = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    try:
        holder.bind(f"\0g1runtime.dds-domain.{domain}")
    except OSError as exc:
        holder.close()
        if exc.errno == errno.EADDRINUSE:
            return None
        raise
    if participants_present(domain):
        holder.close()
        return None
    return DomainClaim(domain, holder)


def claim_free_domain(first: int, last: int) -> DomainClaim:
    """A claim on a free domain in first..last (tried in random order), or TransportError."""
    candidates = list(range(first, last + 1))
    random.SystemRandom().shuffle(candidates)
    for domain in candidates:
        claim = claim_domain(domain)
        if claim is not None:
            return claim
    raise TransportError(
        f"no free DDS domain in {first}..{last}: every one has a participant or a claim on this "
        "machine; stop other runs or pass --domain"
    )


def private_domain(first: int = PRIVATE_DOMAINS[0], last: int = PRIVATE_DOMAINS[1]) -> int:
    """A free domain in first..last, claimed for the life of this process."""
    claim = claim_free_domain(first, last)
    _held.append(claim)
    return claim.domain
