"""The Nordic UART Service: the GATT service the limb's BLE link uses (FACTS.md, "Link").

NUS has no framing of its own; the link protocol's COBS frames travel in it as a byte
stream. The characteristics are found by their properties, not their names.
"""

from __future__ import annotations

SERVICE = "6e400001-b5a3-f393-e0a9-e50e24dcca9e"
WRITE = "6e400002-b5a3-f393-e0a9-e50e24dcca9e"
"""The central writes here (Nordic's "RX", named from the peripheral's side)."""
NOTIFY = "6e400003-b5a3-f393-e0a9-e50e24dcca9e"
"""The peripheral notifies here ("TX")."""
DEFAULT_PAYLOAD = 20
"""ATT_MTU 23 − 3: the bytes one write or notification carries unless a larger MTU is agreed."""
