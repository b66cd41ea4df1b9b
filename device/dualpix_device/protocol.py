"""The dualpix wire protocol: the one definition, used by the firmware and imported by the host.

A frame on the wire is ``COBS(body) 0x00``; the body is

    version (1 byte) | type (1 byte) | sequence (uint16 LE) | payload | CRC-16 (big-endian)

with the CRC (CRC-16/CCITT-FALSE) computed over version..payload. COBS removes every zero byte
from the body, so 0x00 marks frame ends and a receiver that joins mid-stream resynchronises at the
next one. Payloads are little-endian ``struct`` formats listed in ``MESSAGES``; INFO and ERROR
end in a UTF-8 text, STREAM_BATCH in its readings (a uint32 each). The module keeps to the
MicroPython subset so the same file runs on the board, under the MicroPython unix port and under
CPython.
"""

import struct

try:  # CPython has a C implementation of this very CRC; MicroPython uses the table below.
    from binascii import crc_hqx as _crc_hqx
except ImportError:
    _crc_hqx = None

try:
    import micropython
except ImportError:
    micropython = None

VERSION = 1
"""Protocol version carried in every frame; a receiver rejects frames of any other version."""

HEADER_FORMAT = "<BBH"
HEADER_SIZE = 4
CRC_SIZE = 2
MAX_BODY = 254
"""Largest body (header + payload + CRC): 254 bytes COBS-encode to at most 255."""
MAX_PAYLOAD = MAX_BODY - HEADER_SIZE - CRC_SIZE
MAX_ENCODED = MAX_BODY + 1
MAX_FRAME = MAX_ENCODED + 1
"""Largest frame on the wire, delimiter included (256 bytes)."""
SEQ_MODULO = 0x10000
HID_REPORT_SIZE = 64
"""HID links carry the byte stream in fixed 64-byte reports padded with 0x00."""

# Message types. Requests go host -> device; each has one answer type (or ERROR).
HELLO = 0x01
INFO = 0x02
CONFIGURE = 0x03
CONFIG = 0x04
MEASURE = 0x05
RESULT = 0x06
STREAM_START = 0x07
STREAM_STOP = 0x08
STREAM_DATA = 0x09
PING = 0x0A
PONG = 0x0B
RESET = 0x0C
ACK = 0x0D
ERROR = 0x0E
BATCH_START = 0x0F
STREAM_BATCH = 0x10

TO_DEVICE = "host->device"
TO_HOST = "device->host"

# Halves of a pattern (MEASURE.half); the names match the host's scan engine.
HALVES = ("positive", "negative", "dark", "flood")
HALF_POSITIVE = 0
HALF_NEGATIVE = 1
HALF_DARK = 2
HALF_FLOOD = 3
HALF_NONE = 0xFF
"""Untagged: stream and trigger measurements, which the host maps to frames itself."""

# CONFIGURE.trigger: what starts a measurement.
TRIGGER_HOST = 0
"""A MEASURE request; the answer is a RESULT."""
TRIGGER_EDGE = 1
"""Each edge on the trigger input after STREAM_START; each gives a STREAM_DATA."""
TRIGGER_STREAM = 2
"""A free-running timer after STREAM_START; each tick gives a STREAM_DATA."""
TRIGGERS = (TRIGGER_HOST, TRIGGER_EDGE, TRIGGER_STREAM)

BATCH_MAX = 32
"""Most readings in one STREAM_BATCH (its ``saturated`` mask has a bit for each)."""

# CONFIGURE.edge: which trigger edges count.
EDGE_RISING = 1
EDGE_FALLING = 2
EDGE_BOTH = 3
EDGES = (EDGE_RISING, EDGE_FALLING, EDGE_BOTH)

# RESULT.flags and STREAM_DATA.flags.
FLAG_SATURATED = 0x01
"""At least one sample reached the ADC's saturation code (full scale, or where the amp clips)."""
FLAG_TRIGGERED = 0x02
"""Started by a trigger edge (STREAM_DATA in edge mode)."""
FLAG_OVERRUN = 0x04
"""Edges or timer ticks were missed before this one; the index shows how many."""
FLAG_UNCONFIGURED = 0x08
"""No CONFIGURE since boot or RESET: defaults in use, so a host that configured knows to redo it."""

