"""The emulated BLE link's pacing and limits, on the virtual clock: connection events, the
negotiated ATT MTU, packets per event, radio loss, peripheral latency and the supervision
timeout; then what the host records of it."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from bleak import BleakClient
from bleak.exc import BleakError

import daq
from daq.analysis.report import report_row
from daq.core.clock import VirtualClock
from daq.core.errors import ConfigError, LinkLostError
from daq.drivers.ble import BleDriver
from daq.drivers.link import LinkDriver
from daq.drivers.linkstats import LATENCY_BINS, TickTiming
from daq.emulator.ble import NUS_NOTIFY, NUS_WRITE, EmulatedAir, EmulatedPeripheral
from daq.emulator.firmware import LimbFirmware
from daq.emulator.linklayer import Connection, LinkTiming, att_packets
from daq.emulator.memory import MemoryTransport
from daq.link.framing import FrameDecoder, encode_frame
from daq.link.messages import Hello, HelloReply
from daq.trial.spec import TrialSpec, run_trial
from tests.support import CliResult


def test_a_notification_waits_for_the_next_connection_event() -> None:
    link = Connection(LinkTiming(interval_ms=15.0), att_mtu=23, start_s=1.0)
    assert link.notify(b"telemetry", 1.001)
    assert link.next_event_s == pytest.approx(1.015)
    at, to_limb, to_host = link.run_event()
    assert at == pytest.approx(1.015) and to_limb == [] and to_host == [b"telemetry"]
    assert link.next_event_s == pytest.approx(1.030)


def test_a_write_longer_than_the_att_payload_is_refused() -> None:
    link = Connection(LinkTiming(), att_mtu=23, start_s=0.0)
    link.write(bytes(20), 0.0)
    with pytest.raises(BleakError, match="21 bytes exceeds the 20-byte ATT payload"):
        link.write(bytes(21), 0.0)
    assert link.run_event()[1] == [bytes(20)]


def test_packets_per_event_and_data_length() -> None:
    link = Connection(LinkTiming(packets_per_event=4), att_mtu=23, start_s=0.0)
    for k in range(10):
        link.notify(bytes([k]) * 20, 0.0)
    carried = [len(link.run_event()[2]) for _ in range(4)]
    assert carried == [4, 4, 2, 0]
    # A 244-byte payload takes 10 packets of 27 octets (no data length extension), one of 251.
    assert att_packets(244, 27) == 10 and att_packets(244, 251) == 1
    assert att_packets(20, 27) == 1


def test_a_lost_packet_is_sent_again_at_the_next_event_in_order() -> None:
    link = Connection(LinkTiming(loss_rate=0.3, seed=5), att_mtu=23, start_s=0.0)
    sent = [bytes([k]) * 4 for k in range(40)]
    for data in sent:
        link.write(data, 0.0)
    received: list[bytes] = []
    events = 0
    while len(received) < len(sent):
        received += link.run_event()[1]
        events += 1
    assert received == sent and link.lost_packets > 0
    assert events > len(sent) / link.timing.packets_per_event  # the losses cost events
    assert not link.dropped


def test_peripheral_latency_delays_the_hosts_writes() -> None:
    link = Connection(LinkTiming(interval_ms=10.0, peripheral_latency=3), att_mtu=23, start_s=0.0)
    link.run_event()  # event 1: the peripheral sleeps (it last listened at event 0)
    link.run_event()
    link.run_event()
    link.write(b"pwm", 0.031)
    at, to_limb, _ = link.run_event()  # event 4: it wakes, as it must every 4th event
    assert at == pytest.approx(0.040) and to_limb == [b"pwm"]
    link.write(b"pwm", 0.041)
    assert [link.run_event()[1] for _ in range(3)] == [[], [], []]
    assert link.run_event()[1] == [b"pwm"]
    # Something of its own to send wakes it at once, and it hears the host then too.
    link.write(b"pwm", 0.081)
    link.notify(b"telemetry", 0.081)
    assert link.run_event()[1:] == ([b"pwm"], [b"telemetry"])


def test_the_supervision_timeout_drops_a_silent_link() -> None:
    timing = LinkTiming(interval_ms=10.0, supervision_timeout_ms=100.0, loss_rate=0.99, seed=1)
    link = Connection(timing, att_mtu=23, start_s=0.0)
    while not link.dropped:
        at, _, _ = link.run_event()
    assert at > 0.1 and at <= 0.2  # a near-certain loss: the first events are all lost


@pytest.mark.parametrize(
    ("settings", "message"),
    [
        ({"interval_ms": 5.0}, "7.5 to 4000 ms in steps of 1.25 ms, got 5"),
        ({"interval_ms": 8.0}, "in steps of 1.25 ms, got 8"),
        ({"peripheral_latency": 500}, "0 to 499 events"),
        ({"interval_ms": 50.0, "supervision_timeout_ms": 100.0}, "must exceed 2 × "),
        ({"central_mtu": 22}, "ATT MTU must be 23 to 517"),
        ({"data_length": 26}, "27 to 251 octets"),
        ({"packets_per_event": 0}, "packets per event"),
        ({"loss_rate": 1.0}, "below 1"),
    ],
)
def test_link_settings_are_checked(settings: dict[str, float], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        LinkTiming(**settings)  # type: ignore[arg-type]


def test_link_settings_as_text() -> None:
    timing = LinkTiming(interval_ms=30.0, loss_rate=0.02, packets_per_event=3)
    assert LinkTiming.parse(timing.text()) == timing
    assert LinkTiming.parse("") == LinkTiming()
    with pytest.raises(ConfigError, match="name=value settings among interval_ms"):
        LinkTiming.parse("interval=15")
    with pytest.raises(ConfigError, match="interval_ms must be a number, got 'fast'"):
        LinkTiming.parse("interval_ms=fast")


def air_on(clock: VirtualClock, timing: LinkTiming) -> EmulatedAir:
    return EmulatedAir(EmulatedPeripheral(LimbFirmware(seed=2)), timing=timing, clock=clock)


def test_through_bleak_notifications_wait_for_events_on_the_virtual_clock() -> None:
    """HELLO reaches the firmware at the first event after it is written; the reply comes
    back at the event after that, however often the host looks in between."""
    clock = VirtualClock(yield_every=1)
    air = air_on(clock, LinkTiming(interval_ms=15.0, central_mtu=185))
    limb = next(iter(air.peripherals.values()))
    client_backend, _ = air.backends()
    replies: list[float] = []
    decoder = FrameDecoder("device")

    def on_notify(_sender: object, data: bytearray) -> None:
        if any(isinstance(f.message, HelloReply) for f in decoder.feed(bytes(data))):
            replies.append(clock.now())

    async def main() -> None:
        client = BleakClient(limb.address, backend=client_backend)
        await client.connect()
        assert client.mtu_size == 185  # the smaller of the central's 185 and the limb's 247
        write = client.services.get_characteristic(NUS_WRITE)
        assert write is not None and write.max_write_without_response_size == 182
        await client.start_notify(NUS_NOTIFY, on_notify)
        clock.advance(0.001)
        await client.write_gatt_char(NUS_WRITE, encode_frame(Hello(1), 0), response=False)
        with pytest.raises(BleakError, match="183 bytes exceeds the 182-byte ATT payload"):
            await client.write_gatt_char(NUS_WRITE, bytes(183), response=False)
        while clock.now() < 0.0145:
            await clock.sleep_until(clock.now() + 0.0005)
        assert limb.firmware.stats.rx_frames == 0  # still in the host's queue
        while clock.now() < 0.0295:
            await clock.sleep_until(clock.now() + 0.0005)
        assert limb.firmware.stats.rx_frames == 1 and replies == []  # heard at 15 ms
        while clock.now() < 0.031:
            await clock.sleep_until(clock.now() + 0.0005)
        assert replies == [pytest.approx(0.030)]
        await client.disconnect()

    asyncio.run(main())


def test_a_dropped_link_is_a_disconnect_and_the_coils_go_off() -> None:
    clock = VirtualClock(yield_every=1)
    timing = LinkTiming(interval_ms=10.0, supervision_timeout_ms=100.0)
    air = air_on(clock, timing)
    limb = next(iter(air.peripherals.values()))
    client, scanner = air.backends()
    driver = BleDriver(name=limb.name, client_backend=client, scanner_backend=scanner, clock=clock)

    async def main() -> None:
        await driver.connect()
        await driver.send(np.array([0.3, 0.0]))
        for _ in range(10):
            await clock.sleep_until(clock.now() + 0.01)
            await driver.read()
        assert limb.firmware.applied.any()
        assert limb.connection is not None
        # The limb walks out of range: nearly every packet is lost from now on.
        limb.connection.timing = LinkTiming(
            interval_ms=10.0, supervision_timeout_ms=100.0, loss_rate=0.999
        )
        lost = None
        for _ in range(100):
            await clock.sleep_until(clock.now() + 0.01)
            try:
                await driver.read()
            except LinkLostError as exc:
                lost = exc
                break
        assert lost is not None and "disconnected (BLE link lost)" in str(lost)
        assert limb.connection.dropped and not limb.connected
        assert not limb.firmware.applied.any()
        await driver.close()

    asyncio.run(main())


def ble_trial(tmp_path: Path, timing: LinkTiming, rate_hz: float) -> dict[str, object]:
    clock = VirtualClock(yield_every=1)
    air = air_on(clock, timing)
    client, scanner = air.backends()
    driver = BleDriver(
        name="daq-limb-emu", client_backend=client, scanner_backend=scanner, clock=clock
    )
    spec = TrialSpec(duration_s=3.0, rate_hz=rate_hz, driver="ble")
    path = tmp_path / "ble.mcap"
    assert run_trial(spec, path, driver=driver, clock=clock).ok
    return report_row(daq.load(path))


def test_the_host_records_latency_samples_per_tick_and_stale_ticks(tmp_path: Path) -> None:
    fast = ble_trial(tmp_path / "fast", LinkTiming(interval_ms=7.5), 50.0)
    slow = ble_trial(tmp_path / "slow", LinkTiming(interval_ms=50.0), 50.0)
    # Telemetry at 100 Hz: two new samples a tick, but for the first tick, right after the
    # handshake took the first sample.
    assert fast["stale_ticks"] <= 1  # type: ignore[operator]
    assert fast["samples_per_tick"] == pytest.approx(2.0, abs=0.02)
    # At 50 ms a 50 Hz loop gets samples at every other or third tick, five at a time.
    assert float(slow["stale_ticks"]) > 0.5 * 150  # type: ignore[arg-type]
    assert float(slow["latency_p99_ms"]) >= 40.0 > float(fast["latency_p99_ms"])  # type: ignore[arg-type]
    frame = daq.load(tmp_path / "slow" / "ble.mcap")
    device = [e["message"] for e in frame.attrs["events"] if e["kind"] == "device"]
    assert device and device[0].endswith(
        "BLE link: ATT MTU 247 (244-byte payloads), connection interval 50 ms"
    )
    assert frame.attrs["trial"]["driver"]["transport"]["connection_interval_ms"] == 50.0


def test_tick_timing_counts_and_ages() -> None:
    timing = TickTiming()
    timing.arrived(host_s=10.004, sensed_s=10.000)
    timing.arrived(host_s=10.012, sensed_s=10.010)  # the quickest: 2 ms host minus limb
    timing.read(2)
    timing.sent(host_s=10.020, sensed_s=10.010)
    timing.read(0)
    timing.sent(host_s=10.030, sensed_s=10.010)
    assert timing.latency_ms(50) == pytest.approx(8.0)
    assert timing.latency_ms(99) == pytest.approx(18.0)
    assert (timing.ticks, timing.stale_ticks, timing.most_per_tick) == (2, 1, 2)
    assert "samples_per_tick=1.00 most_samples_per_tick=2 stale_ticks=1" in timing.line()
    assert "latency_p50_ms=8.00 latency_p99_ms=18.00 latency_max_ms=18.00" in timing.line()
    timing.restart()  # everything counts from here: no command before a sample arrives
    timing.sent(host_s=10.040, sensed_s=10.030)
    assert timing.commands == 0 and math.isnan(timing.latency_ms(50))


def test_tick_timing_follows_a_drifting_limb_clock() -> None:
    timing = TickTiming()
    timing.arrived(host_s=0.5, sensed_s=0.0)
    timing.arrived(host_s=20.5, sensed_s=19.998)  # the limb's clock is 2 ms slower by now
    timing.sent(host_s=20.6, sensed_s=20.0)
    assert timing.latency_ms(50) == pytest.approx(98.0)  # not 100: the old offset is gone


def test_tick_timing_memory_does_not_grow_with_the_trial() -> None:
    timing = TickTiming()
    timing.arrived(host_s=0.0, sensed_s=0.0)
    for k in range(100_000):
        timing.sent(host_s=k * 1e-3 + 2.5, sensed_s=k * 1e-3)  # 2.5 s: beyond the bins
    assert len(timing._bins) == LATENCY_BINS + 1
    assert timing.latency_ms(99) == timing.longest_ms == pytest.approx(2500.0)


def test_over_a_link_with_no_delay_a_fast_loop_finds_half_its_ticks_stale(tmp_path: Path) -> None:
    clock = VirtualClock()
    driver = LinkDriver(MemoryTransport(LimbFirmware(seed=2), clock), clock=clock)
    path = tmp_path / "memory.mcap"
    assert run_trial(TrialSpec(duration_s=2.0, rate_hz=200.0), path, driver=driver, clock=clock).ok
    row = report_row(daq.load(path))
    assert row["stale_ticks"] == pytest.approx(200, abs=2)  # telemetry at 100 Hz
    # Each sample serves two ticks: none is older than one telemetry period at a command.
    assert float(row["latency_p99_ms"]) <= 10.0


def test_daq_report_shows_the_link_figures(tmp_path: Path, cli: Callable[..., CliResult]) -> None:
    ble_trial(tmp_path, LinkTiming(interval_ms=30.0), 100.0)
    sim = tmp_path / "sim.mcap"
    assert run_trial(TrialSpec(duration_s=1.0), sim, clock=VirtualClock()).ok
    result = cli("report", tmp_path / "ble.mcap", sim)
    assert result.code == 0, result.err
    header, _, ble_line, sim_line = result.out.splitlines()[:4]
    assert "lat p50 ms  lat p99 ms  stale" in header
    assert "sim.mcap" in sim_line and sim_line.split()[-4:-1] == ["-", "-", "-"]
    assert "ble.mcap" in ble_line and ble_line.split()[-4] != "-"
    alone = cli("report", sim)
    assert "lat p50" not in alone.out  # a table with no link leaves the columns out
