"""The link emulator's sans-IO core: the statistics it produces match what was asked.

Every test drives :class:`ipi_mav.link.core.LinkCore` with a simulated clock (no
sockets, no sleeps) over a bounded, seeded run. Tolerances are stated next to
each assertion; a seeded run is deterministic, so the bounds are generous
enough (>= 4 sigma of the sampling error) to hold for any seed, not tuned to
this one.
"""

from __future__ import annotations

import itertools
import math
import struct
from typing import Any

import numpy as np
import pytest
from scipy import stats as sps

from ipi_mav.errors import ConfigError
from ipi_mav.link.core import (
    Direction,
    DirectionConfig,
    LinkConfig,
    LinkCore,
    LockstepLinkCore,
    make_core,
)
from ipi_mav.mavlink.codec import MavCodec

UP, DOWN = Direction.UP, Direction.DOWN
_SEQ = struct.Struct("<I")


def _pkt(i: int, size: int = 32) -> bytes:
    return _SEQ.pack(i) + bytes(max(0, size - 4))


def _seq(data: bytes) -> int:
    return int(_SEQ.unpack_from(data)[0])


def simulate(core: LinkCore, sends: list[tuple[float, Direction, bytes]]
             ) -> list[tuple[float, Direction, bytes]]:
    """Feed ``sends`` (time-ordered) and pop each datagram exactly at its due time."""
    out: list[tuple[float, Direction, bytes]] = []
    i = 0
    while True:
        due = core.next_due_s()
        t_send = sends[i][0] if i < len(sends) else math.inf
        if due is None and t_send == math.inf:
            return out
        if due is not None and due <= t_send:
            out.extend((due, d, data) for d, data in core.pop_due(due))
        else:
            core.push(sends[i][1], sends[i][2], t_send)
            i += 1


def one_way(cfg: DirectionConfig, n: int, *, spacing_s: float, size: int = 32,
            seed: int = 1) -> tuple[dict[int, float], list[tuple[float, Direction, bytes]],
                                    LinkCore]:
    """Send ``n`` numbered datagrams up; return send times by seq, the outputs, the core."""
    core = LinkCore(LinkConfig(up=cfg, seed=seed))
    sends = [(k * spacing_s, UP, _pkt(k, size)) for k in range(n)]
    out = simulate(core, sends)
    return {k: k * spacing_s for k in range(n)}, out, core


