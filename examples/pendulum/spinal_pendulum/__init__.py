"""A one-joint pendulum driven by one ODrive axis on CANSimple: a spinal rig from its own distribution.

Its parts, one module per layer's concern: `spec` (config sections, signals, limits), `driver`,
`limiter`, `metrics`, `runtime` (the daemon's side), `emulator` (MuJoCo model and an emulated ODrive),
`tools` (doctor check, status line, default policy) and `plugin` (the one object spinal finds).
"""
