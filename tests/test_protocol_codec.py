"""Round trips over every message and field range, and refusal of out-of-range values."""

from __future__ import annotations

import ast
import subprocess
import sys

import pytest
from cobs import cobs
from hypothesis import given
from hypothesis import strategies as st
from protocol_helpers import PROTO_DIR, any_message, node_ids

import firmware_protocol as fp
from firmware_protocol._crc import CRC8_TABLE, crc8, crc8_bitwise, crc16
from firmware_protocol.messages import MESSAGE_CLASSES, Message


@given(any_message, node_ids)
def test_can_round_trip(msg: Message, node: int) -> None:
    arb, payload = fp.encode_can(msg, node)
    assert arb < 0x800 and len(payload) == 8
    assert fp.split_can_id(arb) == (msg.MSG_TYPE, node)
    assert fp.decode_can(arb, payload) == (node, msg)


@given(any_message)
def test_serial_round_trip(msg: Message) -> None:
    wire = fp.encode_serial(msg)
    assert len(wire) == fp.WIRE_LEN and wire[-1] == 0 and 0 not in wire[:-1]
    assert fp.decode_serial_frame(wire[:-1]) == msg
    dec = fp.StreamDecoder()
    assert dec.feed(wire) == [msg] and not dec.errors


@given(any_message, node_ids)
def test_can_and_serial_carry_the_same_body(msg: Message, node: int) -> None:
    _, payload = fp.encode_can(msg, node)
    raw = cobs.decode(fp.encode_serial(msg)[:-1])
    assert raw[0] == msg.MSG_TYPE and raw[1:8] == payload[1:]


def _out_of_range(lo: int, hi: int) -> st.SearchStrategy[int]:
    return st.one_of(st.integers(max_value=lo - 1), st.integers(min_value=hi + 1))


@st.composite
def bad_field(draw: st.DrawFn) -> tuple[type[Message], str, object, dict[str, object]]:
    cls = draw(st.sampled_from(MESSAGE_CLASSES))
    field = draw(st.sampled_from(sorted(cls.RANGES)))
    values: dict[str, object] = {k: lo for k, (lo, _) in cls.RANGES.items()}
    lo, hi = cls.RANGES[field]
    values[field] = draw(
        st.one_of(_out_of_range(lo, hi), st.floats(lo, hi, allow_nan=False), st.just("1"))
    )
    return cls, field, values[field], values


@given(bad_field(), st.booleans())
def test_out_of_range_refused_on_encode_naming_the_field(case, use_can: bool) -> None:
    cls, field, value, values = case
    msg = cls(**values)
    with pytest.raises(fp.FieldRangeError) as info:
        fp.encode_can(msg, 1) if use_can else fp.encode_serial(msg)
    assert isinstance(info.value, ValueError)
    assert info.value.field == field and info.value.message_name == cls.__name__
    lo, hi = cls.RANGES[field]
    assert f"{cls.__name__}.{field}" in str(info.value) and f"[{lo}, {hi}]" in str(info.value)


@pytest.mark.parametrize("node", [-1, 64, 1000])
def test_node_id_out_of_range(node: int) -> None:
    with pytest.raises(fp.FieldRangeError, match="node_id"):
        fp.encode_can(fp.SensorFrame(0, 0, 0, 0), node)


def test_undefined_enum_values_refused_on_encode() -> None:
    with pytest.raises(fp.FieldRangeError, match="opcode"):
        fp.encode_can(fp.Control(0, 0))
    with pytest.raises(fp.FieldRangeError, match="state"):
        fp.encode_serial(fp.StatusSummary(0, 3, 0, 0, 0))


def test_si_units() -> None:
    sf = fp.SensorFrame(1, 2, 12_345, 16_383, fp.SensorStatus.ARMED | fp.SensorStatus.LOWER_VALID)
    assert sf.upper_m == pytest.approx(0.012345) and sf.lower_m == pytest.approx(0.016383)
    assert sf.armed and sf.lower_valid and not sf.faulted and not sf.upper_valid
    cc = fp.CoilCommand.from_volts(0, 1, 12.3456, -32.768)
    assert (cc.upper_mv, cc.lower_mv) == (12_346, -32_768)
    assert cc.upper_v == pytest.approx(12.346)
    with pytest.raises(fp.FieldRangeError, match="lower_mv"):
        fp.encode_can(fp.CoilCommand.from_volts(0, 1, 0.0, -32.769))


def test_crc_check_values_and_table() -> None:
    # Published check values: CRC-8/SAE-J1850-ZERO (E2E P1) and CRC-16/CCITT-FALSE.
    assert crc8(b"123456789") == 0x37
    assert crc16(b"123456789") == 0x29B1
    assert all(CRC8_TABLE[i] == crc8_bitwise(bytes((i,))) for i in range(256))


@given(st.binary(max_size=40))
def test_crc8_table_matches_bitwise(data: bytes) -> None:
    assert crc8(data) == crc8_bitwise(data)


@given(any_message, st.integers(0, 63), st.integers(0, 7))
def test_every_single_bit_flip_on_can_is_refused(msg: Message, byte: int, bit: int) -> None:
    arb, payload = fp.encode_can(msg, 1)
    bad = bytearray(payload)
    bad[byte % 8] ^= 1 << bit
    with pytest.raises(fp.DecodeError) as info:
        fp.decode_can(arb, bytes(bad))
    assert info.value.reason == fp.Reason.BAD_CRC


def test_version_handshake() -> None:
    req = fp.make_version_request(3)
    assert req.opcode == fp.Opcode.GET_VERSION and req.arg == fp.PROTOCOL_VERSION_MAJOR << 8
    ok = fp.ControlReply(3, fp.Opcode.GET_VERSION, fp.Result.OK, 0, 0, 1 << 8 | 7)
    assert fp.check_version_reply(ok) == (1, 7)
    for reply in (
        fp.ControlReply(3, fp.Opcode.GET_VERSION, fp.Result.OK, 0, 0, 2 << 8),
        fp.ControlReply(3, fp.Opcode.GET_VERSION, fp.Result.VERSION_MISMATCH, 0, 0, 1 << 8),
    ):
        with pytest.raises(fp.ProtocolVersionError, match="major versions must match"):
            fp.check_version_reply(reply)
    with pytest.raises(fp.ProtocolError, match="expected a GetVersion reply"):
        fp.check_version_reply(fp.ControlReply(3, fp.Opcode.ARM, 0, 1))


def test_no_import_from_maglev_hil() -> None:
    """The firmware side must be able to live with the spec alone."""
    code = (
        "import sys; sys.modules['maglev_hil'] = None\n"
        "import firmware_protocol, firmware_protocol.serial_mapping\n"
        "assert not any(m.startswith('maglev_hil') and sys.modules[m] for m in sys.modules)"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
    for path in PROTO_DIR.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import | ast.ImportFrom):
                names = [a.name for a in node.names] + [getattr(node, "module", None) or ""]
                assert not any(n.startswith("maglev_hil") for n in names), path
