"""The BLE link layer between a central and the emulated limb, event by event.

Between the central (the host's bleak) and the peripheral (the emulated limb,
:mod:`daq.emulator.ble`) sits a :class:`Connection`, the link layer as BLE paces it
(:class:`LinkTiming`): data moves only at connection events, every ``interval_ms``; each
event carries at most ``packets_per_event`` link-layer packets each way (an ATT payload
longer than the data length takes several); a packet lost on the air (``loss_rate``) is
sent again at the next event, and everything behind it waits; a peripheral with
``peripheral_latency`` sleeps through that many events while it has nothing to send, so
the host's writes wait for it; and a link with no packet heard for
``supervision_timeout_ms`` drops. The ATT MTU is negotiated at connection as the smaller
of the central's and the peripheral's; a write without response longer than its payload is
refused, as a real stack refuses it.

The model is ours rather than Bumble's: Bumble's in-process link hands each packet over at
the event loop's next turn, with no connection events, on asyncio's own time; what matters
here is the pacing, on the trial's clock.
"""

from __future__ import annotations

import math
import random
from array import array
from collections import deque
from dataclasses import dataclass, fields
from typing import Any

from bleak.exc import BleakError

from daq.core.errors import ConfigError

ATT_HEADER = 3
L2CAP_HEADER = 4
LIMB_QUEUE_PACKETS = 32
"""Notifications the peripheral's stack holds for sending (a SoftDevice's
``hvn_tx_queue_size``); a frame that finds it full is dropped, as ``ble_nus_data_send``
refuses it."""
HOST_QUEUE_PACKETS = 32
"""Writes the central's controller holds; a write that finds it full waits for room."""


@dataclass(frozen=True)
class LinkTiming:
    """A connection's parameters, as the central and the peripheral agree them."""

    interval_ms: float = 15.0
    """Connection interval: 7.5 ms to 4 s, in steps of 1.25 ms."""
    peripheral_latency: int = 0
    """Events the peripheral may sleep through while it has nothing to send (0–499)."""
    supervision_timeout_ms: float = 4000.0
    """No packet heard for this long and the link drops (100 ms – 32 s)."""
    central_mtu: int = 247
    """The largest ATT MTU the central offers; the link's is the smaller of both sides'."""
    data_length: int = 251
    """Link-layer payload octets (27 without data length extension, up to 251)."""
    packets_per_event: int = 6
    """Link-layer packets each way in one connection event (the stacks' event length)."""
    loss_rate: float = 0.0
    """Share of link-layer packets lost on the air, each sent again at the next event."""
    seed: int = 0

    def __post_init__(self) -> None:
        steps = self.interval_ms / 1.25
        if not (7.5 <= self.interval_ms <= 4000.0 and abs(steps - round(steps)) < 1e-9):
            raise ConfigError(
                f"the connection interval must be 7.5 to 4000 ms in steps of 1.25 ms, "
                f"got {self.interval_ms:g}"
            )
        if not 0 <= self.peripheral_latency <= 499:
            raise ConfigError(
                f"the peripheral latency must be 0 to 499 events, got {self.peripheral_latency}"
            )
        if not 100.0 <= self.supervision_timeout_ms <= 32000.0:
            raise ConfigError(
                "the supervision timeout must be 100 to 32000 ms, "
                f"got {self.supervision_timeout_ms:g}"
            )
        least = 2 * (1 + self.peripheral_latency) * self.interval_ms
        if self.supervision_timeout_ms <= least:
            raise ConfigError(
                f"the supervision timeout ({self.supervision_timeout_ms:g} ms) must exceed "
                f"2 × (1 + peripheral latency) × interval = {least:g} ms"
            )
        if not 23 <= self.central_mtu <= 517:
            raise ConfigError(f"the ATT MTU must be 23 to 517, got {self.central_mtu}")
        if not 27 <= self.data_length <= 251:
            raise ConfigError(f"the data length must be 27 to 251 octets, got {self.data_length}")
        if not 1 <= self.packets_per_event <= 100:
            raise ConfigError(f"packets per event must be 1 to 100, got {self.packets_per_event}")
        if not 0.0 <= self.loss_rate < 1.0:
            raise ConfigError(f"the loss rate is a share from 0 to below 1, got {self.loss_rate:g}")

    @property
    def interval_s(self) -> float:
        return self.interval_ms / 1000.0

    @classmethod
    def parse(cls, text: str | None) -> LinkTiming:
        """``interval_ms=15,loss_rate=0.02`` (any of the fields; empty: the defaults)."""
        known = {f.name: f for f in fields(cls)}
        values: dict[str, Any] = {}
        for item in (text or "").split(","):
            if not item.strip():
                continue
            key, sep, value = (part.strip() for part in item.partition("="))
            if not sep or key not in known:
                raise ConfigError(
                    f"the emulated BLE link takes name=value settings among "
                    f"{', '.join(known)}; got {item.strip()!r}"
                )
            kind = int if known[key].type in ("int", int) else float
            try:
                values[key] = kind(value)
            except ValueError:
                raise ConfigError(
                    f"the emulated BLE link's {key} must be a number, got {value!r}"
                ) from None
        return cls(**values)

    def text(self) -> str:
        """The settings as :meth:`parse` reads them."""
        return ",".join(f"{f.name}={getattr(self, f.name):g}" for f in fields(self))


