"""Host-side bus masters for the boards rigs are built on (ODrive axes on CANSimple, a Dynamixel 2.0
bus): what a lab's own rig on the same boards reuses. Their emulated counterparts are `device_sim/boards/`.
"""

NEVER = -(1 << 62)  # the stamp of a signal never received: older than any age limit, told apart in messages
