"""docs/protocol.md and docs/hardware.md agree with the code, in both directions."""

import ast
import json
import re
from pathlib import Path

from dualpix_device import protocol as P

ROOT = Path(__file__).parents[1]
PROTOCOL_DOC = (ROOT / "docs" / "protocol.md").read_text(encoding="utf-8")
HARDWARE_DOC = (ROOT / "docs" / "hardware.md").read_text(encoding="utf-8")
CONSTANT_PREFIXES = ("HALF_", "TRIGGER_", "EDGE_", "FLAG_", "CAP_")
LIMITS = (
    "VERSION",
    "HEADER_SIZE",
    "CRC_SIZE",
    "MAX_BODY",
    "MAX_PAYLOAD",
    "MAX_ENCODED",
    "MAX_FRAME",
    "SEQ_MODULO",
    "HID_REPORT_SIZE",
)


def _rows(text: str, header: str) -> list[list[str]]:
    """The body rows of the markdown table whose header row starts with ``| header |``."""
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if line.startswith(f"| {header} |"):
            rows = []
            for row in lines[i + 2 :]:
                if not row.startswith("|"):
                    break
                rows.append([cell.strip() for cell in row.strip().strip("|").split("|")])
            return rows
    raise AssertionError(f"no table headed {header!r}")


def _all_rows(text: str, header: str) -> list[list[str]]:
    """Rows of every table with this header (the constants are split over several tables)."""
    out = []
    for part in text.split(f"\n| {header} |")[1:]:
        out.extend(_rows(f"| {header} |" + part, header))
    return out


def _fields(cell: str) -> tuple[tuple[str, ...], str | None, str | None]:
    if cell == "(none)":
        return (), None, None
    names = [name.strip() for name in cell.split(",")]
    tails = {"(text)": None, "(uint32s)": None}
    for tail in tails:
        if names[-1].endswith(tail):
            tails[tail] = names.pop()[: -len(tail)].strip()
    return tuple(names), tails["(text)"], tails["(uint32s)"]


def test_message_table_matches_the_schemas_both_ways() -> None:
    rows = _rows(PROTOCOL_DOC, "message")
    documented = {}
    for name, mtype, direction, fmt, fields, _answer in rows:
        documented[name] = (int(mtype, 16), direction, fmt.strip("`"), _fields(fields))
    in_code = {
        s.name: (s.type, s.direction, s.format, (s.fields, s.text, s.values)) for s in P.MESSAGES
    }
    assert documented == in_code


def test_answers_in_the_table_are_real_types() -> None:
    for row in _rows(PROTOCOL_DOC, "message"):
        answer = row[5].split(",")[0].strip()
        if answer and not answer.startswith(("at boot", "device->host")):
            assert answer in P.BY_NAME, answer


def test_error_table_matches_the_code_both_ways() -> None:
    rows = _rows(PROTOCOL_DOC, "code")
    assert [(int(c), n, m) for c, n, m in rows] == [tuple(e) for e in P.ERRORS]
    for code, name, _meaning in P.ERRORS:
        assert getattr(P, "E_" + name.upper()) == code


def test_constant_tables_match_the_code_both_ways() -> None:
    rows = _all_rows(PROTOCOL_DOC, "constant")
    documented = {row[0].strip("`"): int(row[1], 0) for row in rows}
    in_code = {
        name: getattr(P, name)
        for name in dir(P)
        if name.startswith(CONSTANT_PREFIXES) and isinstance(getattr(P, name), int)
    }
    in_code.update({name: getattr(P, name) for name in LIMITS})
    assert documented == in_code


def test_decoding_section_names_every_failure_kind() -> None:
    section = PROTOCOL_DOC.split("## Decoding", 1)[1].split("\n## ", 1)[0]
    items = re.split(r"\n\d\. ", section)[1:]
    kinds = [re.search(r": `(\w+)`", " ".join(item.split()))[1] for item in items]
    assert sorted(kinds) == sorted(P.FAILURE_KINDS)
    assert sorted(P.ERROR_FOR_KIND) == sorted(P.FAILURE_KINDS)


def test_worked_example_is_the_measure_vector() -> None:
    wire = re.search(r"^wire +([0-9A-F ]+)$", PROTOCOL_DOC, flags=re.M)[1].split()
    encoded = P.encode(P.MEASURE, 7, (5, P.HALF_POSITIVE))
    assert bytes.fromhex("".join(wire)) == encoded
    vectors = json.loads((ROOT / "device" / "tests" / "vectors.json").read_text("utf-8"))
    measure = next(v for v in vectors["frames"] if v["name"] == "measure")
    assert measure["wire"] == encoded.hex()


def _board_pins() -> dict[str, int]:
    """The ``*_PIN`` constants of board_pico.py, read without importing it (it needs machine)."""
    tree = ast.parse((ROOT / "device" / "dualpix_device" / "board_pico.py").read_text())
    return {
        node.targets[0].id: node.value.value
        for node in tree.body
        if isinstance(node, ast.Assign)
        and isinstance(node.targets[0], ast.Name)
        and node.targets[0].id.endswith("_PIN")
    }


def test_hardware_doc_wiring_table_matches_board_pico() -> None:
    rows = _rows(HARDWARE_DOC, "board_pico constant")
    documented = {row[0].strip("`"): row[1] for row in rows}
    assert documented == {name: f"GP{gpio}" for name, gpio in _board_pins().items()}