# ----------------------------------------------------------------------------- configuration


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"delay_s": -0.001}, "delay_s"),
        ({"delay_s": math.nan}, "delay_s"),
        ({"jitter_s": -1.0}, "jitter_s"),
        ({"loss": 1.5}, "loss"),
        ({"ge_p": 0.1, "ge_r": 0.0}, "ge_r"),
        ({"duplicate": -0.1}, "duplicate"),
        ({"reorder": 0.1}, "reorder_delay_s"),
        ({"bandwidth_bytes_s": 0.0}, "bandwidth_bytes_s"),
        ({"queue_bytes": 0}, "queue_bytes"),
        ({"jitter_distribution": "pareto"}, "jitter_distribution"),
    ],
)
def test_bad_direction_config_names_the_field(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        DirectionConfig(**kwargs)  # type: ignore[arg-type]


def test_lockstep_config_needs_a_step_and_refuses_wall_clock_impairments() -> None:
    with pytest.raises(ConfigError, match="step_s"):
        LinkConfig(mode="lockstep")
    with pytest.raises(ConfigError, match="duplicate"):
        LinkConfig(mode="lockstep", step_s=0.01, up=DirectionConfig(duplicate=0.1))
    with pytest.raises(ConfigError, match="bandwidth"):
        LinkConfig(mode="lockstep", step_s=0.01, down=DirectionConfig(bandwidth_bytes_s=1e4))
    with pytest.raises(ConfigError, match="seed"):
        LinkConfig(seed=-1)
    assert LinkConfig(mode="lockstep", step_s=0.01, up=DirectionConfig(delay_s=0.02),
                      down=DirectionConfig(delay_s=0.034)).lockstep_k == 5  # round(5.4)


# ----------------------------------------------------------------------------- delay and jitter


def test_constant_delay_is_exact_and_order_preserved() -> None:
    sent, out, core = one_way(DirectionConfig(delay_s=0.010), 2000, spacing_s=0.001)
    assert [_seq(d) for _, _, d in out] == list(range(2000))
    delays = np.array([t - sent[_seq(d)] for t, _, d in out])
    np.testing.assert_allclose(delays, 0.010, atol=1e-12)
    st = core.stats().up
    assert (st.packets_in, st.packets_out, st.dropped) == (2000, 2000, 0)
    assert st.delay.p50_s == pytest.approx(0.010, abs=1e-12)
    assert st.delay.p99_s == pytest.approx(0.010, abs=1e-12)


def _jitter_samples(dist: str, n: int = 4000, delay_s: float = 0.050,
                    jitter_s: float = 0.005) -> np.ndarray:
    cfg = DirectionConfig(delay_s=delay_s, jitter_s=jitter_s,
                          jitter_distribution=dist)  # type: ignore[arg-type]
    # 1 s apart: far more than any jitter, so the FIFO clamp never acts.
    sent, out, _ = one_way(cfg, n, spacing_s=1.0)
    jitter: np.ndarray = np.array([t - sent[_seq(d)] - delay_s for t, _, d in out])
    return jitter


def test_normal_jitter_is_a_normal_truncated_at_three_sigma() -> None:
    sigma = 0.005
    j = _jitter_samples("normal", jitter_s=sigma)
    n = j.size
    assert np.all(np.abs(j) <= 3 * sigma + 1e-12)
    # mean 0 (the configured delay is the mean delay): |mean| < 4 standard errors
    assert abs(j.mean()) < 4 * sigma / math.sqrt(n)
    # std of a normal truncated at ±3σ is 0.9866σ; sample std within 5 %
    assert j.std() == pytest.approx(0.98664 * sigma, rel=0.05)
    ks = sps.kstest(j / sigma, sps.truncnorm(-3, 3).cdf)
    assert ks.pvalue > 1e-3


def test_normal_jitter_is_cut_at_the_delay_so_nothing_arrives_before_it_is_sent() -> None:
    j = _jitter_samples("normal", delay_s=0.002, jitter_s=0.002)  # cut at ±1σ
    assert j.min() >= -0.002 - 1e-12 and j.max() <= 0.002 + 1e-12
    assert abs(j.mean()) < 4 * 0.002 / math.sqrt(j.size)  # still mean-preserving


def test_uniform_jitter_has_the_asked_standard_deviation() -> None:
    sigma = 0.005
    j = _jitter_samples("uniform", jitter_s=sigma)
    half = math.sqrt(3) * sigma
    assert j.min() >= -half - 1e-12 and j.max() <= half + 1e-12
    assert j.std() == pytest.approx(sigma, rel=0.05)
    assert sps.kstest(j, sps.uniform(-half, 2 * half).cdf).pvalue > 1e-3


def test_exponential_jitter_is_a_shifted_exponential() -> None:
    sigma = 0.005
    j = _jitter_samples("exponential", jitter_s=sigma)
    assert j.min() >= 0.0  # the delay is the floor
    assert j.mean() == pytest.approx(sigma, rel=4 / math.sqrt(j.size))
    assert sps.kstest(j, sps.expon(scale=sigma).cdf).pvalue > 1e-3


def test_fifo_jitter_never_reorders_and_delivery_is_max_of_previous_and_scheduled() -> None:
    cfg = DirectionConfig(delay_s=0.010, jitter_s=0.003)
    sent, out, _ = one_way(cfg, 3000, spacing_s=0.0005)  # jitter >> spacing
    seqs = [_seq(d) for _, _, d in out]
    assert seqs == sorted(seqs)
    times = np.array([t for t, _, _ in out])
    assert np.all(np.diff(times) >= 0.0)
    # the clamp only ever delays: every datagram is at least delay - 3σ late, and
    # some are held behind a later-drawn predecessor (delivered at the same time)
    delays = times - np.array([sent[s] for s in seqs])
    assert delays.min() >= 0.010 - 3 * 0.003 - 1e-12
    assert np.sum(np.diff(times) == 0.0) > 100
    # the same seed without the clamp: jitter now reorders
    cfg2 = DirectionConfig(delay_s=0.010, jitter_s=0.003, jitter_reorders=True)
    _, out2, _ = one_way(cfg2, 3000, spacing_s=0.0005)
    seqs2 = [_seq(d) for _, _, d in out2]
    assert seqs2 != sorted(seqs2)


# ----------------------------------------------------------------------------- loss


def test_bernoulli_loss_rate() -> None:
    n, p = 20000, 0.05
    _, out, core = one_way(DirectionConfig(loss=p), n, spacing_s=0.001)
    lost = n - len(out)
    assert abs(lost - n * p) < 4 * math.sqrt(n * p * (1 - p))
    assert core.stats().up.dropped_loss == lost


def _loss_runs(delivered: set[int], n: int) -> list[int]:
    runs, cur = [], 0
    for k in range(n):
        if k in delivered:
            if cur:
                runs.append(cur)
            cur = 0
        else:
            cur += 1
    if cur:
        runs.append(cur)
    return runs


def test_gilbert_elliott_loss_rate_and_burst_lengths() -> None:
    n, p, r = 30000, 0.05, 0.25
    cfg = DirectionConfig(ge_p=p, ge_r=r, ge_loss_good=0.0, ge_loss_bad=1.0)
    _, out, core = one_way(cfg, n, spacing_s=0.001)
    delivered = {_seq(d) for _, _, d in out}
    lost = n - len(delivered)
    assert cfg.mean_loss == pytest.approx(p / (p + r))
    # loss fraction p/(p+r) = 1/6 from ~1250 bursts of mean length 4: relative standard
    # error ~3.7 % (bursts make the count overdispersed), so 15 % is 4 sigma
    assert lost / n == pytest.approx(p / (p + r), rel=0.15)
    assert core.stats().up.dropped_burst == lost
    runs = np.array(_loss_runs(delivered, n))
    # bad-state sojourns are geometric with mean 1/r = 4 (std 3.5, ~1250 of them:
    # standard error 2.5 %, 10 % is 4 sigma) and P(length 1) = r (se 0.012)
    assert runs.mean() == pytest.approx(1 / r, rel=0.10)
    assert np.mean(runs == 1) == pytest.approx(r, abs=0.05)
    # bursts, not scattered losses: Bernoulli at the same rate has mean run 1/(1-q) = 1.2
    _, out_b, _ = one_way(DirectionConfig(loss=p / (p + r)), n, spacing_s=0.001)
    runs_b = np.array(_loss_runs({_seq(d) for _, _, d in out_b}, n))
    assert runs_b.mean() < 1.5


def test_gilbert_elliott_partial_loss_in_both_states() -> None:
    cfg = DirectionConfig(ge_p=0.05, ge_r=0.25, ge_loss_good=0.01, ge_loss_bad=0.5)
    n = 20000  # ~1800 losses; relative standard error below 4 %: 15 % is 4 sigma
    _, out, _ = one_way(cfg, n, spacing_s=0.001)
    expected = (0.25 * 0.01 + 0.05 * 0.5) / 0.30
    assert cfg.mean_loss == pytest.approx(expected)
    assert (n - len(out)) / n == pytest.approx(expected, rel=0.15)


# ------------------------------------------------------------------ duplication, reordering


def test_duplication_rate_and_copies_are_identical_and_in_order() -> None:
    n, p = 20000, 0.02
    _, out, core = one_way(DirectionConfig(delay_s=0.005, jitter_s=0.001, duplicate=p), n,
                           spacing_s=0.002)
    seqs = [_seq(d) for _, _, d in out]
    extra = len(out) - n
    assert abs(extra - n * p) < 4 * math.sqrt(n * p)
    assert core.stats().up.duplicated == extra
    assert seqs == sorted(seqs)  # FIFO: the copy follows its original
    counts = np.bincount(seqs)
    assert set(counts.tolist()) <= {1, 2}


def test_reordering_rate_and_displacement() -> None:
    n, p, spacing = 20000, 0.03, 0.001
    cfg = DirectionConfig(delay_s=0.010, reorder=p, reorder_delay_s=5.5 * spacing)
    _sent, out, core = one_way(cfg, n, spacing_s=spacing)
    assert len(out) == n
    seqs = np.array([_seq(d) for _, _, d in out])
    st = core.stats().up
    assert abs(st.reordered - n * p) < 4 * math.sqrt(n * p)
    # a reordered datagram is overtaken by the 5 sent after it: it appears 5 places late
    position = np.empty(n, dtype=int)
    position[seqs] = np.arange(n)
    displacement = position - np.arange(n)
    late = displacement[displacement > 0]
    assert late.size >= st.reordered * 0.9  # two reordered within 5 of each other overlap
    assert np.median(late) == 5
    # the others keep their relative order
    not_late = displacement <= 0  # indexed by sequence number
    in_order = seqs[not_late[seqs]]  # their output order
    assert np.all(np.diff(in_order) > 0)


# ----------------------------------------------------------------------------- bandwidth


def test_bandwidth_cap_serializes_and_queue_overflow_drops() -> None:
    bw, size, n = 100_000.0, 1000, 200  # 10 ms per datagram
    cfg = DirectionConfig(delay_s=0.002, bandwidth_bytes_s=bw, queue_bytes=20_000)
    # offered at 4 ms spacing (2.5x the capacity): the queue fills, then drops
    _sent, out, core = one_way(cfg, n, spacing_s=0.004, size=size)
    times = np.array([t for t, _, _ in out])
    gaps = np.diff(times)
    assert np.all(gaps >= size / bw - 1e-9)  # never faster than the link
    # while backlogged, back-to-back at exactly size/bw
    assert np.median(gaps) == pytest.approx(size / bw, rel=1e-6)
    st = core.stats().up
    assert st.dropped_queue > 0
    assert st.max_queue_bytes <= 20_000
    # throughput over the run = bandwidth (within one datagram)
    assert (len(out) - 1) * size / (times[-1] - times[0]) == pytest.approx(bw, rel=0.01)
    # below capacity: no drop, delay = serialization + propagation
    sent2, out2, core2 = one_way(cfg, 50, spacing_s=0.020, size=size)
    delays = np.array([t - sent2[_seq(d)] for t, _, d in out2])
    np.testing.assert_allclose(delays, size / bw + 0.002, atol=1e-9)
    assert core2.stats().up.dropped == 0


def test_overhead_bytes_count_towards_serialization() -> None:
    cfg = DirectionConfig(bandwidth_bytes_s=10_000.0, overhead_bytes=28)
    sent, out, _ = one_way(cfg, 10, spacing_s=1.0, size=72)
    delays = [t - sent[_seq(d)] for t, _, d in out]
    assert delays == pytest.approx([0.01] * 10)


# ----------------------------------------------------------------------------- determinism, stats


def _schedule(seed: int, down_traffic: bool) -> list[tuple[float, str, bytes]]:
    cfg = DirectionConfig(delay_s=0.01, jitter_s=0.002, loss=0.1, ge_p=0.02, ge_r=0.3,
                          duplicate=0.05, reorder=0.05, reorder_delay_s=0.004,
                          bandwidth_bytes_s=50_000.0)
    core = LinkCore(LinkConfig(up=cfg, down=cfg, seed=seed))
    sends: list[tuple[float, Direction, bytes]] = []
    for k in range(2000):
        sends.append((k * 0.001, UP, _pkt(k, 40)))
        if down_traffic:
            sends.append((k * 0.001 + 0.0003, DOWN, _pkt(k, 60)))
    return [(t, d.value, data) for t, d, data in simulate(core, sends) if d is UP]


def test_same_seed_same_schedule_and_directions_are_independent() -> None:
    a = _schedule(7, down_traffic=False)
    assert a == _schedule(7, down_traffic=False)
    assert a != _schedule(8, down_traffic=False)
    # the down direction has its own generator: its traffic does not change up's fate
    assert a == _schedule(7, down_traffic=True)


def test_loss_setting_does_not_change_the_jitter_of_survivors() -> None:
    base = DirectionConfig(delay_s=0.05, jitter_s=0.005)
    sent, out, _ = one_way(base, 500, spacing_s=1.0)
    lossy = DirectionConfig(delay_s=0.05, jitter_s=0.005, loss=0.3)
    _, out_l, _ = one_way(lossy, 500, spacing_s=1.0)
    delay = {_seq(d): t - sent[_seq(d)] for t, _, d in out}
    delay_l = {_seq(d): t - sent[_seq(d)] for t, _, d in out_l}
    assert len(delay_l) < 400
    assert all(delay_l[k] == delay[k] for k in delay_l)  # common random numbers


def test_stats_delay_and_late() -> None:
    core = LinkCore(LinkConfig(down=DirectionConfig(delay_s=0.1)))
    for k in range(100):
        core.push(DOWN, _pkt(k), k * 0.01)
    assert core.stats().down.in_flight == 100
    got = []
    for k in range(100):
        got += core.pop_due(k * 0.01 + 0.1 + 0.0002)  # popped 0.2 ms late
    assert len(got) == 100 and all(d is DOWN for d, _ in got)
    st = core.stats()
    assert st.down.delay.mean_s == pytest.approx(0.1)
    assert st.down.late.p50_s == pytest.approx(0.0002, abs=1e-9)
    assert st.down.late.p99_s == pytest.approx(0.0002, abs=1e-9)
    assert st.up.packets_in == 0 and st.up.delay.count == 0
    d = st.to_dict()
    assert d["down"]["delay"]["p99_s"] == pytest.approx(0.1)
    assert d["up"]["delay"]["p50_s"] is None  # no NaN in JSON
    assert len(st.summary_lines()) == 2


# ----------------------------------------------------------------------------- lockstep


class _LockstepPair:
    """A fake sim and autopilot speaking PX4's HIL messages through a lockstep link."""

    def __init__(self, config: LinkConfig, initial: str = "first",
                 sensor_dir: Direction = DOWN) -> None:
        # "first" by default here: the tests read controls[0] as the step it was computed at
        self.link = LockstepLinkCore(config, initial=initial)  # type: ignore[arg-type]
        self.sdir, self.adir = sensor_dir, sensor_dir.opposite
        self.sim = MavCodec(system_id=1, component_id=200)   # sim identity
        self.ap = MavCodec(system_id=1, component_id=1)       # autopilot identity
        self.sim_rx = MavCodec(system_id=1, component_id=200)
        self.ap_rx = MavCodec(system_id=1, component_id=1)
        self.ap_saw: list[int] = []

    def step(self, n: int, step_us: int, now_s: float = 0.0, answers: int = 1) -> list[object]:
        """Sim sends HIL_SENSOR for step n; the autopilot answers with controls[0] = n + 1."""
        t_us = n * step_us
        sensor = self.sim.mav.hil_sensor_encode(t_us, 0, 0, -9.81, 0, 0, 0, 0.2, 0, 0.4,
                                                1013.25, 0, 0, 15.0, 0x1FFF, 0)
        self.link.push(self.sdir, self.sim.encode(sensor), now_s)
        to_sim: list[object] = []
        for d, data in self.link.pop_due(now_s):
            if d is self.sdir:  # reached the autopilot
                for m in self.ap_rx.feed(data):
                    if m.get_type() == "HIL_SENSOR":
                        self.ap_saw.append(n)
                        controls = [float(n + 1)] + [0.0] * 15
                        reply = self.ap.mav.hil_actuator_controls_encode(m.time_usec, controls,
                                                                         129, 1)
                        for _ in range(answers):
                            self.link.push(self.adir, self.ap.encode(reply), now_s)
            else:
                to_sim.extend(self.sim_rx.feed(data))
        for d, data in self.link.pop_due(now_s):
            assert d is self.adir
            to_sim.extend(self.sim_rx.feed(data))
        return to_sim


@pytest.mark.parametrize("initial", ["hold", "first", "neutral"])
def test_lockstep_holds_actuators_k_steps_and_answers_every_sensor_once(initial: str) -> None:
    step_s, k = 0.01, 5
    cfg = LinkConfig(mode="lockstep", step_s=step_s, up=DirectionConfig(delay_s=0.02),
                     down=DirectionConfig(delay_s=0.03))
    pair = _LockstepPair(cfg, initial)
    for n in range(50):
        replies = pair.step(n, 10_000)
        assert len(replies) == 1  # exactly one actuator message per sensor message
        msg: Any = replies[0]
        assert msg.get_type() == "HIL_ACTUATOR_CONTROLS"
        # stamped with the sensor message it answers, so a lockstep sim accepts it
        assert msg.time_usec == n * 10_000
        if n >= k:
            assert msg.controls[0] == n - k + 1  # the command computed k steps ago
            assert (msg.mode, msg.flags) == (129, 1)
        elif initial == "first":
            assert msg.controls[0] == 1.0  # the autopilot's first command, held
        elif initial == "hold":
            assert all(math.isnan(c) for c in msg.controls)  # the sim keeps its own
        else:
            assert list(msg.controls) == [0.0] * 16
            assert (msg.mode, msg.flags) == (0, 1)  # neutral: disarmed, lockstep
    st = pair.link.stats()
    assert st.lockstep is not None
    assert (st.lockstep.k_steps, st.lockstep.replies, st.lockstep.initial_replies) == (k, 50, k)
    assert st.up.delay.p50_s == pytest.approx(k * step_s)
    assert pair.ap_saw == list(range(50))


def test_lockstep_learns_the_directions_from_the_traffic() -> None:
    """The sim may sit on either side: the sensor direction is the one carrying HIL_SENSOR."""
    cfg = LinkConfig(mode="lockstep", step_s=0.01, up=DirectionConfig(delay_s=0.03))
    pair = _LockstepPair(cfg, sensor_dir=UP)  # sim on the listen side
    applied = [pair.step(n, 10_000)[0].controls[0] for n in range(20)]  # type: ignore[attr-defined]
    assert applied[3:] == [float(n + 1) for n in range(17)]  # k = 3
    st = pair.link.stats()
    assert st.down.delay.p50_s == pytest.approx(0.03)  # the hold sits on the actuator path
    assert st.down.in_flight == 3 and st.up.in_flight == 0


def test_lockstep_resends_and_repeated_answers_change_nothing() -> None:
    """The sim's re-sends (same time_usec) and the autopilot's repeats draw no random number."""
    cfg = LinkConfig(mode="lockstep", step_s=0.01, seed=11,
                     up=DirectionConfig(delay_s=0.02, jitter_s=0.01, loss=0.2),
                     down=DirectionConfig(delay_s=0.01, loss=0.2))

    def run(resend_every: int) -> list[float]:
        pair = _LockstepPair(cfg)
        applied = []
        for n in range(200):
            replies = pair.step(n, 10_000, answers=2 if n % 7 == 0 else 1)
            if resend_every and n % resend_every == 0:
                again = pair.step(n, 10_000)  # the same sample again
                assert len(again) == 1
                assert again[0].controls[0] == replies[0].controls[0]  # type: ignore[attr-defined]
            applied.append(replies[0].controls[0])  # type: ignore[attr-defined]
        st = pair.link.stats()
        assert st.lockstep is not None and st.lockstep.sensor_steps == 200
        assert st.lockstep.stray_actuators > 0
        return applied

    assert run(0) == run(3)


def test_lockstep_loss_keeps_the_exchange_alive() -> None:
    cfg = LinkConfig(mode="lockstep", step_s=0.01, seed=3,
                     up=DirectionConfig(delay_s=0.02, loss=0.2),
                     down=DirectionConfig(loss=0.2))
    pair = _LockstepPair(cfg)
    applied = []
    for n in range(400):
        replies = pair.step(n, 10_000)
        assert len(replies) == 1
        applied.append(replies[0].controls[0] - 1)  # type: ignore[attr-defined]
    st = pair.link.stats()
    assert st.lockstep is not None
    lost_sensors = st.down.dropped
    assert len(pair.ap_saw) == 400 - lost_sensors
    assert abs(lost_sensors - 80) < 4 * math.sqrt(400 * 0.2 * 0.8)
    assert st.up.dropped > 0 and st.lockstep.repeated_replies > 0
    # a command is never applied before its k = 2 steps, and held ones only repeat
    for n, c in enumerate(applied):
        assert c <= max(n - 2, 0)  # the first command (0) is held for the first 2 steps
    assert all(b >= a for a, b in itertools.pairwise(applied))


def test_lockstep_is_deterministic_for_a_seed() -> None:
    def run(seed: int) -> list[bytes]:
        cfg = LinkConfig(mode="lockstep", step_s=0.01, seed=seed,
                         up=DirectionConfig(delay_s=0.03, jitter_s=0.01, loss=0.1),
                         down=DirectionConfig(loss=0.05))
        link = LockstepLinkCore(cfg)
        sim, ap = MavCodec(system_id=1, component_id=200), MavCodec(system_id=1, component_id=1)
        outs: list[bytes] = []
        for n in range(300):
            s = sim.mav.hil_sensor_encode(n * 10_000, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1013.0, 0, 0,
                                          15.0, 0, 0)
            link.push(DOWN, sim.encode(s), 0.0)
            for d, _ in link.pop_due(0.0):
                if d is DOWN:
                    a = ap.mav.hil_actuator_controls_encode(n * 10_000, [n * 1.0] + [0.0] * 15,
                                                            129, 1)
                    link.push(UP, ap.encode(a), 0.0)
                    break
            outs += [data for d, data in link.pop_due(0.0) if d is UP]
        return outs

    assert run(5) == run(5)
    assert run(5) != run(6)


def test_same_delay_gives_the_same_step_dead_time_in_realtime_and_lockstep() -> None:
    """One experiment, both clocks: with D = k·step the sim applies the command of step n-k."""
    step_s, delay_up, delay_down = 0.01, 0.01, 0.02  # k = 3
    k = 3
    # real time, simulated clock: the sim applies at step m the last command that arrived by t_m
    rt = LinkCore(LinkConfig(up=DirectionConfig(delay_s=delay_up),
                             down=DirectionConfig(delay_s=delay_down)))
    current = None
    applied_rt = []
    pending_at_ap: list[int] = []
    eps = 1e-9  # the sim samples just after its step instant
    for m in range(40):
        t = m * step_s
        rt.push(DOWN, _pkt(m), t)
        # advance the clock to just after t, delivering both ways (the autopilot answers at once)
        while (due := rt.next_due_s()) is not None and due <= t + eps:
            for d, data in rt.pop_due(due):
                if d is DOWN:
                    pending_at_ap.append(_seq(data))
                    rt.push(UP, data, due)
                else:
                    current = _seq(data)
        applied_rt.append(current)
    ls = _LockstepPair(LinkConfig(mode="lockstep", step_s=step_s,
                                  up=DirectionConfig(delay_s=delay_up),
                                  down=DirectionConfig(delay_s=delay_down)))
    applied_ls = []
    for m in range(40):
        c = ls.step(m, round(step_s * 1e6))[0].controls[0]  # type: ignore[attr-defined]
        applied_ls.append(int(c) - 1 if m >= k else None)
    assert applied_rt == applied_ls
    assert applied_rt[k:] == list(range(40 - k))


def test_make_core_picks_by_mode() -> None:
    assert isinstance(make_core(LinkConfig()), LinkCore)
    assert isinstance(make_core(LinkConfig(mode="lockstep", step_s=0.01)), LockstepLinkCore)
    with pytest.raises(ConfigError, match="realtime"):
        LinkCore(LinkConfig(mode="lockstep", step_s=0.01))


def test_lockstep_core_survives_garbage_and_hostile_hil_messages() -> None:
    """Random bytes, truncations, valid-CRC odd messages: relayed or dropped, never raised."""
    rng = np.random.default_rng(42)
    link = LockstepLinkCore(LinkConfig(mode="lockstep", step_s=0.01, up=DirectionConfig(loss=0.1)))
    sim, ap = MavCodec(system_id=1, component_id=200), MavCodec(system_id=1, component_id=1)
    valid = [
        sim.encode(sim.mav.hil_sensor_encode(0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1013.0, 0, 0, 15.0,
                                             0, 0)),
        sim.encode(sim.mav.hil_sensor_encode(2**63, math.nan, 0, 0, 0, 0, 0, 0, 0, 0, math.inf,
                                             0, 0, 15.0, 0, 3)),
        ap.encode(ap.mav.hil_actuator_controls_encode(0, [math.nan] * 16, 255, 2**63)),
        ap.encode(ap.mav.heartbeat_encode(12, 12, 0, 0, 0)),
    ]
    n_in = 0
    for i in range(5000):
        kind = i % 4
        if kind == 0:
            data = rng.bytes(int(rng.integers(0, 300)))
        elif kind == 1:
            base = bytearray(valid[int(rng.integers(0, len(valid)))])
            base[int(rng.integers(0, len(base)))] ^= 1 << int(rng.integers(0, 8))
            data = bytes(base)
        elif kind == 2:
            v = valid[int(rng.integers(0, len(valid)))]
            data = v[: int(rng.integers(0, len(v)))]
        else:
            data = valid[int(rng.integers(0, len(valid)))]
            if i % 8 == 3:  # a plausible step: new sensor time
                data = sim.encode(sim.mav.hil_sensor_encode(i * 10_000, 0, 0, 0, 0, 0, 0, 0, 0, 0,
                                                            1013.0, 0, 0, 15.0, 0, 0))
        link.push(UP if i % 2 else DOWN, data, 0.0)
        n_in += 1
        link.pop_due(0.0)
    st = link.stats()
    assert st.up.packets_in + st.down.packets_in == n_in
    assert st.lockstep is not None and st.lockstep.passthrough > 1000


def test_cli_options_map_to_both_directions_with_per_direction_overrides() -> None:
    from ipi_mav.cli import build_parser
    from ipi_mav.commands.link import build_link_config

    base = ["link", "--listen", "udpin:127.0.0.1:0", "--forward", "udpout:127.0.0.1:9"]
    args = build_parser().parse_args([
        *base, "--delay-ms", "10", "--jitter-ms", "2", "--loss", "0.05", "--up-delay-ms", "30",
        "--down-jitter-dist", "exponential", "--bandwidth-bps", "80000", "--seed", "4",
        "--down-reorder", "0.1", "--down-reorder-delay-ms", "5",
    ])
    cfg = build_link_config(args)
    assert cfg.seed == 4 and cfg.mode == "realtime"
    assert cfg.up.delay_s == pytest.approx(0.030) and cfg.down.delay_s == pytest.approx(0.010)
    assert cfg.up.jitter_s == cfg.down.jitter_s == pytest.approx(0.002)
    assert (cfg.up.jitter_distribution, cfg.down.jitter_distribution) == ("normal", "exponential")
    assert cfg.up.loss == cfg.down.loss == 0.05
    assert cfg.up.bandwidth_bytes_s == cfg.down.bandwidth_bytes_s == pytest.approx(10_000.0)
    assert (cfg.up.reorder, cfg.down.reorder) == (0.0, 0.1)
    assert cfg.down.reorder_delay_s == pytest.approx(0.005)
    both = build_parser().parse_args([*base, "--bandwidth-bps", "8000",
                                      "--up-bandwidth-bytes-s", "500"])
    with pytest.raises(ConfigError, match="bandwidth"):
        build_link_config(both)
    lock = build_parser().parse_args([*base, "--mode", "lockstep", "--step-s", "0.01",
                                      "--delay-ms", "20"])
    assert build_link_config(lock).lockstep_k == 4
