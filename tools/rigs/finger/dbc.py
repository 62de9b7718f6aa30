"""The finger's boards in a DBC: one ODrive message set per tendon, and the task board's readings."""

from __future__ import annotations

from pathlib import Path

from cantools.database.can import Message, Node

from spinal.firmware_host.rigs.finger import task_board
from spinal.firmware_host.rigs.finger.spec import FingerSpec
from spinal.tools.dbc import load_dbc, odrive_node

TASK_BOARD_DBC = Path(task_board.__file__).with_name("task_board.dbc")


def dbc_boards(spec: FingerSpec, bus: str) -> tuple[list[Node], list[Message]]:
    """Every finger board on this bus, as DBC nodes and messages."""
    nodes: list[Node] = []
    messages: list[Message] = []
    for t in spec.tendons:
        if t.bus == bus:
            node, msgs = odrive_node(t.name, t.node_id, f"ODrive axis driving tendon {t.name}")
            nodes.append(node)
            messages += msgs
    if spec.task_board_bus == bus:
        nodes.append(
            Node("Task_Board", comment=f"switch potentiometer board, node {task_board.TASK_BOARD_NODE_ID}")
        )
        messages += load_dbc(TASK_BOARD_DBC).messages
    return nodes, messages
