"""Builds the pendulum on its opened port: one signal table shared by driver, limiter and metrics."""

from __future__ import annotations

from spinal.firmware_host.rig import BuildContext, RigRuntime
from spinal_pendulum.driver import AxisDriver, JointState
from spinal_pendulum.limiter import JointLimiter
from spinal_pendulum.metrics import SwingMetrics
from spinal_pendulum.spec import PendulumSpec


def build_pendulum(spec: PendulumSpec, ctx: BuildContext) -> RigRuntime:
    signals = spec.signals()
    state = JointState(signals.observed)
    cap = spec.safety["torque_cap_nm"]
    return RigRuntime(
        name=spec.name,
        kind=spec.kind,
        divisor=spec.divisor(ctx.base_hz),
        signals=signals,
        driver=AxisDriver(spec, state, ctx.can_ports, ctx.router),
        limiter=JointLimiter(spec, state, round(1e9 / spec.rate_hz)),
        metrics=SwingMetrics(state),
        describe_limits=lambda limits: limits.describe(),
        plot=[
            {"field": "command", "group": "torque_nm", "label": "torque command (Nm)", "lines": [-cap, cap]},
            {
                "field": "observed",
                "group": "angle_rad",
                "scale": 57.29577951308232,
                "label": "joint angle (deg)",
            },
        ],
    )