# INFO.capabilities.
CAP_TRIGGER = 0x01
CAP_STREAM = 0x02
CAP_WATCHDOG = 0x04

# ERROR.code.
E_CRC = 1
E_FRAMING = 2
E_OVERSIZE = 3
E_VERSION = 4
E_TYPE = 5
E_LENGTH = 6
E_PAYLOAD = 7
E_UNEXPECTED = 8
E_VALUE = 9
E_BUSY = 10
E_MODE = 11
E_UNSUPPORTED = 12
E_INTERNAL = 13

ERRORS = (
    # code, name, meaning
    (E_CRC, "crc", "CRC mismatch"),
    (E_FRAMING, "framing", "COBS framing error or a body shorter than header and CRC"),
    (E_OVERSIZE, "oversize", "more than MAX_ENCODED bytes before a delimiter"),
    (E_VERSION, "version", "unknown protocol version"),
    (E_TYPE, "type", "unknown message type"),
    (E_LENGTH, "length", "payload length wrong for the message type"),
    (E_PAYLOAD, "payload", "text field is not valid UTF-8"),
    (E_UNEXPECTED, "unexpected", "a known message that this end does not accept"),
    (E_VALUE, "value", "a field is out of range"),
    (E_BUSY, "busy", "refused while streaming; send STREAM_STOP first"),
    (E_MODE, "mode", "STREAM_START while the trigger source is the host"),
    (E_UNSUPPORTED, "unsupported", "this board lacks the feature (e.g. no trigger input)"),
    (E_INTERNAL, "internal", "the firmware caught an exception; the text names it"),
)
ERROR_NAMES = {}
for _code, _name, _meaning in ERRORS:
    ERROR_NAMES[_code] = _name

FAILURE_KINDS = ("crc", "framing", "oversize", "version", "type", "length", "payload")
"""What the decoder reports for a bad frame; each is also an ERROR code name."""
ERROR_FOR_KIND = {
    "crc": E_CRC,
    "framing": E_FRAMING,
    "oversize": E_OVERSIZE,
    "version": E_VERSION,
    "type": E_TYPE,
    "length": E_LENGTH,
    "payload": E_PAYLOAD,
}


class Schema:
    """One message type: its number, direction, payload struct format and field names.

    ``text`` names a trailing UTF-8 field that takes the rest of the payload, or is None;
    ``values`` a trailing run of 0..BATCH_MAX uint32 readings instead, or is None.
    """

    def __init__(self, name, mtype, direction, fmt, fields, text=None, values=None):
        self.name = name
        self.type = mtype
        self.direction = direction
        self.format = fmt
        self.fields = fields
        self.text = text
        self.values = values
        self.size = struct.calcsize(fmt)
        self.limits = tuple(_LIMITS[c] for c in fmt[1:])
        self.body_format = HEADER_FORMAT + fmt[1:]
        """Header and fixed payload in one ``struct`` call."""
        self.batch_formats = None
        if values is not None:
            self.batch_formats = tuple(self.body_format + "I" * n for n in range(BATCH_MAX + 1))
            """The body format with n readings, for n = 0..BATCH_MAX."""


_LIMITS = {"B": 0xFF, "H": 0xFFFF, "I": 0xFFFFFFFF}

