"""The compiled trial's source: the timing loop's tick, the simulated limb behind its link
and the host's safety checks and limits, in the same arithmetic and the same order, as
plain functions that numba compiles together (:func:`compiled`).

Each function here mirrors one piece of the Python path, which stays the definition of
what a trial does: :func:`advance` and :func:`through_link` are
:meth:`daq.sim.limb.SimulatedLimb.advance` and ``_through_link`` (the physics and the
sensor reading are :mod:`daq.sim.equations`' own functions, not copies); :func:`check`
and :func:`limit` are :class:`daq.core.safety.SafetyMonitor`'s; :func:`thermal_limit` is
:class:`daq.core.safety.ThermalBudget`; :func:`compute` and :func:`update` the built-in
controllers (:mod:`controllers.linear`, :mod:`controllers.open_loop`); :func:`reference_at`
the built-in references and command files (:mod:`daq.core.references`). The tests run every
controller, reference and fault both ways and compare the recordings.

State lives in small arrays (numba passes them by reference) indexed by the constants
below; random numbers come from the limb's own numpy Generators, which numba draws from
exactly as numpy does.
"""

from __future__ import annotations

import math
import types
from typing import Any

import numpy as np

from daq.sim import equations
from daq.sim.equations import pair_duties, physics_step, sensor_reading, step_factors

# limb scalars (float array ``ls``)
L_NOW, L_NEXT_SAMPLE, L_LAST_COMMAND, L_LAST_ARRIVAL, L_DEAD_AT, L_NEXT_SPIKE = range(6)
L_LATEST_T, L_LATEST_YAW, L_LATEST_PITCH = 6, 7, 8
# limb counters (int array ``li``)
I_SEQUENCE, I_LATEST_SEQUENCE, I_PEND_HEAD, I_PEND_TAIL, I_FLY_HEAD, I_FLY_TAIL = range(6)
I_SPIKE_HEAD, I_SPIKE_TAIL = 6, 7
I_NOISE, I_JITTER = 8, 9  # the next of the noise's and the jitter's numbers drawn ahead
COUNTERS = 10
# the safety monitor's check state and what stopped the trial (float array ``detail``)
D_LAST_SEQUENCE, D_LAST_NEW_T, D_HAVE_VALUES, D_VALUE_YAW, D_VALUE_PITCH = range(5)
D_HAVE_SAME, D_SAME_SINCE, D_WORST, D_PROPOSED_1, D_PROPOSED_2 = range(5, 10)
D_FAIL_YAW, D_FAIL_PITCH, D_FAIL_SEQUENCE = range(10, 13)
DETAIL = 13
# the thermal budget (float array ``th``: running sums, worst, the command held)
T_SUM, T_WORST, T_HELD, T_SINCE, T_DUTY = 0, 4, 5, 6, 7
# per-tick outputs: floats (``out``) and integers (``out_i``)
O_REF_YAW, O_REF_PITCH, O_YAW, O_PITCH, O_SENSOR_T, O_U1C, O_U2C, O_U1, O_U2 = range(9)
OI_SEQUENCE, OI_SATURATED, OI_FLAGS = range(3)
# why a trial stopped early (``daq.core.safety``'s checks; 0: it did not)
WHY_SENSOR, WHY_ANGLE, WHY_STALLED, WHY_SILENT, WHY_COMMAND = 1, 2, 3, 4, 5


def draw(drawn: Any, li: Any, which: int) -> float:
    """The next of a stream's numbers drawn ahead (:func:`daq.sim.batch.run_kernel` draws
    them in bulk from the limb's Generator, the same numbers in the same order: a draw
    from a Generator in compiled code costs more than the rest of a tick)."""
    n = li[which]
    if n >= drawn.shape[0]:
        raise IndexError("the kernel ran out of random numbers drawn ahead")
    li[which] = n + 1
    return float(drawn[n])


def jitter(link: Any, jitters: Any, li: Any) -> float:
    return draw(jitters, li, I_JITTER) * link.jitter_s if link.jitter_s > 0 else 0.0


