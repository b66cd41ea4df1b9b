"""One file to flash a Pico: the stock MicroPython UF2 with the firmware's files in its
filesystem, so a user copies a single UF2 onto the RPI-RP2 drive instead of installing mpremote.

MicroPython's rp2 port (``_boot.py``) mounts littlefs v2 on ``rp2.Flash()``: on a 2 MiB Pico
that is flash offset 0xA0000 to the end, 352 blocks of 4096 bytes, programmed in 256-byte
pages. The image holds ``main.py``, the ``dualpix_device`` package and optionally ``label.txt``.
The package goes in precompiled by mpy-cross (bytecode ``.mpy`` version 6, what MicroPython
1.22 and later load): the board then compiles nothing at boot, which shortens the time from
USB enumeration to the firmware's first frame to a quarter (docs/performance.md) and spends
no RAM on compiling. The UF2 covers the whole filesystem area, so no block of an older
filesystem on the board survives to confuse littlefs.
"""

import hashlib
import struct
import subprocess
import tempfile
from pathlib import Path

from dualpix.errors import DualpixError

STOCK_IMAGE = Path(__file__).with_name("micropython") / "micropython-v1.26.1-rp2-pico.uf2"
STOCK_SHA256 = "efd128a47dea7681e193bc0803c9a36f17d4774f07a3cdd5d39f03dc159cf7b3"
"""MicroPython v1.26.1, port rp2, board RPI_PICO (micropython/README.md: how it was built)."""

FLASH_BASE = 0x10000000
FS_OFFSET = 0xA0000
FS_BLOCK_SIZE = 4096
FS_BLOCK_COUNT = 352
FS_PROG_SIZE = 256
LITTLEFS_V2_0 = 0x00020000
"""The on-disk version MicroPython 1.26 writes; a newer one it would refuse to mount."""

UF2_BLOCK = 512
UF2_PAYLOAD = 256
UF2_MAGIC_START0 = 0x0A324655
UF2_MAGIC_START1 = 0x9E5D5157
UF2_MAGIC_END = 0x0AB16F30
UF2_FLAG_NOT_MAIN_FLASH = 0x00000001
UF2_FLAG_FAMILY = 0x00002000
RP2040_FAMILY = 0xE48BFF56
_HEADER = struct.Struct("<8I")
LABEL_FILE = "label.txt"
MPY_HEADER = b"M\x06"
MPY_ARCH = "armv6m"
BOARD_MAIN = "main.py"
"""the board's entry point in the dualpix_device package: it goes to the board's root"""


def firmware_files(
    device_dir: Path | None = None, main: Path | None = None, compiled: bool = True
) -> dict[str, bytes]:
    """The files a board needs, by their path on the board: ``main.py`` (the package's own,
    ``BOARD_MAIN``, unless ``main`` is given) and every other ``dualpix_device/*.py`` (never a
    ``__pycache__``), as ``.mpy`` when ``compiled``. The package is the installed one, so a
    pip-installed dualpix builds a board's files as a source checkout does."""
    if device_dir is None:
        import dualpix_device

        device_dir = Path(dualpix_device.__file__).resolve().parent.parent
    package = device_dir / "dualpix_device"
    main = main or package / BOARD_MAIN
    if not main.is_file() or not package.is_dir():
        raise DualpixError(
            f"{main}: not found in the dualpix_device package; reinstall dualpix, or give "
            "the board's main.py with --main"
        )
    files = {"main.py": main.read_bytes()}
    sources = sorted(p for p in package.glob("*.py") if p.name != BOARD_MAIN)
    with tempfile.TemporaryDirectory(prefix="dualpix-mpy-") as scratch:
        for source in sources:
            name = f"dualpix_device/{source.name}"
            if compiled:
                files[name[:-3] + ".mpy"] = compile_mpy(source, name, Path(scratch))
            else:
                files[name] = source.read_bytes()
    return files