MESSAGES = (
    Schema("HELLO", HELLO, TO_DEVICE, "<", ()),
    Schema(
        "INFO",
        INFO,
        TO_HOST,
        "<BBBBBBI",
        (
            "fw_major",
            "fw_minor",
            "fw_patch",
            "adc_bits",
            "channels",
            "capabilities",
            "sample_rate",
        ),
        "name",
    ),
    Schema(
        "CONFIGURE",
        CONFIGURE,
        TO_DEVICE,
        "<IIHBB",
        ("integration_us", "settle_us", "samples", "trigger", "edge"),
    ),
    Schema(
        "CONFIG",
        CONFIG,
        TO_HOST,
        "<IIHBB",
        ("integration_us", "settle_us", "samples", "trigger", "edge"),
    ),
    Schema("MEASURE", MEASURE, TO_DEVICE, "<IB", ("pattern", "half")),
    Schema(
        "RESULT",
        RESULT,
        TO_HOST,
        "<IBBIHII",
        ("pattern", "half", "flags", "value", "samples", "t_start_us", "t_end_us"),
    ),
    Schema("STREAM_START", STREAM_START, TO_DEVICE, "<II", ("interval_us", "count")),
    Schema("STREAM_STOP", STREAM_STOP, TO_DEVICE, "<", ()),
    Schema(
        "STREAM_DATA",
        STREAM_DATA,
        TO_HOST,
        "<IBIHII",
        ("index", "flags", "value", "samples", "t_start_us", "t_end_us"),
    ),
    Schema("PING", PING, TO_DEVICE, "<I", ("token",)),
    Schema("PONG", PONG, TO_HOST, "<II", ("token", "time_us")),
    Schema("RESET", RESET, TO_DEVICE, "<", ()),
    Schema("ACK", ACK, TO_HOST, "<B", ("acked",)),
    Schema("ERROR", ERROR, TO_HOST, "<BB", ("code", "about"), "text"),
    Schema("BATCH_START", BATCH_START, TO_DEVICE, "<BB", ("per_batch", "stream")),
    Schema(
        "STREAM_BATCH",
        STREAM_BATCH,
        TO_HOST,
        "<IBBHIII",
        ("first", "stream", "flags", "samples", "t_first_us", "t_last_us", "saturated"),
        values="values",
    ),
)

BY_TYPE = {}
BY_NAME = {}
for _schema in MESSAGES:
    BY_TYPE[_schema.type] = _schema
    BY_NAME[_schema.name] = _schema


def schema(mtype):
    """The Schema for a type number or name; KeyError when there is none."""
    if isinstance(mtype, str):
        return BY_NAME[mtype]
    return BY_TYPE[mtype]


def half_code(name):
    """MEASURE.half for a half's name ("positive", ...)."""
    return HALVES.index(name)


def half_name(code):
    """The half's name for MEASURE.half, or None for HALF_NONE and unknown codes."""
    if 0 <= code < len(HALVES):
        return HALVES[code]
    return None


# CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, xorout 0; check("123456789") 0x29B1.
def _make_table():
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


_CRC_TABLE = _make_table()


def crc16_table(data, crc=0xFFFF):
    """CRC-16/CCITT-FALSE in plain Python, table driven (what the board runs)."""
    table = _CRC_TABLE
    for byte in data:
        crc = ((crc << 8) & 0xFFFF) ^ table[(crc >> 8) ^ byte]
    return crc


_VIPER_SOURCE = """
@micropython.viper
def crc16(data, n: int, crc: int) -> int:
    buf = ptr8(data)
    table = ptr8(CRC_BYTES)
    i = 0
    while i < n:
        at = 2 * (((crc >> 8) ^ int(buf[i])) & 0xFF)
        crc = ((crc << 8) & 0xFFFF) ^ ((int(table[at]) << 8) | int(table[at + 1]))
        i += 1
    return crc

@micropython.viper
def put32(buffer, at: int, value: int):
    buf = ptr8(buffer)
    buf[at] = value
    buf[at + 1] = value >> 8
    buf[at + 2] = value >> 16
    buf[at + 3] = value >> 24

@micropython.viper
def stuff(frame, end: int):
    buf = ptr8(frame)
    code_at = 0
    i = 1
    while i < end:
        if int(buf[i]) == 0:
            buf[code_at] = i - code_at
            code_at = i
        i += 1
    buf[code_at] = end - code_at
"""
"""The CRC and COBS loops as viper (machine code, ~100 times faster than bytecode on a Pico),
compiled by the board itself at import: mpy-cross would need the target's ``-march`` for them,
and CPython has no viper. Ports without a native emitter keep the Python loops."""