def through_link(
    at: float, previous: float, link: Any, ls: Any, li: Any, spikes: Any, fault_rng: Any
) -> float:
    """When a message due at ``at`` gets through: in order, and after any spike it hits."""
    at = max(at, previous)
    if link.spike_rate_hz <= 0:
        return at
    cap = spikes.shape[0]
    while ls[L_NEXT_SPIKE] <= at + 1.0:
        start = ls[L_NEXT_SPIKE]
        slot = li[I_SPIKE_TAIL] % cap
        spikes[slot, 0], spikes[slot, 1] = start, start + link.spike_s
        li[I_SPIKE_TAIL] += 1
        ls[L_NEXT_SPIKE] = start + link.spike_s + fault_rng.exponential(1.0 / link.spike_rate_hz)
    while li[I_SPIKE_HEAD] < li[I_SPIKE_TAIL] and spikes[li[I_SPIKE_HEAD] % cap, 1] < at - 2.0:
        li[I_SPIKE_HEAD] += 1
    for n in range(li[I_SPIKE_HEAD], li[I_SPIKE_TAIL]):
        if spikes[n % cap, 0] <= at < spikes[n % cap, 1]:
            return float(spikes[n % cap, 1])
    return at


def take_sample(
    limb: Any, sensor: Any, st: Any, t: float, noise: Any, li: Any
) -> tuple[float, float]:
    pose, filtered, reported, stall_from = st[2], st[5], st[6], st[7]
    if sensor.noise_deg > 0:
        noise_yaw = draw(noise, li, I_NOISE)
        noise_pitch = draw(noise, li, I_NOISE)
    else:
        noise_yaw = noise_pitch = 0.0
    return sensor_reading(
        sensor, pose[6], pose[7], noise_yaw, noise_pitch, filtered, reported, stall_from, t, 0.0
    )


def start(limb: Any, sensor: Any, link: Any, st: Any, ls: Any, li: Any, rngs: Any) -> None:
    """:meth:`~daq.sim.limb.SimulatedLimb.reset` at 0: the first spike drawn, the first
    sample taken (the limb's state arrays and ``ls``' times are set by the caller)."""
    rate = link.spike_rate_hz
    ls[L_NEXT_SPIKE] = 0.0 + rngs[2].exponential(1.0 / rate) if rate > 0 else math.inf
    yaw, pitch = take_sample(limb, sensor, st, 0.0, rngs[0], li)
    ls[L_LATEST_T], ls[L_LATEST_YAW], ls[L_LATEST_PITCH] = 0.0, yaw, pitch
    li[I_LATEST_SEQUENCE], li[I_SEQUENCE] = 0, 1
    ls[L_NEXT_SAMPLE] = 0.0 + 1 / sensor.rate_hz


def advance(
    t: float, limb: Any, sensor: Any, link: Any, st: Any, ls: Any, li: Any, queues: Any,
    rngs: Any,
) -> None:  # fmt: skip
    """Physics, commands and sensor samples up to ``t``; the newest arrival into ``ls``."""
    temps, fracs, pose, duties, heating, load = st[0], st[1], st[2], st[3], st[4], st[8]
    pend_at, pend_duty, fly, spikes = queues
    noise, jitters, fault_rng = rngs
    now, next_sample, dead_at = ls[L_NOW], ls[L_NEXT_SAMPLE], ls[L_DEAD_AT]
    while now < t:
        next_event = t if t <= next_sample else next_sample
        head = li[I_PEND_HEAD]
        if head < li[I_PEND_TAIL] and pend_at[head] < next_event:
            next_event = pend_at[head]
        if now < dead_at < next_event:
            next_event = dead_at
        dt = next_event - now
        if dt > link.max_step_s:
            dt = link.max_step_s
        if dt > 0:
            factors = step_factors(limb, dt)
            physics_step(limb, temps, fracs, pose, duties, heating, load, dt, factors)
            now += dt
        if now >= dead_at:
            heating[link.dead_coil] = 0.0
            dead_at = math.inf
        while li[I_PEND_HEAD] < li[I_PEND_TAIL] and pend_at[li[I_PEND_HEAD]] <= now:
            for i in range(4):
                duties[i] = pend_duty[li[I_PEND_HEAD], i]
            li[I_PEND_HEAD] += 1
        if now >= next_sample:
            sample_t = next_sample
            yaw, pitch = take_sample(limb, sensor, st, sample_t, noise, li)
            sequence = li[I_SEQUENCE]
            li[I_SEQUENCE] += 1
            next_sample = 0.0 + li[I_SEQUENCE] / sensor.rate_hz
            if not (link.drop_probability > 0 and fault_rng.random() < link.drop_probability):
                arrival = sample_t + link.sensor_delay_s + jitter(link, jitters, li)
                arrival = through_link(arrival, ls[L_LAST_ARRIVAL], link, ls, li, spikes, fault_rng)
                ls[L_LAST_ARRIVAL] = arrival
                n = li[I_FLY_TAIL]
                fly[n, 0], fly[n, 1], fly[n, 2], fly[n, 3] = arrival, sample_t, yaw, pitch
                fly[n, 4] = sequence
                li[I_FLY_TAIL] += 1
    ls[L_NOW], ls[L_NEXT_SAMPLE], ls[L_DEAD_AT] = now, next_sample, dead_at
    while li[I_FLY_HEAD] < li[I_FLY_TAIL] and fly[li[I_FLY_HEAD], 0] <= t:
        n = li[I_FLY_HEAD]
        ls[L_LATEST_T], ls[L_LATEST_YAW], ls[L_LATEST_PITCH] = fly[n, 1], fly[n, 2], fly[n, 3]
        li[I_LATEST_SEQUENCE] = int(fly[n, 4])
        li[I_FLY_HEAD] += 1


