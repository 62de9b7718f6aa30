"""Apply the soft arm's settings to one XM430 winch servo with ROBOTIS' `dynamixel-sdk`: position
control, the winch's 0-1024 (0-90 degree) limits, its id, and 1 Mbaud last. Connect one servo at a time:
every factory servo is id 1 at 57,600 baud.
usage: python docs/scripts/xm430_setup.py PORT OLD_ID NEW_ID BAUD  (e.g. /dev/ttyUSB0 1 2 57600)
"""

import sys

from dynamixel_sdk import COMM_SUCCESS, PacketHandler, PortHandler

port_name, old_id, new_id, baud = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
port = PortHandler(port_name)
if not port.openPort() or not port.setBaudRate(baud):
    sys.exit(f"cannot open {port_name} at {baud} baud")
dxl = PacketHandler(2.0)


def check(what: str, comm: int, error: int) -> None:
    if comm != COMM_SUCCESS or error:
        sys.exit(f"{what}: {dxl.getTxRxResult(comm)} {dxl.getRxPacketError(error)}")


model, comm, error = dxl.ping(port, old_id)
check("ping", comm, error)
print("model number:", model)  # 1020: XM430-W350
check("torque off", *dxl.write1ByteTxRx(port, old_id, 64, 0))  # EEPROM is locked while torque is on
check("operating mode", *dxl.write1ByteTxRx(port, old_id, 11, 3))  # position control (the factory value)
check("max position limit", *dxl.write4ByteTxRx(port, old_id, 48, 1024))  # 90 degrees
check("min position limit", *dxl.write4ByteTxRx(port, old_id, 52, 0))
check("id", *dxl.write1ByteTxRx(port, old_id, 7, new_id))
check("baud rate", *dxl.write1ByteTxRx(port, new_id, 8, 3))  # 3 = 1 Mbaud: takes effect after this reply
port.closePort()
print(f"servo {new_id}: position control, limits 0-1024, 1 Mbaud")