def _compile_viper():
    """The viper functions by name, or {} where this interpreter cannot compile them."""
    if micropython is None or _crc_hqx is not None:
        return {}
    table = bytearray()
    for entry in _CRC_TABLE:
        table.append(entry >> 8)
        table.append(entry & 0xFF)
    space = {"CRC_BYTES": table}
    try:
        exec(_VIPER_SOURCE, space)
    except Exception:  # a port built without the native emitter
        return {}
    return space


_VIPER = _compile_viper()
_crc16_viper = _VIPER.get("crc16")
_stuff_viper = _VIPER.get("stuff")


def _put32_struct(buffer, at, value):
    struct.pack_into("<I", buffer, at, value)


_put32 = _VIPER.get("put32", _put32_struct)
"""A uint32 little-endian into a buffer: viper where it compiles (~4 times cheaper than
``pack_into`` on a Pico, once per plane reading)."""


def crc16(data, crc=0xFFFF):
    """CRC-16/CCITT-FALSE of ``data``; pass a previous result as ``crc`` to continue it."""
    if _crc_hqx is not None:
        return _crc_hqx(data, crc)
    if _crc16_viper is not None:
        return _crc16_viper(data, len(data), crc)
    return crc16_table(data, crc)


def cobs_encode(data):
    """Consistent-overhead byte stuffing: the result holds no zero byte (one extra per 254).

    Encodes in place: a code byte goes in front and each zero becomes the distance to the next
    one, found by ``find``, so the loop runs once per block rather than once per byte (several
    times faster under MicroPython, where the board encodes every answer).
    """
    out = bytearray(1)
    out.extend(data)
    n = len(out)
    code_at = 0
    while True:
        zero = out.find(b"\x00", code_at + 1)
        if zero < 0:
            zero = n
        if zero - code_at >= 0xFF and (zero - code_at > 0xFF or zero < n):
            # 254 bytes without a zero: a full block (code 0xFF, no zero implied), then a new one
            zero = code_at + 0xFF
            out = out[:zero] + b"\x00" + out[zero:]
            n += 1
        out[code_at] = zero - code_at
        if zero == n:
            return bytes(out)
        code_at = zero


def cobs_decode(data):
    """Undo ``cobs_encode``; ValueError when ``data`` is not a valid COBS block sequence.

    Decodes in a copy of ``data``: each code byte but the first becomes the zero it stands for
    (or goes, after a full 0xFF block, which implies none), so the loop runs once per block.
    """
    if b"\x00" in data:
        raise ValueError("zero byte inside a frame")
    n = len(data)
    if not n:
        return b""
    out = bytearray(data)
    i = 0
    code = out[0]
    while True:
        end = i + code
        if end >= n:
            if end > n:
                raise ValueError("code byte runs past the frame end")
            return bytes(out[1:])
        if code == 0xFF:  # a full block: the next code byte stands for no zero, and goes
            code = out[end]
            out = out[:end] + out[end + 1 :]  # (a MicroPython bytearray has no del)
            n -= 1
            i = end - 1
        else:
            code = out[end]
            out[end] = 0
            i = end