def send(
    t: float, u1: float, u2: float, link: Any, ls: Any, li: Any, queues: Any, rngs: Any
) -> None:
    """:meth:`~daq.sim.limb.SimulatedLimb.send`: the command acts after the link delay."""
    pend_at, pend_duty, spikes = queues[0], queues[1], queues[3]
    u1 = -1.0 if u1 < -1.0 else 1.0 if u1 > 1.0 else u1
    u2 = -1.0 if u2 < -1.0 else 1.0 if u2 > 1.0 else u2
    due = t + link.command_delay_s + jitter(link, rngs[1], li)
    at = through_link(due, ls[L_LAST_COMMAND], link, ls, li, spikes, rngs[2])
    ls[L_LAST_COMMAND] = at
    n = li[I_PEND_TAIL]
    pend_at[n] = at
    d = pair_duties(u1, u2)
    for i in range(4):
        pend_duty[n, i] = d[i]
    li[I_PEND_TAIL] += 1


def check(checks: Any, yaw: float, pitch: float, sequence: int, t: float, detail: Any) -> int:
    """:meth:`daq.core.safety.SafetyMonitor.check`: why the trial must stop (0: it need not)."""
    bound = min(checks.sensor_range_deg, checks.angle_limit_deg)
    if not (-bound <= yaw <= bound and -bound <= pitch <= bound):
        for value in (yaw, pitch):
            if not math.isfinite(value) or abs(value) > checks.sensor_range_deg:
                return WHY_SENSOR
            if abs(value) > checks.angle_limit_deg:
                return WHY_ANGLE
    if sequence != detail[D_LAST_SEQUENCE]:
        detail[D_LAST_SEQUENCE] = sequence
        detail[D_LAST_NEW_T] = t
        if detail[D_HAVE_VALUES] == 0.0 or (
            yaw != detail[D_VALUE_YAW] or pitch != detail[D_VALUE_PITCH]
        ):
            detail[D_HAVE_VALUES], detail[D_VALUE_YAW], detail[D_VALUE_PITCH] = 1.0, yaw, pitch
            detail[D_HAVE_SAME], detail[D_SAME_SINCE] = 1.0, t
        elif detail[D_HAVE_SAME] != 0.0 and t - detail[D_SAME_SINCE] >= checks.stall_s:
            return WHY_STALLED
    elif t - detail[D_LAST_NEW_T] >= checks.silence_s:
        return WHY_SILENT
    return 0


