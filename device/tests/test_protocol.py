"""The protocol against the shared vectors file, on the interpreter that runs the firmware."""

import json

from fakes import eq, near, raises, true

from dualpix_device import protocol as P

with open(near(__file__, "vectors.json")) as _file:
    VECTORS = json.load(_file)

FRAMES = {}
for _vector in VECTORS["frames"]:
    FRAMES[_vector["name"]] = _vector


def _fields(vector):
    sch = P.schema(vector["type"])
    return tuple(vector["fields"][name] for name in sch.fields)


def _outcomes(results):
    """Decoder results as the vector file spells them: a failure kind or ok:NAME."""
    out = []
    for item in results:
        if isinstance(item, P.BadFrame):
            out.append(item.kind)
            continue
        wire = item.encode().hex()
        name = "?"
        for vector in VECTORS["frames"]:
            if vector["wire"] == wire:
                name = vector["name"]
        out.append("ok:" + name)
    return out


def test_crc_vectors():
    for vector in VECTORS["crc16"]:
        data = bytes.fromhex(vector["data"])
        want = int(vector["crc"], 16)
        eq(P.crc16(data), want, "crc16 " + vector["data"][:16])
        eq(P.crc16_table(data), want, "crc16_table " + vector["data"][:16])


def test_crc_check_value_and_continuation():
    eq(P.crc16(b"123456789"), 0x29B1)
    eq(P.crc16(b"6789", P.crc16(b"12345")), 0x29B1, "continued")


def test_cobs_vectors():
    for vector in VECTORS["cobs"]:
        data = bytes.fromhex(vector["data"])
        encoded = bytes.fromhex(vector["encoded"])
        eq(P.cobs_encode(data), encoded, "encode " + vector["data"][:16])
        eq(P.cobs_decode(encoded), data, "decode " + vector["encoded"][:16])
        true(0 not in encoded, "no zero in encoding")


def test_cobs_decode_rejects_bad_blocks():
    raises(ValueError, P.cobs_decode, b"\x05\x01\x02")
    raises(ValueError, P.cobs_decode, b"\x02\x00")


def test_frame_vectors_encode_exactly():
    for vector in VECTORS["frames"]:
        wire = P.encode(
            vector["type"], vector["seq"], _fields(vector), vector.get("text"), vector.get("values")
        )
        eq(wire.hex(), vector["wire"], vector["name"])


def test_frame_vectors_decode_exactly():
    for vector in VECTORS["frames"]:
        results = P.Decoder().feed(bytes.fromhex(vector["wire"]))
        eq(len(results), 1, vector["name"] + " results")
        msg = results[0]
        true(isinstance(msg, P.Message), vector["name"] + " decoded")
        eq(msg.name, vector["type"], vector["name"] + " type")
        eq(msg.seq, vector["seq"], vector["name"] + " seq")
        eq(msg.fields, _fields(vector), vector["name"] + " fields")
        eq(msg.text, vector.get("text"), vector["name"] + " text")
        want = vector.get("values")
        eq(msg.values, None if want is None else tuple(want), vector["name"] + " values")


def test_every_message_type_has_a_vector():
    covered = set(v["type"] for v in VECTORS["frames"])
    for sch in P.MESSAGES:
        true(sch.name in covered, sch.name + " vector")


def test_largest_frame_is_max_frame():
    eq(len(bytes.fromhex(FRAMES["info-max-body"]["wire"])), P.MAX_FRAME)


def test_bad_frame_vectors_all_at_once():
    for vector in VECTORS["bad_frames"]:
        results = P.Decoder().feed(bytes.fromhex(vector["wire"]))
        eq(_outcomes(results), vector["expect"], vector["name"])


def test_bad_frame_vectors_byte_by_byte():
    for vector in VECTORS["bad_frames"]:
        decoder = P.Decoder()
        results = []
        for byte in bytes.fromhex(vector["wire"]):
            results.extend(decoder.feed(bytes((byte,))))
        eq(_outcomes(results), vector["expect"], vector["name"])


def test_bad_frames_with_good_crc_keep_type_and_seq():
    results = P.Decoder().feed(bytes.fromhex(_bad("type-unknown")["wire"]))
    eq((results[0].type, results[0].seq, results[0].code), (0x7F, 3, P.E_TYPE))
    results = P.Decoder().feed(bytes.fromhex(_bad("crc-flipped-crc-byte")["wire"]))
    eq((results[0].type, results[0].seq, results[0].code), (None, None, P.E_CRC))


def _bad(name):
    for vector in VECTORS["bad_frames"]:
        if vector["name"] == name:
            return vector
    raise KeyError(name)


def test_unencodable_vectors_raise():
    for vector in VECTORS["unencodable"]:
        raises(
            ValueError,
            P.encode_values,
            vector["type"],
            vector["seq"],
            vector["fields"],
            vector.get("text"),
            vector.get("values"),
        )


def test_encode_checks_field_count_and_text():
    raises(ValueError, P.encode, P.MEASURE, 0, (1,))
    raises(ValueError, P.encode, P.PING, 0, (1,), "no text here")
    raises(ValueError, P.encode, P.PING, 0, ("1",))