def _frame_buffer(mtype, seq, fields, text, values):
    """A frame not yet stuffed: a free byte (COBS's first code), header, payload, CRC and a zero
    (the delimiter); ValueError when a value does not fit. One ``struct.pack_into`` writes the
    header, fields, text and readings at once: a per-value loop costs ~0.2 ms a value on a
    Pico, more than a plane lasts. MicroPython's struct does not check ranges, so fields and
    sequence are checked here, readings with one min and max."""
    sch = schema(mtype)
    if not isinstance(seq, int) or seq < 0 or seq >= SEQ_MODULO:
        raise ValueError(f"sequence number {seq!r} is outside 0..65535")
    fields = tuple(fields)
    if len(fields) != len(sch.fields):
        raise ValueError(f"{sch.name} takes {len(sch.fields)} fields, got {len(fields)}")
    for value, limit, name in zip(fields, sch.limits, sch.fields):
        if not isinstance(value, int) or value < 0 or value > limit:
            raise ValueError(f"{sch.name}.{name} = {value!r} is outside 0..{limit}")
    fmt = sch.body_format
    args = (VERSION, sch.type, seq) + fields
    size = HEADER_SIZE + sch.size
    if sch.text is not None:
        raw = (text or "").encode("utf-8")
        if sch.size + len(raw) > MAX_PAYLOAD:
            raise ValueError(f"{sch.name}.{sch.text} is {len(raw)} bytes, too long")
        fmt += str(len(raw)) + "s"
        args += (raw,)
        size += len(raw)
    elif text:
        raise ValueError(f"{sch.name} has no text field")
    if sch.values is not None:
        values = values or ()
        count = len(values)
        if count > BATCH_MAX:
            raise ValueError(f"{sch.name} holds at most {BATCH_MAX} values, got {count}")
        if count:
            try:
                low = min(values)
                high = max(values)
            except TypeError:  # readings of types that do not compare: not all ints
                low = high = None
            if not isinstance(low, int) or low < 0 or not isinstance(high, int) or high > _U32:
                raise ValueError(f"{sch.name} values {low!r}..{high!r} are outside 0..{_U32}")
            fmt = sch.batch_formats[count]
            args += tuple(values)
            size += 4 * count
    elif values:
        raise ValueError(f"{sch.name} has no values")
    frame = bytearray(size + CRC_SIZE + 2)
    try:
        struct.pack_into(fmt, frame, 1, *args)
    except Exception as error:  # a reading that is not an int (min and max were)
        raise ValueError(f"{sch.name}: {error}") from None
    crc = crc16(memoryview(frame)[1 : size + 1])
    frame[size + 1] = crc >> 8
    frame[size + 2] = crc & 0xFF
    return frame


_U32 = 0xFFFFFFFF


def pack_body(mtype, seq, fields=(), text=None, values=None):
    """The unframed body: header, payload and CRC; ValueError when a value does not fit."""
    return bytes(_frame_buffer(mtype, seq, fields, text, values)[1:-1])


def encode(mtype, seq, fields=(), text=None, values=None):
    """One wire frame, delimiter included: ``COBS(body) 0x00``."""
    frame = _frame_buffer(mtype, seq, fields, text, values)
    _stuff(frame, len(frame) - 1)
    return bytes(frame)


def _stuff(frame, end):
    """COBS in place for a body of at most MAX_BODY bytes at ``frame[1:end]`` with ``frame[0]``
    free and ``frame[end]`` zero: each zero, and the free byte, becomes the distance to the next
    zero (no block is longer than 254 bytes, so none needs splitting)."""
    if _stuff_viper is not None:
        _stuff_viper(frame, end)
        return
    code_at = 0
    while code_at < end:
        zero = frame.find(b"\x00", code_at + 1)
        frame[code_at] = zero - code_at
        code_at = zero


class BatchFrame:
    """A STREAM_BATCH frame built in place: each reading packed as it is taken (``add``), then
    sealed in short steps (``head``, ``checksum`` in one or two, ``stuffed``) that a board runs
    between trigger edges, so no step holds it longer than a fraction of a DLP plane. The bytes
    equal ``encode``'s; the fields are not range-checked (the firmware makes them in range: readings
    are sums of clamped codes, ticks are masked), which is what makes it cheap on a Pico."""

    def __init__(self):
        self.buffer = bytearray(_BATCH_VALUES_AT + 4 * BATCH_MAX + CRC_SIZE + 1)
        self.count = 0
        self._crc = 0xFFFF
        self._end = 0

    def add(self, value):
        _put32(self.buffer, _BATCH_VALUES_AT + 4 * self.count, value)
        self.count += 1

    def head(self, seq, first, stream, flags, samples, t_first_us, t_last_us, saturated):
        """Header and fixed fields, once the batch is complete."""
        fields = (first, stream, flags, samples, t_first_us, t_last_us, saturated)
        struct.pack_into(_BATCH_HEAD, self.buffer, 1, VERSION, STREAM_BATCH, seq, *fields)

    def checksum(self, part=None):
        """The CRC: at once, or in two short steps (``part`` 0, then 1)."""
        end = _BATCH_VALUES_AT + 4 * self.count
        middle = (end + 1) // 2
        buffer = self.buffer
        if part == 0:
            self._crc = crc16(memoryview(buffer)[1:middle])
            return
        if part is None:
            self._crc, middle = 0xFFFF, 1
        crc = crc16(memoryview(buffer)[middle:end], self._crc)
        buffer[end] = crc >> 8
        buffer[end + 1] = crc & 0xFF
        buffer[end + 2] = 0
        self._end = end + 2

    def stuffed(self):
        """The wire frame (COBS done in place; valid until the buffer is filled again)."""
        _stuff(self.buffer, self._end)
        return memoryview(self.buffer)[: self._end + 1]