def thermal_charge(t: float, checks: Any, th: Any, history: Any, hi: Any) -> None:
    """:meth:`daq.core.safety.ThermalBudget._charge` (and ``_drop``)."""
    if th[T_HELD] != 0.0:
        held = min(max(t - th[T_SINCE], 0.0), checks.hold_s)
        ended = th[T_SINCE] + held
        n = hi[1]
        history[n, 0] = ended
        for i in range(4):
            history[n, 1 + i] = th[T_DUTY + i] * held
            th[T_SUM + i] += th[T_DUTY + i] * held
        hi[1] += 1
        th[T_HELD] = 0.0
        thermal_drop(ended - checks.window_s, th, history, hi)
        worst = max(th[0], th[1], th[2], th[3])
        if worst > th[T_WORST]:
            th[T_WORST] = worst
    thermal_drop(t - checks.window_s, th, history, hi)


def thermal_drop(horizon: float, th: Any, history: Any, hi: Any) -> None:
    while hi[0] < hi[1] and history[hi[0], 0] <= horizon:
        for i in range(4):
            th[T_SUM + i] = max(th[T_SUM + i] - history[hi[0], 1 + i], 0.0)
        hi[0] += 1


def thermal_limit(
    u1: float, u2: float, t: float, checks: Any, th: Any, history: Any, hi: Any
) -> tuple[float, float, bool]:
    """:meth:`daq.core.safety.ThermalBudget.limit`: the command allowed from ``t`` on."""
    thermal_charge(t, checks, th, history, hi)
    d = pair_duties(u1, u2)
    scale = 1.0
    for i in range(4):
        if d[i] > 0.0:
            allowed = max(checks.capacity - th[T_SUM + i], 0.0) / checks.reserve_s
            if d[i] > allowed:
                scale = min(scale, allowed / d[i])
    th[T_HELD], th[T_SINCE] = 1.0, t
    for i in range(4):
        th[T_DUTY + i] = d[i] * scale if scale < 1.0 else d[i]
    if scale < 1.0:
        return u1 * scale, u2 * scale, True
    return u1, u2, False


def limit(
    p1: float, p2: float, t: float, checks: Any, th: Any, history: Any, hi: Any
) -> tuple[float, float, int]:
    """:meth:`daq.core.safety.SafetyMonitor.limit` on a finite command: (u1, u2, flags)."""
    flags = 0
    peak = max(abs(p1), abs(p2))
    if peak > checks.input_limit:
        p1, p2 = p1 * (checks.input_limit / peak), p2 * (checks.input_limit / peak)
        flags = 1
    if checks.budget:
        p1, p2, cut = thermal_limit(p1, p2, t, checks, th, history, hi)
        if cut:
            flags |= 2
    return p1, p2, flags


def saturate(law: Any, u1: float, u2: float) -> tuple[float, float]:
    """``controllers.saturation``: N(u) (1) or the per-input clip (0)."""
    limit_ = law.input_limit
    a1, a2 = abs(u1), abs(u2)
    if a1 <= limit_ and a2 <= limit_:
        return u1, u2
    if law.saturation == 1:
        peak = a1 + a2 if a1 != a1 or a2 != a2 else max(a1, a2)
        return u1 * (limit_ / peak), u2 * (limit_ / peak)
    return min(max(u1, -limit_), limit_), min(max(u2, -limit_), limit_)


def fma(a: float, b: float, c: float) -> float:
    """a·b + c rounded once (compiled: LLVM's fma; here, exactly, for reading)."""
    from fractions import Fraction

    return float(Fraction(a) * Fraction(b) + Fraction(c))


def mv(m: Any, i: int, x1: float, x2: float, fused: bool) -> float:
    """Row ``i`` of the 2-column matrix ``m`` times (x1, x2), rounded as numpy's ``@``
    rounds it on this machine (its BLAS fuses the first product into an FMA, or not)."""
    if fused:
        return fma(m[i, 0], x1, m[i, 1] * x2)
    return float(m[i, 0] * x1 + m[i, 1] * x2)


