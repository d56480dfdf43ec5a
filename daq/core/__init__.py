"""The ground floor: the timing loop and the interfaces it runs.

The fixed-rate :class:`TimingLoop` ties a :class:`Driver` (a limb), a controller, a
:class:`Reference` and a :class:`Clock` together and publishes every :class:`TickSample` to
its subscribers; :class:`SafetyMonitor` stands between the controller and the coils. Every
error the harness raises is a :class:`DaqError` (:mod:`daq.core.errors`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from daq.core.exports import lazy_exports

if TYPE_CHECKING:
    from daq.core.clock import Clock as Clock
    from daq.core.clock import VirtualClock as VirtualClock
    from daq.core.clock import WallClock as WallClock
    from daq.core.driver import Driver as Driver
    from daq.core.errors import ConfigError as ConfigError
    from daq.core.errors import DaqError as DaqError
    from daq.core.errors import DriverError as DriverError
    from daq.core.errors import InputFileError as InputFileError
    from daq.core.errors import OutputError as OutputError
    from daq.core.errors import RecordingError as RecordingError
    from daq.core.errors import SafetyError as SafetyError
    from daq.core.loop import LoopSettings as LoopSettings
    from daq.core.loop import TimingLoop as TimingLoop
    from daq.core.references import Reference as Reference
    from daq.core.references import make_reference as make_reference
    from daq.core.safety import SafetyLimits as SafetyLimits
    from daq.core.safety import SafetyMonitor as SafetyMonitor
    from daq.core.safety import ThermalBudget as ThermalBudget
    from daq.core.samples import LimitFlag as LimitFlag
    from daq.core.samples import Measurement as Measurement
    from daq.core.samples import Outcome as Outcome
    from daq.core.samples import Subscriber as Subscriber
    from daq.core.samples import TickSample as TickSample
    from daq.core.views import View as View
    from daq.core.views import with_views as with_views

_EXPORTS = {
    "DaqError": "errors",
    "ConfigError": "errors",
    "InputFileError": "errors",
    "RecordingError": "errors",
    "DriverError": "errors",
    "SafetyError": "errors",
    "OutputError": "errors",
    "Measurement": "samples",
    "TickSample": "samples",
    "Outcome": "samples",
    "Subscriber": "samples",
    "LimitFlag": "samples",
    "Clock": "clock",
    "VirtualClock": "clock",
    "WallClock": "clock",
    "Driver": "driver",
    "Reference": "references",
    "make_reference": "references",
    "SafetyLimits": "safety",
    "SafetyMonitor": "safety",
    "ThermalBudget": "safety",
    "LoopSettings": "loop",
    "TimingLoop": "loop",
    "View": "views",
    "with_views": "views",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    # Imported on first use, so that importing one module of the package stays cheap.
    return lazy_exports(__name__, _EXPORTS, name)
