"""Ask a ScienceMode 4 stimulator who it is, with Hasomed's protocol as the `science_mode_4` package
speaks it (not spinal's codec): device id, firmware and ScienceMode versions, stimulation status.
Nothing is stimulated. usage: python docs/scripts/p24_check.py PORT  (/dev/ttyACM0, or the emulator's pty)
"""

import asyncio
import logging
import sys

from science_mode_4 import DeviceP24, SerialPortConnection
from science_mode_4.utils.logger import logger


async def identify(port: str) -> None:
    connection = SerialPortConnection(port)
    connection.open()
    try:
        device = DeviceP24(connection)
        await device.initialize()  # Get_Stim_Status, Get_Device_Id, Get_Extended_Version
        general = device.get_layer_general()
        status = await general.get_stim_status()
        print("device id:", general.device_id)
        print("firmware:", general.firmware_version, "ScienceMode:", general.science_mode_version)
        print("stimulation status:", status.stim_status.name, "high voltage on:", status.high_voltage_on)
    finally:
        connection.close()


logger().setLevel(logging.WARNING)
asyncio.run(asyncio.wait_for(identify(sys.argv[1]), timeout=10.0))