_BATCH_HEAD = HEADER_FORMAT + BY_TYPE[STREAM_BATCH].format[1:]
_BATCH_VALUES_AT = 1 + HEADER_SIZE + BY_TYPE[STREAM_BATCH].size


def encode_values(mtype, seq, named, text=None, values=None):
    """Like ``encode`` with the fields given by name in a dict."""
    sch = schema(mtype)
    return encode(sch.type, seq, tuple(named[name] for name in sch.fields), text, values)


class Message:
    """A good frame: type, sequence number, the payload's fields in schema order, text, and
    values (a tuple for a type that carries them, else None)."""

    def __init__(self, mtype, seq, fields=(), text=None, values=None):
        self.type = mtype
        self.seq = seq
        self.fields = tuple(fields)
        self.text = text
        sch = BY_TYPE.get(mtype)
        if values is None and sch is not None and sch.values is not None:
            values = ()
        self.values = None if values is None else tuple(values)

    @property
    def name(self):
        return BY_TYPE[self.type].name

    def value(self, name):
        """One field by name."""
        return self.fields[BY_TYPE[self.type].fields.index(name)]

    def as_dict(self):
        """The fields by name (the text too, under its field name)."""
        sch = BY_TYPE[self.type]
        out = {}
        for name, value in zip(sch.fields, self.fields):
            out[name] = value
        if sch.text is not None:
            out[sch.text] = self.text
        if sch.values is not None:
            out[sch.values] = self.values
        return out

    def encode(self):
        return encode(self.type, self.seq, self.fields, self.text, self.values)

    def __eq__(self, other):
        return (
            isinstance(other, Message)
            and self.type == other.type
            and self.seq == other.seq
            and self.fields == other.fields
            and self.text == other.text
            and self.values == other.values
        )

    def __repr__(self):
        text = "" if self.text is None else f", text={self.text!r}"
        if self.values is not None:
            text += f", values={self.values!r}"
        return f"Message({self.name}, seq={self.seq}, {self.fields!r}{text})"


class BadFrame:
    """A frame that did not decode: ``kind`` is one of FAILURE_KINDS.

    ``type`` and ``seq`` are set when the CRC was good (the header can be trusted), so the
    receiver can answer the very request; otherwise they are None.
    """

    def __init__(self, kind, detail, raw=b"", mtype=None, seq=None):
        self.kind = kind
        self.detail = detail
        self.raw = raw
        self.type = mtype
        self.seq = seq

    @property
    def code(self):
        """The ERROR code that reports this failure."""
        return ERROR_FOR_KIND[self.kind]

    def __repr__(self):
        return f"BadFrame({self.kind}, {self.detail!r})"


