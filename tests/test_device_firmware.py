"""The firmware really is MicroPython: its tests pass under the unix port and CPython, every file
compiles with mpy-cross, the compiled files pass too, and only board_pico touches ``machine``."""

import ast
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
DEVICE = ROOT / "device"
PACKAGE = DEVICE / "dualpix_device"
RUNNER = DEVICE / "tests" / "run.py"
FIRMWARE_FILES = sorted(PACKAGE.glob("*.py"))
"""the package's modules and the board's main.py, which lives in the package"""
FORBIDDEN = {"__future__", "typing", "dataclasses", "enum", "abc"}
# What the firmware may import: modules every MicroPython port with the features has.
ALLOWED = {"struct", "binascii", "json", "sys", "time", "select", "micropython"}
BOARD_ONLY = {"machine", "usb.device", "usb.device.hid"}
LAST_LINE = re.compile(r"^(\d+) passed, (\d+) failed$")


def _tool(name: str) -> str:
    """An executable from the test extra, next to this Python or on PATH."""
    beside = Path(sys.executable).parent / name
    if beside.exists():
        return str(beside)
    found = shutil.which(name)
    if found is None:
        pytest.fail(f"{name} not found: install the test extra (pip install -e '.[test]')")
    return found


def _interpreters() -> list[tuple[str, str]]:
    return [("cpython", sys.executable), ("micropython", "micropython")]


def _run(interpreter: str, *args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    exe = _tool(interpreter) if interpreter == "micropython" else interpreter
    return subprocess.run(
        [exe, *args], cwd=cwd, capture_output=True, text=True, timeout=120, check=False
    )


def _runner_modules() -> list[str]:
    tree = ast.parse(RUNNER.read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and node.targets[0].id == "MODULES":
            return list(ast.literal_eval(node.value))
    raise AssertionError("run.py has no MODULES")


def _test_count() -> int:
    count = 0
    for name in _runner_modules():
        tree = ast.parse((DEVICE / "tests" / f"{name}.py").read_text())
        count += sum(
            isinstance(n, ast.FunctionDef) and n.name.startswith("test_") for n in tree.body
        )
    return count


def test_runner_lists_every_device_test_module() -> None:
    on_disk = sorted(p.stem for p in (DEVICE / "tests").glob("test_*.py"))
    assert sorted(_runner_modules()) == on_disk


@pytest.mark.parametrize(("label", "interpreter"), _interpreters(), ids=["cpython", "micropython"])
def test_device_tests_pass(label: str, interpreter: str) -> None:
    done = _run(interpreter, "device/tests/run.py")
    lines = done.stdout.strip().splitlines()
    assert done.returncode == 0, done.stdout + done.stderr
    assert lines, done.stderr
    match = LAST_LINE.match(lines[-1])
    assert match, lines[-1]
    assert (int(match[1]), int(match[2])) == (_test_count(), 0)
    assert not any(line.startswith("FAIL") for line in lines)


@pytest.mark.parametrize(("label", "interpreter"), _interpreters(), ids=["cpython", "micropython"])
def test_runner_reports_failures_and_exits_nonzero(
    label: str, interpreter: str, tmp_path: Path
) -> None:
    (tmp_path / "test_sample.py").write_text(
        "def test_good():\n    pass\n\n\ndef test_bad():\n    assert 1 == 2, 'one is not two'\n"
    )
    done = _run(interpreter, str(RUNNER), "-p", str(tmp_path), "test_sample", cwd=tmp_path)
    lines = done.stdout.strip().splitlines()
    assert done.returncode == 1
    assert lines[-1] == "1 passed, 1 failed"
    assert lines[0] == "FAIL test_sample.test_bad: AssertionError: one is not two"


@pytest.mark.parametrize("path", FIRMWARE_FILES, ids=lambda p: p.name)
def test_mpy_cross_compiles(path: Path, tmp_path: Path) -> None:
    out = tmp_path / (path.stem + ".mpy")
    done = subprocess.run(
        [_tool("mpy-cross"), "-o", str(out), str(path)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    assert out.stat().st_size > 0


def test_compiled_firmware_passes_under_micropython(tmp_path: Path) -> None:
    """The .mpy bytecode, not the sources, passes the device tests."""
    package = tmp_path / "dualpix_device"
    package.mkdir()
    for path in sorted(PACKAGE.glob("*.py")):
        subprocess.run(
            [_tool("mpy-cross"), "-o", str(package / (path.stem + ".mpy")), str(path)],
            check=True,
            timeout=60,
        )
    where = _run(
        "micropython",
        "-c",
        f"import sys; sys.path.insert(0, {str(tmp_path)!r}); "
        "import dualpix_device.firmware as f; print(f.__file__)",
    )
    assert where.stdout.strip().endswith("firmware.mpy"), where.stdout + where.stderr
    done = _run("micropython", "device/tests/run.py", "-p", str(tmp_path))
    assert done.returncode == 0, done.stdout + done.stderr
    assert done.stdout.strip().splitlines()[-1] == f"{_test_count()} passed, 0 failed"


def _imports(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            names.add(node.module or "")
    return names


def test_only_board_pico_imports_machine() -> None:
    users = {p.name for p in FIRMWARE_FILES for name in _imports(p) if name in BOARD_ONLY}
    assert users == {"board_pico.py"}


@pytest.mark.parametrize(
    "path",
    [*FIRMWARE_FILES, *sorted((DEVICE / "tests").glob("*.py"))],
    ids=lambda p: p.name,
)
def test_no_forbidden_imports(path: Path) -> None:
    assert not {name.split(".")[0] for name in _imports(path)} & FORBIDDEN


@pytest.mark.parametrize("path", FIRMWARE_FILES, ids=lambda p: p.name)
def test_firmware_imports_only_what_micropython_has(path: Path) -> None:
    for name in _imports(path):
        if name.split(".")[0] == "dualpix_device" or name in BOARD_ONLY:
            continue
        assert name in ALLOWED, f"{path.name} imports {name}"
