"""Host-side protocol tests: the shared vectors file, and properties no table can cover."""

import itertools
import json
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dualpix_device import protocol as P

VECTORS = json.loads(
    (Path(__file__).parents[1] / "device" / "tests" / "vectors.json").read_text(encoding="utf-8")
)
FRAMES = {v["name"]: v for v in VECTORS["frames"]}
WIRE_NAMES = {v["wire"]: v["name"] for v in VECTORS["frames"]}
PROPERTY = settings(derandomize=True, database=None, deadline=None, max_examples=150)


def _fields(vector: dict) -> tuple:
    return tuple(vector["fields"][name] for name in P.schema(vector["type"]).fields)


def _outcomes(results: list) -> list[str]:
    return [
        r.kind if isinstance(r, P.BadFrame) else "ok:" + WIRE_NAMES.get(r.encode().hex(), "?")
        for r in results
    ]


@pytest.mark.parametrize("vector", VECTORS["crc16"], ids=lambda v: v["data"][:12] or "empty")
def test_crc_vectors(vector: dict) -> None:
    data = bytes.fromhex(vector["data"])
    assert P.crc16(data) == int(vector["crc"], 16)
    assert P.crc16_table(data) == int(vector["crc"], 16)


@pytest.mark.parametrize("vector", VECTORS["cobs"], ids=lambda v: v["data"][:12] or "empty")
def test_cobs_vectors(vector: dict) -> None:
    data, encoded = bytes.fromhex(vector["data"]), bytes.fromhex(vector["encoded"])
    assert P.cobs_encode(data) == encoded
    assert P.cobs_decode(encoded) == data


@pytest.mark.parametrize("vector", VECTORS["frames"], ids=lambda v: v["name"])
def test_frame_vectors(vector: dict) -> None:
    wire = bytes.fromhex(vector["wire"])
    values = vector.get("values")
    fields = _fields(vector)
    assert P.encode(vector["type"], vector["seq"], fields, vector.get("text"), values) == wire
    (msg,) = P.Decoder().feed(wire)
    assert isinstance(msg, P.Message)
    assert (msg.name, msg.seq, msg.fields, msg.text, msg.values) == (
        vector["type"],
        vector["seq"],
        fields,
        vector.get("text"),
        None if values is None else tuple(values),
    )


@pytest.mark.parametrize("vector", VECTORS["bad_frames"], ids=lambda v: v["name"])
def test_bad_frame_vectors(vector: dict) -> None:
    wire = bytes.fromhex(vector["wire"])
    assert _outcomes(P.Decoder().feed(wire)) == vector["expect"]
    decoder = P.Decoder()
    one_by_one = [r for i in range(len(wire)) for r in decoder.feed(wire[i : i + 1])]
    assert _outcomes(one_by_one) == vector["expect"]


@pytest.mark.parametrize("vector", VECTORS["unencodable"], ids=lambda v: v["name"])
def test_unencodable_vectors(vector: dict) -> None:
    with pytest.raises(ValueError):
        fields, text, values = vector["fields"], vector.get("text"), vector.get("values")
        P.encode_values(vector["type"], vector["seq"], fields, text, values)


def test_every_type_and_failure_kind_has_a_vector() -> None:
    assert {v["type"] for v in VECTORS["frames"]} == {s.name for s in P.MESSAGES}
    kinds = {k for v in VECTORS["bad_frames"] for k in v["expect"] if not k.startswith("ok:")}
    assert kinds == set(P.FAILURE_KINDS)


def _field_values(schema: P.Schema) -> st.SearchStrategy:
    limits = {"B": 0xFF, "H": 0xFFFF, "I": 0xFFFFFFFF}
    return st.tuples(*(st.integers(0, limits[c]) for c in schema.format[1:]))


def _text(schema: P.Schema) -> st.SearchStrategy:
    if schema.text is None:
        return st.none()
    room = P.MAX_PAYLOAD - schema.size
    return st.text(max_size=room).filter(lambda t: len(t.encode("utf-8")) <= room)


@st.composite
def messages(draw: st.DrawFn) -> P.Message:
    """Any valid message of any type."""
    schema = draw(st.sampled_from(P.MESSAGES))
    return P.Message(
        schema.type, draw(st.integers(0, 0xFFFF)), draw(_field_values(schema)), draw(_text(schema))
    )


