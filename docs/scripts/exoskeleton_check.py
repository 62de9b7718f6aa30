"""Check an exoskeleton board against our EDS with the `canopen` package (not spinal's codec): its
heartbeat, identity, heartbeat settings, PDO mappings, and the TPDO1 that answers a SYNC while
operational. No RPDO is
sent, so every brake stays engaged. usage: python docs/scripts/exoskeleton_check.py INTERFACE CHANNEL
(socketcan can0, slcan /dev/ttyACM0, or slcan and the emulator's pty)
"""

import sys
from pathlib import Path

import canopen

EDS = Path(__file__).resolve().parents[2] / "firmware_host" / "rigs" / "fes_elbow" / "exoskeleton.eds"
BRAKES = ("Elbow", "Shoulder rotation", "Shoulder elevation")

network = canopen.Network()
network.connect(interface=sys.argv[1], channel=sys.argv[2], bitrate=1_000_000)
try:
    board = canopen.RemoteNode(16, str(EDS))
    network.add_node(board)
    board.nmt.wait_for_heartbeat(timeout=5.0)  # 0x710, every 100 ms
    print("NMT state:", board.nmt.state)
    print("product code:", hex(board.sdo[0x1018][2].raw))  # spinal refuses any but 0x1
    print("device name:", board.sdo[0x1008].raw)
    print("heartbeat (ms):", board.sdo[0x1017].raw, "consumer 0x1016:1:", hex(board.sdo[0x1016][1].raw))
    board.tpdo.read()  # the mappings, read back by SDO
    print("TPDO1 maps:", [var.name for var in board.tpdo[1].map])
    board.nmt.state = "OPERATIONAL"
    for _ in range(50):  # the board samples and sends TPDO1 on each SYNC (transmission type 1)
        network.sync.transmit()
        if board.tpdo[1].wait_for_reception(timeout=0.1) is not None:
            break
    else:
        sys.exit("no TPDO1 answered 50 SYNCs: timed out")
    print("elbow angle (deg):", board.tpdo[1]["Elbow angle"].phys)
    print("brakes engaged:", [bool(board.tpdo[1][f"Brake state.{j} brake"].raw) for j in BRAKES])
    board.nmt.state = "PRE-OPERATIONAL"
finally:
    network.disconnect()