def compile_mpy(source: Path, name: str, scratch: Path) -> bytes:
    """``source`` compiled by mpy-cross, checked to be the bytecode version the stock
    MicroPython loads (bytecode only: no native code, so the sub-version does not matter)."""
    try:
        import mpy_cross
    except ImportError:
        raise DualpixError(
            "mpy-cross is not installed: pip install mpy-cross (or give --source for .py files)"
        ) from None
    out = scratch / (source.stem + ".mpy")
    command = [mpy_cross.mpy_cross, f"-march={MPY_ARCH}", "-s", name, "-o", str(out), str(source)]
    mpy_cross.fix_perms()
    result = subprocess.run(command, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        problem = (result.stderr or result.stdout).strip().splitlines()[-1:]
        raise DualpixError(f"mpy-cross cannot compile {source}: {' '.join(problem)}")
    data = out.read_bytes()
    if data[:2] != MPY_HEADER:
        raise DualpixError(
            f"mpy-cross wrote .mpy version {data[1:2].hex() or '?'}, not the 6 that MicroPython "
            "1.26 loads; pip install 'mpy-cross>=1.22'"
        )
    return data


def littlefs_image(files: dict[str, bytes]) -> bytes:
    """A littlefs v2.0 image of the rp2 port's filesystem holding ``files``."""
    try:
        from littlefs import LittleFS, LittleFSError
    except ImportError:
        raise DualpixError("littlefs-python is missing: pip install littlefs-python") from None

    fs = LittleFS(
        block_size=FS_BLOCK_SIZE,
        block_count=FS_BLOCK_COUNT,
        prog_size=FS_PROG_SIZE,
        read_size=32,
        lookahead_size=32,
        disk_version=LITTLEFS_V2_0,
    )
    try:
        for path, data in sorted(files.items()):
            folder = path.rpartition("/")[0]
            if folder:
                fs.makedirs(folder, exist_ok=True)
            with fs.open(path, "wb") as handle:
                handle.write(data)
    except LittleFSError as error:
        size = sum(len(data) for data in files.values())
        raise DualpixError(
            f"the firmware's {len(files)} files ({size} bytes) do not fit the Pico's "
            f"{FS_BLOCK_SIZE * FS_BLOCK_COUNT // 1024} KiB filesystem ({error}); copy fewer files"
        ) from None
    return bytes(fs.context.buffer)


def read_uf2(data: bytes, name: str) -> list[tuple[int, bytes]]:
    """The (flash address, payload) of every main-flash block of a UF2, checked block by
    block: magics, payload size, block numbers, family."""
    if not data or len(data) % UF2_BLOCK:
        raise DualpixError(f"{name}: not a UF2 file (size {len(data)} is not a multiple of 512)")
    count = len(data) // UF2_BLOCK
    blocks = []
    for index in range(count):
        block = data[index * UF2_BLOCK : (index + 1) * UF2_BLOCK]
        start0, start1, flags, address, size, number, total, family = _HEADER.unpack_from(block)
        end = struct.unpack_from("<I", block, UF2_BLOCK - 4)[0]
        problem = None
        if (start0, start1, end) != (UF2_MAGIC_START0, UF2_MAGIC_START1, UF2_MAGIC_END):
            problem = "bad magic numbers"
        elif size > 476:
            problem = f"payload of {size} bytes (at most 476)"
        elif number != index or total != count:
            problem = (
                f"numbered {number} of {total}, but the file holds {count} blocks "
                "(truncated or spliced)"
            )
        elif flags & UF2_FLAG_FAMILY and family != RP2040_FAMILY:
            problem = f"family {family:#x} is not the RP2040's"
        if problem is not None:
            raise DualpixError(f"{name}: UF2 block {index}: {problem}; use an RP2040 UF2 image")
        if not flags & UF2_FLAG_NOT_MAIN_FLASH:
            blocks.append((address, block[32 : 32 + size]))
    return blocks


def write_uf2(blocks: list[tuple[int, bytes]]) -> bytes:
    """UF2 bytes for (flash address, payload) blocks, for the RP2040 family."""
    out = bytearray()
    for number, (address, payload) in enumerate(blocks):
        header = _HEADER.pack(
            UF2_MAGIC_START0,
            UF2_MAGIC_START1,
            UF2_FLAG_FAMILY,
            address,
            len(payload),
            number,
            len(blocks),
            RP2040_FAMILY,
        )
        body = payload.ljust(UF2_BLOCK - 32 - 4, b"\x00")
        out += header + body + struct.pack("<I", UF2_MAGIC_END)
    return bytes(out)


def stock_blocks(path: Path = STOCK_IMAGE) -> list[tuple[int, bytes]]:
    """The stock MicroPython image's blocks, after checking its sha256 and that it stays clear
    of the filesystem."""
    try:
        data = path.read_bytes()
    except OSError as error:
        raise DualpixError(
            f"cannot read the MicroPython image {path}: {error.strerror}; reinstall dualpix"
        ) from None
    if hashlib.sha256(data).hexdigest() != STOCK_SHA256:
        raise DualpixError(
            f"{path}: not the MicroPython v1.26.1 image dualpix was tested with (sha256 "
            "differs); reinstall dualpix"
        )
    blocks = read_uf2(data, str(path))
    if any(address + len(payload) > FLASH_BASE + FS_OFFSET for address, payload in blocks):
        raise DualpixError(f"{path}: the image reaches into the filesystem at {FS_OFFSET:#x}")
    return blocks


def firmware_uf2(files: dict[str, bytes], label: str | None = None) -> bytes:
    """The stock image and a filesystem holding ``files`` (and ``label.txt``) as one UF2."""
    if label is not None:
        if "\n" in label or not label.strip():
            raise DualpixError(f"--label {label!r}: give one line of words, e.g. rig=left")
        files = {**files, LABEL_FILE: label.strip().encode() + b"\n"}
    image = littlefs_image(files)
    fs_start = FLASH_BASE + FS_OFFSET
    pages = [
        (fs_start + at, image[at : at + UF2_PAYLOAD]) for at in range(0, len(image), UF2_PAYLOAD)
    ]
    return write_uf2(stock_blocks() + pages)