def decode_frame(encoded):
    """Decode one frame without its delimiter into a Message or a BadFrame; never raises."""
    if len(encoded) > MAX_ENCODED:
        return BadFrame("oversize", f"{len(encoded)} bytes", bytes(encoded[:MAX_ENCODED]))
    try:
        body = cobs_decode(encoded)
    except ValueError as error:
        return BadFrame("framing", str(error), bytes(encoded))
    if len(body) < HEADER_SIZE + CRC_SIZE:
        return BadFrame("framing", f"{len(body)}-byte body is too short", bytes(encoded))
    if crc16(body):  # over a good body, its big-endian CRC included, the CRC is 0
        got = (body[-2] << 8) | body[-1]
        want = crc16(body[:-2])
        return BadFrame("crc", f"got {got:04x}, want {want:04x}", bytes(encoded))
    version = body[0]
    if version != VERSION:
        return BadFrame("version", f"version {version}", bytes(encoded))
    mtype = body[1]
    seq = body[2] | (body[3] << 8)
    sch = BY_TYPE.get(mtype)
    if sch is None:
        return BadFrame("type", f"type 0x{mtype:02x}", bytes(encoded), mtype, seq)
    size = len(body) - HEADER_SIZE - CRC_SIZE
    extra = size - sch.size
    if sch.values is not None:
        wrong = extra < 0 or extra % 4 or extra > 4 * BATCH_MAX
    else:
        wrong = extra != 0 and (sch.text is None or extra < 0)
    if wrong:
        return BadFrame(
            "length", f"{sch.name} payload {size}, want {sch.size}", bytes(encoded), mtype, seq
        )
    fields = struct.unpack_from(sch.format, body, HEADER_SIZE)
    if sch.values is not None:
        count = extra // 4
        values = struct.unpack_from("<" + "I" * count, body, HEADER_SIZE + sch.size)
        return Message(mtype, seq, fields, None, values)
    text = None
    if sch.text is not None:
        try:
            text = body[HEADER_SIZE + sch.size : -CRC_SIZE].decode("utf-8")
        except UnicodeError:
            return BadFrame("payload", f"{sch.name} text is not UTF-8", bytes(encoded), mtype, seq)
    return Message(mtype, seq, fields, text)


class Decoder:
    """A streaming frame decoder: fed any bytes, it returns Messages and BadFrames, never raising.

    Memory stays bounded: once more than MAX_ENCODED bytes arrive without a delimiter the frame is
    reported as "oversize" at once and the rest of it, up to the next 0x00, is dropped. Empty
    frames (0x00 0x00) are ignored, so a sender may send a lone 0x00 to flush a receiver.
    """

    def __init__(self):
        self._buf = bytearray()
        self._skipping = False
        self.good = 0
        self.bad = 0
        self.bad_kinds = {}

    def reset(self):
        """Drop a partial frame (after a reconnect)."""
        self._buf = bytearray()
        self._skipping = False

    def feed(self, data):
        """Consume ``data``; return the frames it completed, good and bad, in order."""
        if not isinstance(data, (bytes, bytearray)):
            data = bytes(data)
        out = []
        start = 0
        n = len(data)
        while start < n:
            end = data.find(b"\x00", start)
            if end < 0:
                self._take(data, start, n, out)
                break
            if not self._buf and not self._skipping and 0 < end - start <= MAX_ENCODED:
                self._emit(decode_frame(data[start:end]), out)  # whole: no copy to the buffer
                start = end + 1
                continue
            self._take(data, start, end, out)
            if self._skipping:
                self._skipping = False
            elif self._buf:
                self._emit(decode_frame(self._buf), out)
                self._buf = bytearray()
            start = end + 1
        return out

    def _take(self, data, start, end, out):
        if self._skipping or start == end:
            return
        if len(self._buf) + end - start > MAX_ENCODED:
            self._emit(
                BadFrame("oversize", f"no delimiter within {MAX_ENCODED} bytes", bytes(self._buf)),
                out,
            )
            self._buf = bytearray()
            self._skipping = True
            return
        self._buf.extend(data[start:end])

    def _emit(self, item, out):
        if isinstance(item, BadFrame):
            self.bad += 1
            self.bad_kinds[item.kind] = self.bad_kinds.get(item.kind, 0) + 1
        else:
            self.good += 1
        out.append(item)


def to_reports(data, size=HID_REPORT_SIZE):
    """Split stream bytes into fixed-size HID reports, the last padded with 0x00 delimiters."""
    reports = []
    for start in range(0, len(data), size):
        chunk = bytes(data[start : start + size])
        if len(chunk) < size:
            chunk += bytes(size - len(chunk))
        reports.append(chunk)
    return reports
