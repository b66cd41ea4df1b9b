"""The Pico's commands: ``dualpix firmware uf2`` (one file to flash a board) and the emulated
Pico behind ``dualpix sim serve --board rp2040``."""

import re
from pathlib import Path

from dualpix.errors import DualpixError

HANG_FAULT = re.compile(r"hang@([1-9]\d*)")


def add_firmware_parser(commands) -> None:
    firmware = commands.add_parser(
        "firmware",
        help="the photodiode board's firmware as one UF2 file to flash",
        description="Write a UF2 holding the stock MicroPython v1.26.1 for the Raspberry Pi "
        "Pico and the dualpix firmware in its filesystem: hold BOOTSEL, plug the Pico in and "
        "copy the file onto the RPI-RP2 drive (docs/hardware.md).",
    )
    actions = firmware.add_subparsers(
        dest="firmware_command",
        required=True,
        parser_class=type(firmware),
        metavar="ACTION",
        help="uf2: write the UF2 file",
    )
    uf2 = actions.add_parser("uf2", help="write the UF2 file", description=firmware.description)
    uf2.add_argument("--out", required=True, help="the UF2 to write, e.g. dualpix-pico.uf2")
    uf2.add_argument("--main", type=Path, help='your own main.py (e.g. main(sensor="ads1115"))')
    uf2.add_argument("--label", help="words the board adds to its INFO name, e.g. rig=left")
    uf2.add_argument(
        "--source",
        action="store_true",
        help="put the firmware in as .py files (default: precompiled .mpy, faster to boot)",
    )
    uf2.add_argument("--json", action="store_true", help="one JSON object as the last line")


def write_firmware_uf2(args) -> dict:
    from dualpix.hardware.pico_image import firmware_files, firmware_uf2
    from dualpix.io.atomic import atomic_output, check_output_folder

    out = check_output_folder(args.out)
    if args.main is not None and not args.main.is_file():
        raise DualpixError(f"--main {args.main}: no such file; give the main.py for the board")
    files = firmware_files(main=args.main, compiled=not args.source)
    data = firmware_uf2(files, args.label)
    with atomic_output(out) as temporary:
        temporary.write_bytes(data)
    if not args.json:
        print(f"wrote {out} ({len(data)} bytes): copy it onto the Pico's RPI-RP2 drive")
    return {"out": str(out), "bytes": len(data), "files": sorted(files)}


def add_emulated_pico_options(serve) -> None:
    serve.add_argument(
        "--board",
        choices=("virtual", "rp2040"),
        default="virtual",
        help="virtual (default): the firmware under Python; rp2040: MicroPython on an emulated "
        "RP2040 (needs Node and rp2040js, docs/simulator.md)",
    )
    serve.add_argument("--uf2", type=Path, help="rp2040: boot this UF2 (default: a fresh one)")
    serve.add_argument("--safe-mode", action="store_true", help="rp2040: GP14 held low")


def refuse_emulated_pico_options(args) -> None:
    """The virtual board has no UF2 and no safe-mode pin: say so rather than ignore them."""
    options = (("--uf2", args.uf2), ("--safe-mode", args.safe_mode))
    given = [flag for flag, value in options if value]
    if given:
        raise DualpixError(f"{' and '.join(given)}: for the emulated Pico; add --board rp2040")


def serve_emulated_pico(args) -> dict:
    """An emulated Pico booting ``--uf2``, or a UF2 made now whose label names a fresh virtual
    screen (so the host publishes its frames there) with scale 1: readings stay ADC codes."""
    from dualpix.hardware.pico_image import firmware_files, firmware_uf2, read_uf2
    from dualpix_sim.emulated_pico import board_label, serve_main
    from dualpix_sim.photodiode import SimUrlError
    from dualpix_sim.scenes import SceneError
    from dualpix_sim.screen import new_screen_name

    if args.bits is not None:
        raise DualpixError("--bits is the virtual board's: the RP2040's ADC has 12 bits")
    if args.exposure_us or args.dark_us:
        raise DualpixError(
            "--exposure-us and --dark-us are the virtual board's: the emulated Pico's planes are "
            "lit for their whole period"
        )
    hang = None
    if args.faults:
        match = HANG_FAULT.fullmatch(args.faults)
        if match is None:
            raise DualpixError(
                f"--faults {args.faults!r}: the emulated Pico takes hang@N, N from 1 (its N-th "
                "ADC conversion never ends, so its watchdog resets it)"
            )
        hang = int(match.group(1))
    screen = new_screen_name()
    if args.uf2 is not None:
        try:
            uf2 = args.uf2.read_bytes()
        except OSError as error:
            raise DualpixError(f"--uf2 {args.uf2}: {error.strerror}; give a UF2 file") from None
        read_uf2(uf2, f"--uf2 {args.uf2}")
    else:
        uf2 = firmware_uf2(firmware_files(), label=board_label(screen))
    try:
        serve_main(uf2, args.scene, args.link, args.seed, args.noise, screen, args.safe_mode, hang)
    except (SceneError, SimUrlError) as error:
        raise DualpixError(str(error)) from None
    return {}
