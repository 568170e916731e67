"""Link fault injection: the seeded injector in memory, then a vehicle behind a faulty link."""

from __future__ import annotations

import math

import numpy as np
import pytest

from simvehicle.faults import FaultInjector, LinkFaults


def _run(faults: LinkFaults, n: int = 2000, seed: int = 7, step_s: float = 0.001):
    """Feed n numbered datagrams one per step; return the released order."""
    inj = FaultInjector(faults, seed)
    out: list[int] = []
    t = 0.0
    for k in range(n):
        inj.submit(k.to_bytes(4, "little"), t)
        out += [int.from_bytes(d, "little") for d in inj.release(t)]
        t += step_s
    out += [int.from_bytes(d, "little") for d in inj.release(math.inf)]
    return inj, out


def test_perfect_link_passes_everything_in_order_at_once():
    inj = FaultInjector(LinkFaults(), 0)
    inj.submit(b"a", 1.0)
    assert inj.release(1.0) == [b"a"]
    assert inj.pending() == 0
    assert LinkFaults().is_perfect


def test_loss_rate_matches_the_setting():
    inj, out = _run(LinkFaults(loss_pct=20.0), n=5000)
    lost = 5000 - len(out)
    assert inj.stats.dropped == lost
    # Binomial(5000, 0.2): sd ~ 28; 5 sd bounds.
    assert 1000 - 145 < lost < 1000 + 145
    assert out == sorted(out)  # loss alone never reorders


def test_delay_holds_datagrams_until_due():
    inj = FaultInjector(LinkFaults(delay_s=0.05), 0)
    inj.submit(b"x", 10.0)
    assert inj.release(10.049) == []
    assert inj.next_due_s() == pytest.approx(10.05)
    assert inj.release(10.05) == [b"x"]


def test_duplication_copies_datagrams():
    inj, out = _run(LinkFaults(duplicate_pct=30.0, duplicate_gap_s=0.002), n=3000)
    dup = len(out) - 3000
    assert dup == inj.stats.duplicated
    assert 900 - 130 < dup < 900 + 130
    counts = np.bincount(out)
    assert set(np.unique(counts)) == {1, 2}


def test_reordering_lets_later_datagrams_overtake():
    inj, out = _run(LinkFaults(reorder_pct=10.0, reorder_hold_s=0.01), n=2000)
    assert sorted(out) == list(range(2000))  # nothing lost, nothing duplicated
    inversions = sum(1 for a, b in zip(out, out[1:], strict=False) if b < a)
    assert inversions > 100
    assert inj.stats.reordered > 100


def test_same_seed_same_faults_other_seed_other_faults():
    f = LinkFaults(loss_pct=10, jitter_s=0.003, duplicate_pct=5, reorder_pct=5)
    _, a = _run(f, seed=3)
    _, b = _run(f, seed=3)
    _, c = _run(f, seed=4)
    assert a == b
    assert a != c


@pytest.mark.parametrize(
    "kwargs",
    [{"loss_pct": -1}, {"loss_pct": 101}, {"delay_s": -0.1}, {"jitter_s": math.nan},
     {"duplicate_pct": "5"}],
)
def test_bad_fault_settings_are_refused_with_the_field_name(kwargs):
    name = next(iter(kwargs))
    with pytest.raises(ValueError, match=name):
        LinkFaults(**kwargs)


# ------------------------------------------------------------------ over real UDP

def _ping_rtt_s(c, seq: int) -> float | None:
    import time

    t0 = time.monotonic()
    c.mav.ping_send(int(t0 * 1e6), seq, 0, 0)
    try:
        c.wait("PING", lambda m: m.seq == seq and m.target_system == 255, timeout_s=0.5)
    except TimeoutError:
        return None
    return time.monotonic() - t0


def test_vehicle_behind_a_lossy_slow_duplicating_reordering_link(sim_factory):
    from pymavlink.dialects.v20 import common as mavlink2

    from .mavclient import Client

    faults = LinkFaults(loss_pct=20.0, delay_s=0.02, jitter_s=0.01, duplicate_pct=10.0,
                        duplicate_gap_s=0.001, reorder_pct=5.0, reorder_hold_s=0.02)
    sim = sim_factory(speed_factor=2.0,
                      endpoint={"faults_in": faults, "faults_out": faults, "fault_seed": 3})
    c = Client(sim.api_port())
    try:
        c.connect()
        stamps: list[int] = []
        c.on_message = lambda m: stamps.append(m.time_boot_ms) if m.get_type() == "ATTITUDE" else None
        c.pump(1.5)
        c.on_message = None
        sim_s = (max(stamps) - min(stamps)) / 1000.0
        per_s = len(stamps) / sim_s
        # 100 Hz, 80 % survive, 10 % of those twice: about 88 per simulated second.
        assert 70 < per_s < 100, per_s
        assert len(set(stamps)) < len(stamps)  # duplicates arrived
        assert any(b < a for a, b in zip(stamps, stamps[1:], strict=False))  # out of order

        rtts = [r for r in (_ping_rtt_s(c, k) for k in range(8)) if r is not None]
        assert rtts and min(rtts) >= 0.04  # 20 ms each way at least

        # A client that retries (as MAVSDK does) still gets through; each copy is acked.
        for _ in range(8):
            try:
                ack = c.arm(timeout_s=0.4)
                break
            except TimeoutError:
                continue
        assert ack.result == mavlink2.MAV_RESULT_ACCEPTED
        assert sim.call(lambda: sim.endpoint.core.armed) is True
        stats = sim.call(lambda: sim.endpoint.links["api"].fault_stats())
        assert stats["in"]["submitted"] > 0
        out = stats["out"]
        assert out["dropped"] > 0 and out["duplicated"] > 0 and out["reordered"] > 0, stats
    finally:
        c.close()


def test_every_duplicated_command_copy_gets_exactly_one_final_ack(sim_factory):
    from pymavlink.dialects.v20 import common as mavlink2

    from .mavclient import Client

    dup = LinkFaults(duplicate_pct=100.0, duplicate_gap_s=0.01)
    sim = sim_factory(speed_factor=2.0, endpoint={"faults_in": dup})
    c = Client(sim.api_port())
    try:
        c.connect()
        c.mav.command_long_send(1, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                1, 0, 0, 0, 0, 0, 0)
        c.pump(0.6)
        acks = [a for a in c.acks if a.command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM]
        assert [a.result for a in acks] == [mavlink2.MAV_RESULT_ACCEPTED] * 2
        core = sim.call(lambda: sim.endpoint.core.counters)
        assert core.command_retries == 1  # executed once, acked twice
    finally:
        c.close()
