"""The shipped exoskeleton EDS, read by the `canopen` package, agrees with the constants the daemon uses."""

from __future__ import annotations

import configparser

import canopen
import pytest

from spinal.firmware_host.protocols import canopen_codec as co
from spinal.firmware_host.rigs.fes_elbow import exo_objects as ex

NODE = ex.DEFAULT_NODE_ID


@pytest.fixture(scope="module")
def od() -> canopen.ObjectDictionary:
    return canopen.import_od(str(ex.EDS_PATH), NODE)


def test_mandatory_objects_and_identity(od: canopen.ObjectDictionary) -> None:
    assert od[ex.DEVICE_TYPE].default == ex.DEVICE_TYPE_VALUE
    assert od[ex.DEVICE_TYPE].data_type == co.DataType.UNSIGNED32
    assert od[ex.ERROR_REGISTER].data_type == co.DataType.UNSIGNED8
    identity = od[ex.IDENTITY]
    assert identity[0].default == 4
    assert [identity[s].default for s in (1, 2, 3)] == [ex.VENDOR_ID, ex.PRODUCT_CODE, ex.REVISION_NUMBER]
    assert all(identity[s].data_type == co.DataType.UNSIGNED32 for s in (1, 2, 3, 4))
    info = od.device_information
    assert (info.vendor_number, info.product_number, info.revision_number) == (
        ex.VENDOR_ID,
        ex.PRODUCT_CODE,
        ex.REVISION_NUMBER,
    )
    assert (info.nr_of_RXPDO, info.nr_of_TXPDO) == (1, 1)
    assert od[ex.DEVICE_NAME].data_type == co.DataType.VISIBLE_STRING


def test_heartbeat_objects(od: canopen.ObjectDictionary) -> None:
    assert od[ex.PRODUCER_HEARTBEAT].default == ex.PRODUCER_HEARTBEAT_MS
    assert od[ex.PRODUCER_HEARTBEAT].data_type == co.DataType.UNSIGNED16
    consumer = od[ex.CONSUMER_HEARTBEAT][1]
    assert consumer.data_type == co.DataType.UNSIGNED32 and "w" in consumer.access_type
    assert (
        consumer.default == ex.consumer_heartbeat_value() == ex.HOST_NODE_ID << 16 | ex.CONSUMER_HEARTBEAT_MS
    )
    assert od[ex.ERROR_BEHAVIOR][1].default == 0  # pre-operational on a communication error
    assert od[ex.COB_ID_EMCY].default == co.cob_id(co.Function.SYNC_EMCY, NODE)


def test_pdo_communication_parameters(od: canopen.ObjectDictionary) -> None:
    tpdo = od[ex.TPDO1_COMM]
    assert tpdo[ex.PDO_COB_ID_SUB].default == ex.PDO_RTR_NOT_ALLOWED | co.cob_id(co.Function.TPDO1, NODE)
    assert tpdo[ex.PDO_TRANSMISSION_TYPE_SUB].default == ex.TPDO1_TRANSMISSION_TYPE == 1  # every SYNC
    assert tpdo[ex.PDO_EVENT_TIMER_SUB].default == ex.TPDO1_EVENT_TIMER_MS == 0  # unused when synchronous
    rpdo = od[ex.RPDO1_COMM]
    assert rpdo[ex.PDO_COB_ID_SUB].default == co.cob_id(co.Function.RPDO1, NODE)
    assert rpdo[ex.PDO_TRANSMISSION_TYPE_SUB].default == ex.RPDO1_TRANSMISSION_TYPE == 0xFE  # on reception
    sync = od[ex.COB_ID_SYNC]
    assert sync.default == ex.SYNC_COB_ID_VALUE == co.SYNC_COB_ID and sync.data_type == co.DataType.UNSIGNED32


@pytest.mark.parametrize(
    ("mapping", "entries"), [(ex.TPDO1_MAPPING, ex.TPDO1_ENTRIES), (ex.RPDO1_MAPPING, ex.RPDO1_ENTRIES)]
)
def test_pdo_mappings(od: canopen.ObjectDictionary, mapping: int, entries: tuple[co.PdoEntry, ...]) -> None:
    record = od[mapping]
    assert record[0].default == len(entries)
    for sub, entry in enumerate(entries, start=1):
        assert record[sub].default == entry.mapping_value
        mapped = od[entry.index]
        var = mapped if isinstance(mapped, canopen.objectdictionary.ODVariable) else mapped[entry.subindex]
        assert var.data_type == entry.data_type and var.pdo_mappable


def test_manufacturer_objects_units_and_brakes(od: canopen.ObjectDictionary) -> None:
    angle, velocity = od[ex.ELBOW_ANGLE], od[ex.ELBOW_VELOCITY]
    assert (angle.factor, angle.unit, angle.data_type) == (ex.ANGLE_SCALE_DEG, "deg", co.DataType.INTEGER16)
    assert (velocity.factor, velocity.unit) == (ex.VELOCITY_SCALE_DEG_S, "deg/s")
    assert "w" not in angle.access_type and "w" not in velocity.access_type
    for index, writable in ((ex.BRAKE_STATE, False), (ex.BRAKE_COMMAND, True)):
        array = od[index]
        assert array[0].default == len(ex.BRAKES)
        for name, sub in ex.BRAKE_SUBINDEX.items():
            assert array[sub].name.lower().replace(" ", "_") == f"{name}_brake"
            assert array[sub].default == 1  # engaged until the host releases it
            assert ("w" in array[sub].access_type) is writable


def test_object_lists_name_every_object_section() -> None:
    """CiA 306: the Mandatory/Optional/Manufacturer lists enumerate exactly the object sections."""
    eds = configparser.RawConfigParser()
    eds.optionxform = str  # type: ignore[assignment,method-assign]
    eds.read(ex.EDS_PATH)
    listed: set[int] = set()
    for section in ("MandatoryObjects", "OptionalObjects", "ManufacturerObjects"):
        count = int(eds.get(section, "SupportedObjects"), 0)
        listed |= {int(eds.get(section, str(i)), 0) for i in range(1, count + 1)}
    objects = {int(s, 16) for s in eds.sections() if len(s) == 4 and s.isalnum()}
    assert listed == objects
    for section in eds.sections():
        if "sub" in section:
            assert section[:4] in eds.sections(), section
    for index in objects:
        name = f"{index:04X}"
        if eds.has_option(name, "SubNumber"):
            subs = [s for s in eds.sections() if s.startswith(f"{name}sub")]
            assert int(eds.get(name, "SubNumber"), 0) == len(subs), name