def _chunks(data: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({c % (len(data) + 1) for c in cuts} | {0, len(data)})
    return [data[a:b] for a, b in itertools.pairwise(points)]


@PROPERTY
@given(messages(), st.lists(st.integers(0, 1000), max_size=6))
def test_round_trip_any_message_in_any_chunks(msg: P.Message, cuts: list[int]) -> None:
    wire = msg.encode()
    assert len(wire) <= P.MAX_FRAME
    assert wire.index(0) == len(wire) - 1, "the only zero is the delimiter"
    decoder = P.Decoder()
    results = [r for chunk in _chunks(wire, cuts) for r in decoder.feed(chunk)]
    if msg.text is None and P.schema(msg.type).text is not None:
        msg = P.Message(msg.type, msg.seq, msg.fields, "")
    assert results == [msg]


@PROPERTY
@given(st.sampled_from(P.MESSAGES))
def test_every_type_round_trips_at_its_limits(schema: P.Schema) -> None:
    limits = {"B": 0xFF, "H": 0xFFFF, "I": 0xFFFFFFFF}
    for fields in (
        tuple(0 for _ in schema.fields),
        tuple(limits[c] for c in schema.format[1:]),
    ):
        text = None if schema.text is None else "é" * ((P.MAX_PAYLOAD - schema.size) // 2)
        msg = P.Message(schema.type, 0xFFFF, fields, text)
        assert P.Decoder().feed(msg.encode()) == [msg]


@PROPERTY
@given(st.binary(max_size=3000), st.lists(st.integers(0, 3000), max_size=8))
def test_garbage_never_raises_and_memory_stays_bounded(garbage: bytes, cuts: list[int]) -> None:
    decoder = P.Decoder()
    for chunk in _chunks(garbage, cuts):
        for item in decoder.feed(chunk):
            assert isinstance(item, (P.Message, P.BadFrame))
            if isinstance(item, P.BadFrame):
                assert item.kind in P.FAILURE_KINDS
        assert len(decoder._buf) <= P.MAX_ENCODED


@PROPERTY
@given(st.binary(max_size=1500), st.lists(st.integers(0, 1500), max_size=8))
def test_chunks_never_change_what_bytes_decode_to(garbage: bytes, cuts: list[int]) -> None:
    """Whole frames in one read take the decoder's fast path; split ones its buffer."""

    def outcomes(results: list) -> list:
        return [r.kind if isinstance(r, P.BadFrame) else r.encode() for r in results]

    decoder = P.Decoder()
    chunked = [r for chunk in _chunks(garbage, cuts) for r in decoder.feed(chunk)]
    assert outcomes(chunked) == outcomes(P.Decoder().feed(garbage))


@PROPERTY
@given(st.binary(max_size=1000), messages())
def test_garbage_then_delimiter_then_frame_yields_the_frame(garbage: bytes, msg: P.Message) -> None:
    results = P.Decoder().feed(garbage + b"\x00" + msg.encode())
    assert isinstance(results[-1], P.Message)
    assert results[-1].encode() == msg.encode()


@PROPERTY
@given(st.binary(min_size=1, max_size=600), messages(), messages())
def test_garbage_without_delimiter_costs_at_most_one_frame(
    garbage: bytes, first: P.Message, second: P.Message
) -> None:
    results = P.Decoder().feed(garbage + first.encode() + second.encode())
    assert results[-1].encode() == second.encode()


@PROPERTY
@given(messages(), st.data())
def test_any_single_bit_error_in_the_body_is_caught(msg: P.Message, data: st.DataObject) -> None:
    body = bytearray(P.pack_body(msg.type, msg.seq, msg.fields, msg.text))
    bit = data.draw(st.integers(0, len(body) * 8 - 1))
    body[bit // 8] ^= 1 << (bit % 8)
    (result,) = P.Decoder().feed(P.cobs_encode(bytes(body)) + b"\x00")
    assert isinstance(result, P.BadFrame)
    assert result.kind == "crc"


@PROPERTY
@given(st.binary(max_size=800))
def test_cobs_round_trip_and_overhead(data: bytes) -> None:
    encoded = P.cobs_encode(data)
    assert 0 not in encoded
    assert len(encoded) <= len(data) + len(data) // 254 + 1
    assert P.cobs_decode(encoded) == data


@PROPERTY
@given(st.binary(max_size=600), st.integers(0, 0xFFFF))
def test_c_and_table_crc_agree(data: bytes, start: int) -> None:
    assert P.crc16(data, start) == P.crc16_table(data, start)


@PROPERTY
@given(st.lists(messages(), min_size=1, max_size=8))
def test_hid_reports_carry_any_message_sequence(msgs: list[P.Message]) -> None:
    stream = b"".join(m.encode() for m in msgs)
    reports = P.to_reports(stream)
    assert all(len(r) == P.HID_REPORT_SIZE for r in reports)
    results = P.Decoder().feed(b"".join(reports))
    assert [r.encode() for r in results] == [m.encode() for m in msgs]
