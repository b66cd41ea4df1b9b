"""``dualpix firmware uf2``: the stock MicroPython image and the firmware's littlefs filesystem
in one UF2, read back block by block and mounted; bad inputs are one line. No emulator needed."""

import json
import shutil
from pathlib import Path

import pytest
from littlefs import LittleFS

import dualpix_device
from dualpix.cli.command import main
from dualpix.errors import DualpixError
from dualpix.hardware import pico_image as image

FS_START = image.FLASH_BASE + image.FS_OFFSET
FS_BYTES = image.FS_BLOCK_SIZE * image.FS_BLOCK_COUNT


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    out = tmp_path_factory.mktemp("uf2") / "dualpix-pico.uf2"
    assert main(["firmware", "uf2", "--out", str(out), "--label", "rig=left", "--json"]) == 0
    return out


def _mount(blocks) -> LittleFS:
    flash = bytearray(b"\xff" * FS_BYTES)
    for address, payload in blocks:
        if address >= FS_START:
            flash[address - FS_START : address - FS_START + len(payload)] = payload
    fs = LittleFS(block_size=image.FS_BLOCK_SIZE, block_count=image.FS_BLOCK_COUNT, mount=False)
    fs.context.buffer[:] = flash
    fs.mount()
    return fs


def test_the_uf2_is_the_stock_image_then_the_whole_filesystem(written):
    blocks = image.read_uf2(written.read_bytes(), str(written))
    stock = image.stock_blocks()
    assert blocks[: len(stock)] == stock
    filesystem = blocks[len(stock) :]
    assert [address for address, _ in filesystem] == list(
        range(FS_START, FS_START + FS_BYTES, image.UF2_PAYLOAD)
    )  # every page of the area: no block of an older filesystem survives


def test_its_filesystem_holds_the_compiled_firmware_and_the_label(written):
    fs = _mount(image.read_uf2(written.read_bytes(), str(written)))
    files = image.firmware_files()
    assert sorted(fs.listdir("/")) == ["dualpix_device", "label.txt", "main.py"]
    for path, data in files.items():
        with fs.open(path, "rb") as handle:
            assert handle.read() == data, path
    assert all(name.endswith(".mpy") for name in fs.listdir("dualpix_device"))
    assert "main.mpy" not in fs.listdir("dualpix_device")  # the entry point is the root's
    with fs.open("label.txt", "r") as handle:
        assert handle.read() == "rig=left\n"


def test_an_installed_package_alone_gives_the_boards_files(tmp_path):
    """A wheel installs the dualpix_device package and nothing beside it: the board's main.py
    comes from the package, to the board's root, and not into the board's package."""
    source = Path(dualpix_device.__file__).parent
    site = tmp_path / "site-packages"
    shutil.copytree(source, site / "dualpix_device", ignore=shutil.ignore_patterns("__pycache__"))
    files = image.firmware_files(device_dir=site, compiled=False)
    assert files["main.py"] == (source / "main.py").read_bytes()
    assert b"board_pico import main" in files["main.py"]
    assert "dualpix_device/main.py" not in files
    assert files["dualpix_device/firmware.py"] == (source / "firmware.py").read_bytes()
    (site / "dualpix_device" / "main.py").unlink()
    with pytest.raises(DualpixError, match=r"give the board's main\.py with --main"):
        image.firmware_files(device_dir=site, compiled=False)


def test_the_same_inputs_give_the_same_bytes(written, tmp_path):
    again = tmp_path / "again.uf2"
    assert main(["firmware", "uf2", "--out", str(again), "--label", "rig=left"]) == 0
    assert again.read_bytes() == written.read_bytes()


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (lambda data: data[:-1], "not a UF2 file"),
        (lambda data: b"\x00" + data[1:], "block 0: bad magic numbers"),
        (lambda data: data[:512] + data[1024:], "numbered 0 of 1311, but the file holds 1310"),
    ],
)
def test_a_damaged_uf2_is_refused_in_one_line(damage, message):
    data = damage(image.STOCK_IMAGE.read_bytes())
    with pytest.raises(DualpixError, match=message) as error:
        image.read_uf2(data, "x.uf2")
    assert "\n" not in str(error.value)


def test_a_changed_stock_image_is_refused(tmp_path):
    copy = tmp_path / "stock.uf2"
    data = bytearray(image.STOCK_IMAGE.read_bytes())
    data[100] ^= 1
    copy.write_bytes(data)
    with pytest.raises(DualpixError, match="sha256 differs"):
        image.stock_blocks(copy)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["firmware", "uf2", "--out", "OUT", "--main", "nowhere.py"], "--main nowhere.py: no such"),
        (["firmware", "uf2", "--out", "OUT", "--label", " "], "give one line of words"),
        (["firmware", "uf2", "--out", "missing/x.uf2"], "does not exist"),
        (["sim", "serve", "--board", "rp2040", "--bits", "12"], "the RP2040's ADC has 12 bits"),
        (["sim", "serve", "--board", "rp2040", "--faults", "flip@3"], "takes hang@N"),
        (["sim", "serve", "--board", "rp2040", "--faults", "hang@0"], "N from 1"),
        (["sim", "serve", "--safe-mode"], "--safe-mode: for the emulated Pico"),
    ],
)
def test_bad_options_are_one_line(argv, message, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    argv = [str(tmp_path / "x.uf2") if arg == "OUT" else arg for arg in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not (tmp_path / "x.uf2").exists()


def test_json_report_names_the_file_and_what_is_in_it(tmp_path, capsys):
    out = tmp_path / "f.uf2"
    assert main(["firmware", "uf2", "--out", str(out), "--source", "--json"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["out"] == str(out) and report["bytes"] == out.stat().st_size
    assert "dualpix_device/firmware.py" in report["files"] and "main.py" in report["files"]