def compute(
    law: Any, r1: float, r2: float, m1: float, m2: float, state: Any
) -> tuple[float, float, float, float]:
    """The controller's (unsaturated, proposed) command; the next state into ``state[2:]``."""
    f = law.fused
    if law.kind == 1:  # open loop: u = G^-1 r
        u1, u2 = mv(law.d, 0, r1, r2, f), mv(law.d, 1, r1, r2, f)
    else:
        e1, e2 = r1 - m1, r2 - m2
        a, b, c, d = law.a, law.b, law.c, law.d
        s1, s2 = state[0], state[1]
        de1, de2 = mv(d, 0, e1, e2, f), mv(d, 1, e1, e2, f)
        be1, be2 = mv(b, 0, e1, e2, f), mv(b, 1, e1, e2, f)
        if law.identity:
            u1, u2 = s1 + de1, s2 + de2
            state[2], state[3] = s1 + be1, s2 + be2
        else:
            u1, u2 = mv(c, 0, s1, s2, f) + de1, mv(c, 1, s1, s2, f) + de2
            state[2], state[3] = mv(a, 0, s1, s2, f) + be1, mv(a, 1, s1, s2, f) + be2
    p1, p2 = saturate(law, u1, u2)
    return u1, u2, p1, p2


def update(law: Any, u1: float, u2: float, c1: float, c2: float, state: Any) -> None:
    """Advance the controller, told the command applied (Hanus: what differed from u_c)."""
    if law.kind == 1:
        return
    n1, n2 = state[2], state[3]
    if law.hanus:
        w1, w2 = u1 - c1, u2 - c2
        n1 += mv(law.h, 0, w1, w2, law.fused)
        n2 += mv(law.h, 1, w1, w2, law.fused)
    state[0], state[1] = n1, n2


def reference_at(ref: Any, k: int, t: float) -> tuple[float, float]:
    """The reference at tick ``k`` (trial time ``t``), as :mod:`daq.core.references` gives it."""
    kind, amp, period = ref.kind, ref.amplitude_deg, ref.period_s
    if kind == 0:  # given per tick
        return ref.values[k, 0], ref.values[k, 1]
    if kind == 1:  # step
        value = amp if ref.on_s <= t < ref.off_s else 0.0
        return value, value
    if kind == 2:  # figure eight
        w = 2.0 * math.pi * t / period
        return amp * math.sin(w), amp * math.sin(2.0 * w)
    if kind == 3:  # circle
        w = 2.0 * math.pi * t / period
        radius = amp * min(1.0, 4.0 * t / period)
        return radius * math.sin(w), radius * math.cos(w)
    if kind == 4:  # the paper's: held cubics through waypoints (times: yaw, values: pitch)
        if ref.hold_s > 0:
            t = math.floor(t / ref.hold_s + 1e-9) * ref.hold_s
        segments = ref.times.shape[0] - 1
        position = min(max(t, 0.0) / period, 1.0) * segments
        i = min(int(position), segments - 1)
        s = position - i
        blend = s * s * (3.0 - 2.0 * s)
        scale = amp / 90.0
        yaw = ref.times[i] + (ref.times[i + 1] - ref.times[i]) * blend
        pitch = ref.values[i, 0] + (ref.values[i + 1, 0] - ref.values[i, 0]) * blend
        return yaw * scale, pitch * scale
    # held commands: the last one at or before t (within 1e-9), zero before the first
    x, low, high = t + 1e-9, 0, ref.times.shape[0]
    while low < high:
        mid = (low + high) // 2
        if x < ref.times[mid]:
            high = mid
        else:
            low = mid + 1
    if low == 0:
        return 0.0, 0.0
    return ref.values[low - 1, 0], ref.values[low - 1, 1]


KERNEL_FUNCTIONS = (
    "start", "draw", "jitter", "through_link", "take_sample", "advance", "send", "check",
    "thermal_charge", "thermal_drop", "thermal_limit", "limit", "saturate", "mv", "compute",
    "update", "reference_at", "finish", "run_ticks",
)  # fmt: skip