def test_batch_readings_are_checked_without_a_loop():
    fields = (0, 1, 0, 4, 0, 0, 0)
    raises(ValueError, P.encode, P.STREAM_BATCH, 0, fields, None, [1, -1, 2])
    raises(ValueError, P.encode, P.STREAM_BATCH, 0, fields, None, [1, 2**32, 2])
    raises(ValueError, P.encode, P.STREAM_BATCH, 0, fields, None, [1, "2", 3])


def test_stuffing_in_place_equals_cobs_of_the_body():
    """encode stuffs its frame in place (viper where the port has it): the same bytes as the
    general COBS of the body, for bodies without zeros, full of them, and the longest."""
    fields = (7, 1, 2, 4, 100, 200, 5)
    cases = [
        (P.STREAM_BATCH, fields, None, [0] * P.BATCH_MAX),
        (P.STREAM_BATCH, fields, None, [0x01010101] * P.BATCH_MAX),
        (P.STREAM_BATCH, (0,) * 7, None, [0, 1, 0x100, 0x10000, 0x1000000, 2**32 - 1]),
        (P.INFO, (1,) * 7, "y" * (P.MAX_PAYLOAD - 10), None),
        (P.ERROR, (1, 2), "", None),
    ]
    for mtype, named, text, values in cases:
        for seq in (0, 0x0101, 0xFFFF):
            body = P.pack_body(mtype, seq, named, text, values)
            want = P.cobs_encode(body) + b"\x00"
            eq(P.encode(mtype, seq, named, text, values), want, P.schema(mtype).name)


def test_decoder_counts_and_recovers_from_garbage():
    decoder = P.Decoder()
    garbage = bytes((i * 37 + 11) % 256 for i in range(2000))
    results = decoder.feed(garbage)
    for item in results:
        true(isinstance(item, (P.Message, P.BadFrame)), "result type")
    results = decoder.feed(b"\x00" + bytes.fromhex(FRAMES["ping"]["wire"]))
    eq(results[-1].name, "PING", "frame after garbage")
    eq(decoder.good + decoder.bad, decoder.good + sum(decoder.bad_kinds.values()), "counts")
    true(decoder.good >= 1, "good counted")


def test_decoder_never_raises_on_odd_inputs():
    decoder = P.Decoder()
    for data in (b"", bytearray(b"\x01\x00"), memoryview(b"\xff" * 600 + b"\x00"), b"\x00" * 50):
        decoder.feed(data)
    eq(decoder.good, 0)


def test_decoder_reset_drops_partial_frame():
    decoder = P.Decoder()
    wire = bytes.fromhex(FRAMES["hello"]["wire"])
    decoder.feed(b"\x03\x07")
    decoder.reset()
    eq(_outcomes(decoder.feed(wire)), ["ok:hello"])


def test_message_accessors():
    msg = P.Decoder().feed(bytes.fromhex(FRAMES["result"]["wire"]))[0]
    eq(msg.value("value"), 32760)
    eq(msg.as_dict()["pattern"], 5)
    info = P.Decoder().feed(bytes.fromhex(FRAMES["info-pico"]["wire"]))[0]
    eq(info.as_dict()["name"], "dualpix Raspberry Pi Pico with RP2040")
    eq(P.Message(P.PING, 1, (2,)), P.Message(P.PING, 1, (2,)))


def test_halves():
    eq(P.half_code("negative"), P.HALF_NEGATIVE)
    eq(P.half_name(P.HALF_FLOOD), "flood")
    eq(P.half_name(P.HALF_NONE), None)


def test_reports_are_padded_and_rejoin():
    wire = bytes.fromhex(FRAMES["info-pico"]["wire"]) + bytes.fromhex(FRAMES["ping"]["wire"])
    reports = P.to_reports(wire)
    for report in reports:
        eq(len(report), P.HID_REPORT_SIZE, "report size")
    eq(len(reports), (len(wire) + 63) // 64)
    results = P.Decoder().feed(b"".join(reports))
    eq(_outcomes(results), ["ok:info-pico", "ok:ping"])


def test_schema_formats_are_unsigned_little_endian():
    for sch in P.MESSAGES:
        eq(sch.format[0], "<", sch.name)
        for char in sch.format[1:]:
            true(char in "BHI", sch.name + " format " + sch.format)
        eq(len(sch.format) - 1, len(sch.fields), sch.name + " field count")
        true(sch.size + P.HEADER_SIZE + P.CRC_SIZE <= P.MAX_BODY, sch.name + " fits")


def test_a_batch_frame_built_in_place_is_what_encode_gives():
    batch = P.BatchFrame()
    for count, whole in ((24, False), (1, True), (32, False), (0, True)):
        batch.count = 0
        values = [(7919 * i * count) % 0x10000000 for i in range(count)]
        for value in values:
            batch.add(value)
        fields = (0xFFFFFF00 + count, 9, P.FLAG_TRIGGERED, 8, 123, 0xFFFFFFFF, (1 << count) - 1)
        batch.head(65535 - count, *fields)
        if whole:
            batch.checksum()
        else:
            batch.checksum(0)
            batch.checksum(1)
        eq(bytes(batch.stuffed()), P.encode(P.STREAM_BATCH, 65535 - count, fields, None, values))
