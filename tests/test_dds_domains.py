"""Claiming a free DDS domain: a claim excludes every other claimant, a participant of any program
makes its domain taken, and a private pick never lands on either (real CycloneDDS on loopback)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from g1runtime.transport import open_transport
from g1runtime.transport.base import Role, TransportError
from g1runtime.transport.dds_domains import claim_domain, claim_free_domain, participants_present
from tests.support.loopback import fresh_domain

HOLD = (
    "import sys, time; from g1runtime.transport.dds_domains import claim_domain; "
    "c = claim_domain(int(sys.argv[1])); print(c is not None, flush=True); time.sleep(30)"
)


def test_a_claim_excludes_another_process_until_it_exits():
    domain = fresh_domain()  # claimed by this process: nobody else may take it
    other = subprocess.Popen([sys.executable, "-c", HOLD, str(domain)], stdout=subprocess.PIPE, text=True)
    try:
        assert other.stdout.readline().strip() == "False"
    finally:
        other.kill()
        other.wait()


def test_a_participant_of_another_program_makes_its_domain_taken():
    with claim_free_domain(2, 99) as claim:
        domain = claim.domain
        claim.release()  # nobody of ours holds it now: only the participant below can say it is in use
        assert not participants_present(domain)
        with open_transport("dds", Role.MONITOR, iface="lo", domain=domain):
            assert participants_present(domain)
            assert claim_domain(domain) is None
        assert not participants_present(domain)
        again = claim_domain(domain)
        assert again is not None
        again.release()


def test_a_free_pick_skips_claimed_and_used_domains_and_says_when_none_is_left():
    claimed = fresh_domain()  # held by this suite
    with pytest.raises(TransportError, match=rf"no free DDS domain in {claimed}..{claimed}: .* pass --domain"):
        claim_free_domain(claimed, claimed)
    with claim_free_domain(2, 99) as claim:
        used = claim.domain
    with open_transport("dds", Role.MONITOR, iface="lo", domain=used):
        with pytest.raises(TransportError, match="no free DDS domain"):
            claim_free_domain(used, used)