def run_ticks(
    limb: Any, sensor: Any, link: Any, law: Any, ref: Any, checks: Any, period: float,
    ticks: int, st: Any, ls: Any, li: Any, queues: Any, rngs: Any, thermal: Any, out: Any,
    out_i: Any, detail: Any,
) -> tuple[int, int]:  # fmt: skip
    """The timing loop's ticks (:mod:`daq.core.loop`) on the simulated limb: (ticks run, why
    the trial stopped, 0 if it completed)."""
    th, history, hi = thermal
    state = np.zeros(4)
    start(limb, sensor, link, st, ls, li, rngs)
    advanced_to = 0.0
    for k in range(ticks):
        t = 0.0 + k * period
        if t != advanced_to:  # SimDriver.read: the limb is advanced to now
            advance(t, limb, sensor, link, st, ls, li, queues, rngs)
            advanced_to = t
        yaw, pitch, sequence = ls[L_LATEST_YAW], ls[L_LATEST_PITCH], li[I_LATEST_SEQUENCE]
        why = check(checks, yaw, pitch, sequence, t, detail)
        if why != 0:
            detail[D_FAIL_YAW], detail[D_FAIL_PITCH], detail[D_FAIL_SEQUENCE] = yaw, pitch, sequence
            return finish(k, why, period, checks, thermal, detail)
        r1, r2 = reference_at(ref, k, t)
        c1, c2, p1, p2 = compute(law, r1, r2, yaw, pitch, state)
        if not (math.isfinite(p1) and math.isfinite(p2)):
            detail[D_PROPOSED_1], detail[D_PROPOSED_2] = p1, p2
            return finish(k, WHY_COMMAND, period, checks, thermal, detail)
        u1, u2, flags = limit(p1, p2, t, checks, th, history, hi)
        send(t, u1, u2, link, ls, li, queues, rngs)
        update(law, u1, u2, c1, c2, state)
        out[k, O_REF_YAW], out[k, O_REF_PITCH], out[k, O_YAW], out[k, O_PITCH] = r1, r2, yaw, pitch
        out[k, O_SENSOR_T], out[k, O_U1C], out[k, O_U2C] = ls[L_LATEST_T], c1, c2
        out[k, O_U1], out[k, O_U2] = u1, u2
        out_i[k, OI_SEQUENCE] = sequence
        out_i[k, OI_SATURATED] = 0 if (p1 == c1 and p2 == c2) else 1
        out_i[k, OI_FLAGS] = flags
    return finish(ticks, 0, period, checks, thermal, detail)


def finish(
    done: int, why: int, period: float, checks: Any, thermal: Any, detail: Any
) -> tuple[int, int]:
    """The trial's end at the last tick that started (the clock's time then): the thermal
    budget charged up to it (:meth:`daq.core.safety.SafetyMonitor.finish`)."""
    th, history, hi = thermal
    last = done if why != 0 else done - 1
    if checks.budget and done > 0:
        thermal_charge(0.0 + last * period, checks, th, history, hi)
    detail[D_WORST] = th[T_WORST]
    return done, why


_COMPILED: dict[str, Any] = {}


def compiled() -> dict[str, Any]:
    """Every function above and :data:`daq.sim.equations.SHARED`, compiled by numba on first
    use (and cached on disk, so a new process loads them instead of compiling again).

    Each is compiled from a copy of itself whose globals name the compiled versions of the
    others, so the Python functions stay plain Python for the streaming limb.
    """
    if not _COMPILED:
        import numba

        built: dict[str, Any] = {"fma": _fma_intrinsic()}
        sources = {name: getattr(equations, name) for name in equations.SHARED}
        sources |= {name: globals()[name] for name in KERNEL_FUNCTIONS}
        namespaces = []
        for name, function in sources.items():
            namespace = dict(function.__globals__)
            namespaces.append(namespace)
            clone = types.FunctionType(
                function.__code__, namespace, name, function.__defaults__, function.__closure__
            )
            clone.__qualname__ = function.__qualname__
            clone.__module__ = function.__module__
            built[name] = numba.njit(cache=True, nogil=True)(clone)
        for namespace in namespaces:
            namespace.update(built)
        _COMPILED.update(built)
    return _COMPILED


def _fma_intrinsic() -> Any:
    """LLVM's fused multiply-add, for :func:`fma` in compiled code."""
    from numba import types
    from numba.extending import intrinsic

    @intrinsic
    def fused(typingctx: Any, a: Any, b: Any, c: Any) -> Any:
        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            return builder.fma(*args)

        return types.float64(types.float64, types.float64, types.float64), codegen

    return fused