def att_packets(payload: int, data_length: int) -> int:
    """Link-layer packets one ATT write or notification of ``payload`` bytes takes."""
    return math.ceil((payload + ATT_HEADER + L2CAP_HEADER) / data_length)


class Connection:
    """The link layer between the central and the peripheral, event by event.

    Pure and timed by the caller: :meth:`write` and :meth:`notify` queue what each side
    sends, :meth:`run_event` runs the next connection event and returns what crossed.
    """

    def __init__(self, timing: LinkTiming, att_mtu: int, start_s: float) -> None:
        self.timing = timing
        self.att_mtu = att_mtu
        self.payload_size = att_mtu - ATT_HEADER
        self.next_event_s = start_s + timing.interval_s
        self._event = 0
        self._last_awake = 0
        self._last_heard_s = start_s
        self._rng = random.Random(timing.seed)
        self._to_limb: deque[tuple[float, bytes]] = deque()
        self._to_host: deque[tuple[float, bytes]] = deque()
        self.dropped = False
        self.events = 0
        self.lost_packets = 0
        self.refused_notifications = 0
        self.write_waits_s = array("d")
        """How long each write waited for the event that carried it to the peripheral."""

    @property
    def host_queue_full(self) -> bool:
        return len(self._to_limb) >= HOST_QUEUE_PACKETS

    def write(self, data: bytes, now: float) -> None:
        """The central writes without response: at most one ATT payload."""
        if len(data) > self.payload_size:
            raise BleakError(
                f"a write without response of {len(data)} bytes exceeds the "
                f"{self.payload_size}-byte ATT payload (MTU {self.att_mtu})"
            )
        self._to_limb.append((now, bytes(data)))

    def notify(self, data: bytes, now: float) -> bool:
        """The peripheral notifies at most one payload; False if its queue is full."""
        if len(data) > self.payload_size:
            raise ValueError(f"a notification of {len(data)} bytes exceeds the payload")
        if len(self._to_host) >= LIMB_QUEUE_PACKETS:
            self.refused_notifications += 1
            return False
        self._to_host.append((now, bytes(data)))
        return True

    def _lost(self) -> bool:
        if self.timing.loss_rate and self._rng.random() < self.timing.loss_rate:
            self.lost_packets += 1
            return True
        return False

    def _send(self, queue: deque[tuple[float, bytes]]) -> list[tuple[float, bytes]]:
        """One direction of an event: in order, until the budget or a lost packet."""
        sent: list[tuple[float, bytes]] = []
        budget = self.timing.packets_per_event
        while queue:
            cost = att_packets(len(queue[0][1]), self.timing.data_length)
            if cost > budget and sent:
                break
            budget -= cost
            if any(self._lost() for _ in range(cost)):
                break  # not acknowledged: sent again at the next event, in order
            sent.append(queue.popleft())
        return sent

    def run_event(self) -> tuple[float, list[bytes], list[bytes]]:
        """The next event: (its time, what reached the peripheral, what reached the central).

        Sets :attr:`dropped` once the supervision timeout has passed without a packet heard.
        """
        at = self.next_event_s
        self._event += 1
        self.events += 1
        self.next_event_s = at + self.timing.interval_s
        to_limb: list[tuple[float, bytes]] = []
        to_host: list[tuple[float, bytes]] = []
        awake = bool(self._to_host) or (
            self._event - self._last_awake > self.timing.peripheral_latency
        )
        if awake:
            self._last_awake = self._event
            if not self._lost():  # the central's first packet of the event was heard
                self._last_heard_s = at
                to_limb = self._send(self._to_limb)
                to_host = self._send(self._to_host)
        if at - self._last_heard_s > self.timing.supervision_timeout_ms / 1000.0:
            self.dropped = True
        self.write_waits_s.extend(at - queued for queued, _ in to_limb)
        return at, [data for _, data in to_limb], [data for _, data in to_host]
