"""The ``dualpix`` command line: every failure is one line on stderr and a non-zero exit."""

import argparse
import dataclasses
import json
import math
import os
import re
import shlex
import sys
import time
from collections import Counter
from pathlib import Path

from dualpix.cli.pico import (
    add_emulated_pico_options,
    add_firmware_parser,
    refuse_emulated_pico_options,
)
from dualpix.errors import DualpixError


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:
        self.exit(2, f"dualpix: error: {message} (see {self.prog} --help)\n")


def _grid_size(text: str) -> tuple[int, int]:
    """``N`` for an N x N grid or ``WxH``."""
    match = re.fullmatch(r"(\d+)(?:x(\d+))?", text)
    if match is None:
        raise argparse.ArgumentTypeError(f"size {text!r} must be N or WIDTHxHEIGHT, e.g. 128")
    width = int(match.group(1))
    height = int(match.group(2) or width)
    if not (1 <= width <= 4096 and 1 <= height <= 4096):
        raise argparse.ArgumentTypeError(f"size {text!r} must be 1..4096 on each side")
    return height, width


def _add_family_options(parser: argparse.ArgumentParser) -> None:
    """--pattern-family and its parameters; checked by the plan, as a TOML value would be."""
    parser.add_argument(
        "--pattern-family",
        metavar="FAMILY",
        help="bernoulli (default), hadamard, hadamard-scrambled or hadamard-vd "
        "(see docs/scanning.md)",
    )
    parser.add_argument(
        "--order",
        metavar="ORDER",
        help="hadamard, hadamard-vd: sequency (default) or cake-cutting",
    )
    parser.add_argument(
        "--pattern-share",
        type=float,
        metavar="FRACTION",
        help="hadamard-vd: the part of the patterns that are the lowest in order",
    )


def _family(args) -> dict:
    """The plan's pattern-family fields from the options (only those given)."""
    family = args.pattern_family or "bernoulli"
    fields = {"family": family}
    if args.order is not None:
        if family not in ("hadamard", "hadamard-vd"):
            raise DualpixError(
                f"--order orders hadamard and hadamard-vd patterns, not {family}; leave it out"
            )
        fields["order"] = args.order
    if args.pattern_share is not None:
        if family != "hadamard-vd":
            raise DualpixError(f"--pattern-share is for hadamard-vd, not {family}; leave it out")
        fields["share"] = args.pattern_share
    return fields


def _region(text: str) -> tuple[int, int, int, int]:
    """``X,Y,W,H`` in projector pixels: the bounds the pattern grid is centred in."""
    match = re.fullmatch(r"(\d+),(\d+),(\d+),(\d+)", text)
    if match is None or min(int(v) for v in match.groups()[2:]) < 1:
        raise argparse.ArgumentTypeError(
            f"region {text!r} must be X,Y,WIDTH,HEIGHT in projector pixels, e.g. 0,0,1024,768"
        )
    x, y, width, height = (int(v) for v in match.groups())
    return x, y, width, height


DESCRIPTION = """\
dualpix: compressive dual photography. A projector shows random patterns, a single-pixel
sensor or a camera measures the scene under each, and dualpix reconstructs the image seen
from the projector (or the whole light transport). Every failure is one line on stderr and a
non-zero exit status."""

EPILOG = """\
Start with "dualpix demo" (a simulated scan and reconstruction, no hardware), then
docs/quickstart.md (from a projector and a Pico board to a first image). "dualpix COMMAND
--help" describes each command."""

NOISE_HELP = "off (default) or realistic: the simulated photodiode's shot, read and ADC noise"
TIFF16_HELP = (
    "write .tif/.tiff outputs as 16-bit integers scaled like the PNG (for plain image viewers) "
    "instead of the float32 values"
)
IMAGE_OUT_HELP = (
    "image file, by suffix: .png is 8-bit (grey or RGB) for viewing, the 0.5th to 99.5th "
    "percentile of the values mapped to 0..255 and the rest clipped; .tiff and .npy hold the "
    "float32 values themselves, not rescaled (near [0, 1] for the simulator, and may lie "
    "slightly outside it; a real sensor's in its units), which a plain viewer may show black: "
    "see --tiff16. Repeatable"
)
TRANSPORT_FILE_HELP = (
    "light transport from dualpix reconstruct (T.npz; for a colour scan give T.npz and the "
    "files T.R.npz, T.G.npz, T.B.npz are read)"
)


def _build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="dualpix",
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    commands = parser.add_subparsers(
        dest="command",
        required=True,
        parser_class=_Parser,
        metavar="COMMAND",
        title="commands",
        help="one of these; dualpix COMMAND --help gives its options",
    )

    demo = commands.add_parser(
        "demo",
        help="simulated single-pixel scan and reconstruction, with a labelled figure",
        description="Scan a simulated scene through the real offscreen projector path, "
        "reconstruct it, and write the scan, the scene, the reconstruction and a labelled "
        "figure (truth, reconstruction, error map, with solver, ratio, PSNR and times) into "
        "--out-dir. No hardware, no network.",
    )
    demo.add_argument(
        "--scene", default="camera", help="built-in scene (camera, ascent, aero) or image file"
    )
    demo.add_argument(
        "--size", type=_grid_size, default=(128, 128), help="pattern grid N or WxH (default 128)"
    )
    demo.add_argument(
        "--ratio", type=float, default=0.4, help="patterns as a fraction of the pixels (0.4)"
    )
    demo.add_argument("--seed", type=int, default=1, help="pattern set and noise seed (1)")
    _add_family_options(demo)
    demo.add_argument("--noise", choices=("off", "realistic"), default="off", help=NOISE_HELP)
    demo.add_argument(
        "--solver", default="tv", help="tv (default), amp (best, slower), linear, fista, romp, omp"
    )
    demo.add_argument(
        "--out-dir",
        type=Path,
        default=Path("."),
        help="folder for demo-scan.h5, demo-truth.png, demo-reconstruction.png and "
        "demo-figure.png (default: the current folder; an earlier run's files are replaced)",
    )
    demo.add_argument("--json", action="store_true", help="one JSON object as the last line")

    scan = commands.add_parser("scan", help="acquire patterns with a sensor or a camera")
    modes = scan.add_subparsers(
        dest="mode",
        required=True,
        parser_class=_Parser,
        metavar="MODE",
        title="modes",
        help="single-pixel or transport; dualpix scan MODE --help gives its options",
    )
    single = modes.add_parser("single-pixel", help="one sensor value per frame")
    single.add_argument("--sensor", help="sensor URL, e.g. sim://?scene=camera")
    transport = modes.add_parser("transport", help="one camera image per frame")
    transport.add_argument("--camera", help="camera URL, e.g. camera://sim")
    transport.add_argument(
        "--validation-patterns",
        type=Path,
        metavar="DIR",
        help="folder of images (PNG, TIFF, .npy of the grid's size) measured as held-out "
        "frames in grey levels, for dualpix validate",
    )
    for parser_ in (single, transport):
        parser_.add_argument(
            "--projector", help="offscreen[:WxH] or window:MONITOR (default offscreen)"
        )
        parser_.add_argument("--region", type=_region, help="X,Y,W,H: where the grid goes")
        parser_.add_argument("--size", type=_grid_size, help="grid N or WxH")
        amount = parser_.add_mutually_exclusive_group()
        amount.add_argument("--ratio", type=float, help="patterns as a fraction of the pixels")
        amount.add_argument("--patterns", type=int, help="number of patterns")
        parser_.add_argument("--validation", type=int, help="held-out patterns (default 0)")
        parser_.add_argument("--seed", type=int, help="pattern set seed (default 0)")
        _add_family_options(parser_)
        parser_.add_argument("--out", type=Path, required=True, help="acquisition file (.h5)")
        parser_.add_argument("--overwrite", action="store_true", help="replace an existing --out")
        parser_.add_argument(
            "--resume", action="store_true", help="continue --out where it stopped"
        )
        parser_.add_argument("--repeats", type=int, help="readings per half, averaged")
        parser_.add_argument("--wait", type=float, help="ms from showing a frame to measuring")
        parser_.add_argument("--preview", type=int, help="reconstruct every N: window + PNG")
        parser_.add_argument("--preview-out", type=Path, help="preview PNG (OUT.preview.png)")
        parser_.add_argument("--config", type=Path, help="scan settings in TOML; flags win")
        parser_.set_defaults(options_parser=parser_)
        parser_.add_argument(
            "--quiet",
            action="store_true",
            help="no progress (a bar on a terminal, else a line every few seconds on stderr)",
        )
        parser_.add_argument("--json", action="store_true", help="one JSON object, last line")

    rec = commands.add_parser(
        "reconstruct", help="image (single-pixel) or light transport (transport) from a scan"
    )
    rec.add_argument(
        "scan_file",
        type=Path,
        nargs="+",
        help="a scan; single-pixel: several are the channel passes (R G B) of one colour image",
    )
    rec.add_argument(
        "--out",
        type=Path,
        action="append",
        required=True,
        help="single-pixel: an "
        + IMAGE_OUT_HELP.replace(". Repeatable", "; repeatable")
        + ". Transport: one .npz",
    )
    rec.add_argument("--tiff16", action="store_true", help=TIFF16_HELP)
    rec.add_argument(
        "--figure",
        type=Path,
        help="single-pixel: also write a labelled figure (.png, .pdf or .svg): with the "
        "simulator's ground truth, truth, reconstruction and error map; without, the image, "
        "its residuals y - Sx and the flood/dark trace (needs pip install 'dualpix[figures]')",
    )
    rec.add_argument(
        "--solver",
        help="single-pixel: tv (default), amp (best on textured scenes, about 10x tv's time; "
        "Bernoulli or scrambled rows), linear (Hadamard rows: the least-squares image), fista, "
        "romp, omp; transport: romp (default), omp",
    )
    rec.add_argument(
        "--basis",
        help="single-pixel romp/omp/fista: db8 (default), haar, identity; transport: identity "
        "(default, Eq. 8), db8 (Eq. 9), haar, auto (per pixel identity or db8, whichever "
        "predicts its held-back patterns and flood value better; takes about as long as both)",
    )
    rec.add_argument("--level", type=int, help="wavelet levels (default: at least 3)")
    rec.add_argument("--sparsity", type=int, help="nonzeros (default k/5; transport 150)")
    rec.add_argument("--group-cap", type=int, help="ROMP atoms per iteration (transport 15)")
    rec.add_argument("--max-iterations", type=int, help="(transport default 10)")
    rec.add_argument(
        "--tol", type=float, help="single-pixel relative residual (default: the noise level)"
    )
    rec.add_argument("--pool", type=int, help="transport: screening pool per pixel")
    rec.add_argument(
        "--global-light",
        action=argparse.BooleanOptionalAction,
        help="transport: model light that reaches a pixel from many cells (interreflection, "
        "subsurface scattering) as smooth tents beside the sparse cells (default: on; "
        "--no-global-light: sparse rows only, the paper's Eq. 8)",
    )
    rec.add_argument(
        "--global-nodes",
        type=int,
        help="transport: tent nodes per side of the pattern grid (default: up to 14, fewer for "
        "scans of fewer than 980 patterns)",
    )
    rec.add_argument(
        "--workers", type=int, help="transport: solve on a local dask cluster of N processes"
    )
    rec.add_argument(
        "--scheduler", help="transport: solve on the dask cluster at ADDRESS (tcp://host:8786)"
    )
    rec.add_argument(
        "--device", help="transport: cpu (default: every core) or cuda (a GPU, with CuPy)"
    )
    rec.add_argument(
        "--quiet",
        action="store_true",
        help="no progress (a bar on a terminal, else a line every few seconds on stderr)",
    )
    rec.add_argument("--json", action="store_true", help="one JSON object as the last line")

    dual = commands.add_parser("dual", help="dual photograph Tᵀc from a light transport")
    dual.add_argument("transport_file", type=Path, help=TRANSPORT_FILE_HELP)
    dual.add_argument("--out", type=Path, action="append", required=True, help=IMAGE_OUT_HELP)
    dual.add_argument("--tiff16", action="store_true", help=TIFF16_HELP)
    dual.add_argument(
        "--light",
        type=Path,
        help="camera-side light image, one value per camera pixel: its size must match the "
        "camera's (default: every pixel 1, the dual photograph)",
    )
    dual.add_argument("--json", action="store_true", help="one JSON object as the last line")

    relight = commands.add_parser(
        "relight", help="relight with a pattern: T l, or Tᵀ c with --dual"
    )
    relight.add_argument("transport_file", type=Path, help=TRANSPORT_FILE_HELP)
    relight.add_argument(
        "--pattern",
        type=Path,
        required=True,
        help="light pattern image, one value per projector cell: its size must match the "
        "projector grid of the scan (--size, WxH), e.g. 48x48; 8-bit images count 255 as 1. "
        "With --dual it is camera-side light and must match the camera's size",
    )
    relight.add_argument("--out", type=Path, action="append", required=True, help=IMAGE_OUT_HELP)
    relight.add_argument("--tiff16", action="store_true", help=TIFF16_HELP)
    relight.add_argument(
        "--dual", action="store_true", help="relight the dual image: pattern is camera-side"
    )
    relight.add_argument("--json", action="store_true", help="one JSON object as the last line")

    check = commands.add_parser(
        "validate", help="relight held-out patterns, compare with their photographs"
    )
    check.add_argument("transport_file", type=Path, help=TRANSPORT_FILE_HELP)
    check.add_argument(
        "scan_file",
        type=Path,
        help="the transport scan it was reconstructed from, with held-out patterns "
        "(scan transport --validation V)",
    )
    check.add_argument(
        "--figure",
        type=Path,
        help="also write a labelled figure (.png, .pdf or .svg): for a few held-out patterns "
        "the pattern, the photograph, the relit image and their difference, and the dual image "
        "(needs pip install 'dualpix[figures]')",
    )
    check.add_argument("--json", action="store_true", help="one JSON object as the last line")

    align = commands.add_parser("align", help="outline the pattern region on the projector")
    align.add_argument("--projector", default="offscreen", help="offscreen[:WxH], window:MONITOR")
    align.add_argument("--size", type=_grid_size, required=True, help="grid N or WxH")
    align.add_argument("--region", type=_region, help="X,Y,W,H: where the grid goes")
    align.add_argument("--seconds", type=float, help="how long to show it (default: Ctrl-C)")
    align.add_argument("--out", type=Path, help="also save the frame shown as an image")
    align.add_argument("--json", action="store_true", help="one JSON object as the last line")

    calibrate = commands.add_parser("calibrate", help="measure display latency and settle time")
    calibrate.add_argument("--sensor", required=True, help="sensor URL, e.g. serial:///dev/ttyACM0")
    calibrate.add_argument("--projector", default="offscreen", help="offscreen[:WxH], window:M")
    calibrate.add_argument("--size", type=_grid_size, default=(8, 8), help="grid N or WxH")
    calibrate.add_argument("--region", type=_region, help="X,Y,W,H: where the grid goes")
    calibrate.add_argument("--flashes", type=int, default=5, help="black-to-white flashes")
    calibrate.add_argument("--window", type=float, default=500.0, help="ms timed per flash")
    calibrate.add_argument("--json", action="store_true", help="one JSON object as the last line")

    devices = commands.add_parser("devices", help="list serial, HID, monitor, camera devices")
    devices.add_argument("--json", action="store_true", help="one JSON object as the last line")

    sim = commands.add_parser("sim", help="simulated devices")
    sim_commands = sim.add_subparsers(
        dest="sim_command",
        required=True,
        parser_class=_Parser,
        metavar="DEVICE",
        title="devices",
        help="serve: the virtual photodiode board, or an emulated Pico (--board rp2040)",
    )
    serve = sim_commands.add_parser(
        "serve",
        help="virtual board on a pty: prints its port first, serves until killed",
        description="Run the board's real firmware behind a pseudo-terminal: the first line on "
        "stdout is its port (/dev/pts/N); stderr says the sensor URL to give "
        "(serial:///dev/pts/N). Serves until Ctrl-C or SIGTERM.",
    )
    serve.add_argument("--scene", default="camera", help="built-in scene or image file")
    serve.add_argument("--link", help="keep a symlink to the current pty at this path")
    serve.add_argument("--seed", type=int, default=0, help="noise seed, as in sim://?seed=")
    serve.add_argument("--noise", choices=("off", "realistic"), default="off", help=NOISE_HELP)
    serve.add_argument("--bits", type=int, help="ADC bits (default: the noise model's, or 16)")
    serve.add_argument("--faults", help="fault plan, e.g. flip@5,late@9 (docs/links.md)")
    serve.add_argument(
        "--exposure-us",
        type=float,
        default=0.0,
        help="each bit plane's lit time in us, as sim://?exposure_us= (default: the plane "
        "period less the dark time)",
    )
    serve.add_argument(
        "--dark-us", type=float, default=0.0, help="each bit plane's dark time in us (default 0)"
    )
    add_emulated_pico_options(serve)
    serve.set_defaults(json=False)
    add_firmware_parser(commands)
    return parser


def main(argv: list[str] | None = None) -> int:
    # OpenCV logs "[ WARN ]" lines of its own when a camera does not open (before our one-line
    # error) and while devices are probed; it reads this before its first message. A level the
    # user set is kept.
    os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
    args = _build_parser().parse_args(argv)
    try:
        report = _COMMANDS[args.command](args)
        if args.json:
            print(json.dumps(_json_safe(report), allow_nan=False), flush=True)
    except DualpixError as error:
        print(f"dualpix: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("dualpix: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader of our output left (`dualpix ... | head`): what was stored is stored
        # (files are fsynced as they go); point stdout at nothing so the exit flush is silent
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    return 130 if report.get("interrupted") else 0


def _json_safe(value):
    """``value`` with every infinite or NaN float as None: JSON has no Infinity (a perfect
    reconstruction's PSNR), and strict readers refuse Python's extension."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {key: _json_safe(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(item) for item in value]
    return value


def _demo(args) -> dict:
    from dualpix.cli.demo import run_demo

    return run_demo(
        args.scene,
        args.size,
        args.ratio,
        args.seed,
        args.noise,
        args.out_dir,
        args.solver,
        _family(args),
        progress=not args.json,
        text=sys.stderr if args.json else sys.stdout,
    )


def _scan(args) -> dict:
    from dualpix.acquisition.scan import scan_single_pixel, scan_transport
    from dualpix.cli.config import apply_scan_config

    apply_scan_config(args.options_parser, args)
    if args.mode == "single-pixel":
        run, url = scan_single_pixel, args.sensor
    else:
        run, url = scan_transport, args.camera
    summary = run(
        _scan_plan(args),
        url,
        args.projector,
        args.out,
        progress=not (args.quiet or args.json),
        overwrite=args.overwrite,
        resume=args.resume,
        region=args.region,
        repeats=args.repeats,  # None: 1, or the resumed file's own
        wait=None if args.wait is None else args.wait / 1000.0,  # milliseconds given
        preview=args.preview or 0,
        preview_out=args.preview_out,
        validation_patterns=getattr(args, "validation_patterns", None),
    )
    plan = summary.plan
    structured, planned_structured = summary.structured
    state = "interrupted" if summary.interrupted else "done"
    text = sys.stderr if args.json else sys.stdout
    print(
        f"{state}: {summary.measured}/{plan.count} patterns"
        + (f" + {summary.validated}/{plan.validation} held out" if plan.validation else "")
        + (f" + {structured}/{planned_structured} structured" if planned_structured else "")
        + (f" (resumed from {summary.resumed_from})" if args.resume else "")
        + f" in {summary.seconds:.1f} s -> {summary.path}",
        file=text,
    )
    for warning in summary.loop.warnings:
        print(f"dualpix: warning: {warning}", file=sys.stderr)
    unfinished = (
        summary.measured < plan.count
        or summary.validated < plan.validation
        or structured < planned_structured
    )
    if unfinished:
        print(f"resume with: {_resume_command(args, summary)}", file=text)
    else:
        print(f"next: {_reconstruct_command(args.mode, summary.path)}", file=text)
    return {
        "out": str(summary.path),
        "measured": summary.measured,
        "planned": plan.count,
        "pattern_family": plan.family,
        "validation": summary.validated,
        "structured": structured,
        "resumed_from": summary.resumed_from,
        "seconds": round(summary.seconds, 3),
        "interrupted": summary.interrupted,
        "saturated": summary.loop.saturated,
        "suspect": summary.loop.suspect,
        "sync_mismatches": summary.loop.sync_mismatches,
        "remeasured": summary.loop.remeasured,
        "dropped": summary.frames.dropped,
        "frames": summary.frames.as_dict(),
        "warnings": summary.loop.warnings,
        "preview": summary.preview,
    }


def _resume_command(args, summary) -> str:
    """The command that goes on with this scan: the file holds the plan, the sensor or camera
    URL, the projector and the region; what it does not hold (readings per half, the wait,
    the preview) is given again as this run had it, and so is a device URL or projector that
    this run, itself a resume, was given in place of the file's."""
    words = ["dualpix", "scan", args.mode, "--out", str(summary.path), "--resume"]
    device = args.sensor if args.mode == "single-pixel" else args.camera
    if args.resume and device is not None:
        words += ["--sensor" if args.mode == "single-pixel" else "--camera", device]
    if args.resume and args.projector is not None:
        words += ["--projector", args.projector]
    stored_wait, stored_repeats = _stored_timing(summary.path)
    repeats = args.repeats if args.repeats is not None else stored_repeats
    wait = args.wait if args.wait is not None else stored_wait
    words += _timing_options(wait, repeats)
    if args.preview:
        words += ["--preview", str(args.preview)]
    if args.preview_out is not None:
        words += ["--preview-out", str(args.preview_out)]
    if args.quiet:
        words.append("--quiet")
    return shlex.join(words)


def _stored_timing(path: Path) -> tuple[float | None, int | None]:
    """The wait (ms) and readings per half the scan file records, which ``--resume`` does not
    take from it (None where the file has none)."""
    from dualpix.io.acquisition_file import read_header

    try:
        attrs = read_header(path).attrs
    except DualpixError:
        return None, None
    wait, repeats = attrs.get("wait_ms"), attrs.get("repeats")
    try:
        wait = float(wait) if wait is not None else None
        repeats = int(repeats) if repeats is not None else None
    except (TypeError, ValueError):
        return None, None
    return wait, repeats


def _timing_options(wait_ms: float | None, repeats: int | None) -> list[str]:
    """``--repeats N --wait MS`` for what differs from the defaults (1 reading, no wait)."""
    words = []
    if repeats not in (None, 1):
        words += ["--repeats", str(repeats)]
    if wait_ms:
        words += ["--wait", f"{wait_ms:g}"]
    return words


def _reconstruct_command(mode: str, scan: Path) -> str:
    """What to run on a finished scan."""
    if mode == "transport":
        out = scan.with_suffix(".npz")
        return shlex.join(["dualpix", "reconstruct", str(scan), "--out", str(out)])
    words = ["dualpix", "reconstruct", str(scan), "--out", str(scan.with_suffix(".png"))]
    from importlib.util import find_spec

    if find_spec("matplotlib") is not None:
        words += ["--figure", str(scan.with_name(scan.stem + "-figure.png"))]
    return shlex.join(words)


def _scan_plan(args):
    """The plan from --size and --patterns or --ratio; None when resuming without them (the
    file has it)."""
    from dualpix.acquisition.scan import ScanPlan

    given = (
        args.size,
        args.ratio,
        args.patterns,
        args.seed,
        args.validation,
        args.pattern_family,
        args.order,
        args.pattern_share,
    )
    if args.resume and all(value is None for value in given):
        return None
    if args.size is None or (args.ratio is None and args.patterns is None):
        raise DualpixError(
            "a scan needs --size and one of --patterns or --ratio "
            "(with --resume they may be left out: the file has them)"
        )
    seed = 0 if args.seed is None else args.seed
    validation = 0 if args.validation is None else args.validation
    family = _family(args)
    if args.ratio is not None:
        return ScanPlan.from_ratio(args.size, args.ratio, seed, validation, **family)
    return ScanPlan(args.size, args.patterns, seed, validation, **family)


def _reconstruct(args) -> dict:
    started = time.perf_counter()
    from dualpix.io.acquisition_file import read_acquisition

    _writable(args.out)
    if args.figure is not None:
        from dualpix.cli.figures import check_figure

        check_figure(args.figure)
    acquisitions = [read_acquisition(path) for path in args.scan_file]
    for acquisition in acquisitions:
        if acquisition.pattern_note is not None:
            print(
                f"dualpix: warning: {acquisition.path}: {acquisition.pattern_note}", file=sys.stderr
            )
    if any(acquisition.mode == "transport" for acquisition in acquisitions):
        if len(acquisitions) > 1:
            raise DualpixError("a transport reconstruction takes one scan file")
        if args.figure is not None:
            raise DualpixError(
                "--figure draws single-pixel reconstructions; for a transport, reconstruct "
                "it, then run dualpix validate T.npz SCAN --figure FIGURE.png"
            )
        if args.tiff16:
            raise DualpixError("--tiff16 applies to image outputs; a transport writes one .npz")
        report = _reconstruct_transport(args, acquisitions[0])
    else:
        report = _reconstruct_image(args, acquisitions)
    report["seconds"] = round(time.perf_counter() - started, 3)
    summary, partial = report.pop("summary"), report.pop("partial")
    if not args.json:
        outs = ", ".join(
            report["out"] + ([f"{report['figure']} (figure)"] if report.get("figure") else [])
        )
        print(f"{summary}: {report['seconds']:.2f} s -> {outs}")
    for line in partial:
        print(line, file=sys.stderr)
    return report


def _used_of(used: int, acquisitions) -> tuple[str, list[str]]:
    """``200 of 512 patterns``, and for a scan that stopped early a note that says how to
    measure the rest."""
    planned = min(acquisition.count for acquisition in acquisitions)
    notes = []
    for acquisition in acquisitions:
        if acquisition.completed < acquisition.count:
            words = ["dualpix", "scan", acquisition.mode, "--out", str(acquisition.path)]
            words += ["--resume", *_timing_options(*_stored_timing(acquisition.path))]
            command = shlex.join(words)
            notes.append(
                f"dualpix: note: {acquisition.path} is a partial scan ({acquisition.completed} "
                f"of its {acquisition.count} patterns); {command} measures the rest"
            )
    return f"{used} of {planned} patterns", notes


def _reconstruct_image(args, acquisitions) -> dict:
    from dualpix.io.images import IMAGE_SUFFIXES
    from dualpix.reconstruction.single_pixel import (
        WAVELET_SOLVERS,
        SinglePixelSettings,
        reconstruct_single_pixel,
    )

    for out in args.out:
        if out.suffix.lower() not in IMAGE_SUFFIXES:
            raise DualpixError(
                f"--out {out}: unknown image type; use one of {', '.join(IMAGE_SUFFIXES)}"
            )
    _tiff16_has_a_tiff(args)
    transport_only = ("pool", "workers", "scheduler", "device", "global_light", "global_nodes")
    if any(getattr(args, name) is not None for name in transport_only):
        raise DualpixError(
            "--pool, --workers, --scheduler, --device, --global-light and --global-nodes apply "
            "to transport scans only"
        )
    settings = SinglePixelSettings(
        solver=args.solver or "tv",
        basis=args.basis,
        level=args.level,
        sparsity=args.sparsity,
        group_cap=args.group_cap,
        max_iterations=args.max_iterations,
        tol=args.tol,
    )
    from dualpix.acquisition.progress import ProgressBar

    started = time.perf_counter()
    with ProgressBar(f"reconstruct ({settings.solver})", not (args.quiet or args.json)):
        result = reconstruct_single_pixel(acquisitions, settings)
    seconds = time.perf_counter() - started
    _save_all(args.out, result.image, args.tiff16)
    method = settings.solver
    if result.sparsity is not None:
        method = f"{result.sparsity} terms, {method}"
    if settings.solver in WAVELET_SOLVERS:
        method = f"{method}/{settings.wavelet}"
    used, partial = _used_of(result.patterns_used, acquisitions)
    report = {
        "summary": f"{used}, {method}",
        "partial": partial,
        "solver": settings.solver,
        "out": [str(o) for o in args.out],
        "patterns": result.patterns_used,
        "planned": min(acquisition.count for acquisition in acquisitions),
        "sparsity": result.sparsity,
        "iterations": result.iterations,
        "stopped": result.stopped,
    }
    if args.figure is not None:
        report["figure"] = str(args.figure)
        quality = _image_figure(args.figure, acquisitions, result, method, used, seconds)
        if quality is not None:
            report["psnr_db"] = quality  # against the simulator's ground truth
    return report


def _image_figure(path: Path, acquisitions, result, method: str, used: str, seconds: float):
    """The figure of a single-pixel reconstruction; the PSNR where the scan has ground truth."""
    from dualpix.cli.figures import scan_figure, truth_figure

    shape = acquisitions[0].pattern_shape
    names = ", ".join(str(acquisition.path) for acquisition in acquisitions)
    title = f"dualpix reconstruct {names}: {shape[1]}x{shape[0]}"
    ratio = result.patterns_used / (shape[0] * shape[1])
    lines = [
        f"solver {method}, {used}: ratio {ratio:.2f} (patterns / pixels); "
        f"reconstruction {seconds:.2f} s"
    ]
    truth = _ground_truth(acquisitions)
    if truth is not None and truth.shape == result.image.shape:
        return round(truth_figure(path, truth, result.image, title, lines), 3)
    scan_figure(path, acquisitions, result.image, title, lines)
    return None


def _ground_truth(acquisitions):
    """The simulator's ground truth image of every scan (stacked as channels), or None where
    any scan lacks a usable one (a real sensor's)."""
    import h5py
    import numpy as np

    planes = []
    for acquisition in acquisitions:
        try:
            with h5py.File(acquisition.path, "r", locking=False) as handle:
                dataset = handle.get("ground_truth/image", getlink=False)
                if not isinstance(dataset, h5py.Dataset) or dataset.dtype.kind != "f":
                    return None
                if tuple(dataset.shape) != tuple(acquisition.pattern_shape):
                    return None
                plane = np.asarray(dataset[()], np.float32)
        except (OSError, KeyError, ValueError, TypeError):
            return None
        if not np.all(np.isfinite(plane)):
            return None
        planes.append(plane)
    return planes[0] if len(planes) == 1 else np.stack(planes, axis=-1)


def _tiff16_has_a_tiff(args) -> None:
    if args.tiff16 and not any(out.suffix.lower() in (".tif", ".tiff") for out in args.out):
        raise DualpixError("--tiff16 applies to .tif/.tiff outputs; add --out NAME.tiff")


def _reconstruct_transport(args, acquisition) -> dict:
    from dualpix.reconstruction.transport.light_transport import save_transports
    from dualpix.reconstruction.transport.reconstruct import TransportSettings, transport_from_scan

    if len(args.out) != 1 or args.out[0].suffix.lower() != ".npz":
        raise DualpixError("a transport scan reconstructs to one --out FILE.npz")
    if args.level is not None or args.tol is not None:
        raise DualpixError("--level and --tol apply to single-pixel scans only")
    flags = (
        "solver",
        "basis",
        "sparsity",
        "group_cap",
        "max_iterations",
        "pool",
        "workers",
        "global_light",
        "global_nodes",
    )
    setting_of = {flag: flag for flag in (*flags, "scheduler")} | {"device": "array_device"}
    given = {
        setting: getattr(args, flag)
        for flag, setting in setting_of.items()
        if getattr(args, flag) is not None
    }
    settings = TransportSettings(**given)
    from dualpix.acquisition.progress import ProgressBar

    with ProgressBar("reconstruct", not (args.quiet or args.json)) as progress:
        transports = transport_from_scan(acquisition, settings, progress)
    paths = save_transports(args.out[0], transports)
    nonzeros = sum(t.matrix.nnz for t in transports)
    pixels: Counter[str] = Counter()  # summed over channels
    for transport in transports:
        pixels.update(transport.pixels_per_basis())
    shares = ", ".join(f"{name} {count}" for name, count in pixels.items())
    with_global = sum(transport.global_pixels() for transport in transports)
    used, partial = _used_of(acquisition.completed, [acquisition])
    return {
        "summary": f"{used}, {len(transports)} channel(s), "
        f"{nonzeros} nonzeros, {settings.solver}/{settings.basis}"
        + (f" (pixels: {shares})" if len(pixels) > 1 else "")
        + (f", global light in {with_global} pixels" if settings.global_light else ""),
        "partial": partial,
        "out": [str(p) for p in paths],
        "patterns": acquisition.completed,
        "planned": acquisition.count,
        "nonzeros": nonzeros,
        "pixels_per_basis": dict(pixels),
        "global_pixels": with_global,
    }


def _dual(args) -> dict:
    from dualpix.io.images import load_image
    from dualpix.reconstruction.transport.light_transport import load_transports, stack_channels

    _writable(args.out)
    _tiff16_has_a_tiff(args)
    transports = load_transports(args.transport_file)
    light = None if args.light is None else _grey(load_image(args.light))
    image = stack_channels([t.dual(light) for t in transports])
    return _write_images(args.out, image, "dual image", args.tiff16)


def _relight(args) -> dict:
    from dualpix.io.images import load_image
    from dualpix.reconstruction.transport.light_transport import load_transports, stack_channels

    _writable(args.out)
    _tiff16_has_a_tiff(args)
    transports = load_transports(args.transport_file)
    pattern = _grey(load_image(args.pattern))
    if args.dual:
        image = stack_channels([t.dual(pattern) for t in transports])
    else:
        image = stack_channels([t.relight(pattern) for t in transports])
    return _write_images(args.out, image, "relit image", args.tiff16)


def _validate(args) -> dict:
    from dualpix.io.acquisition_file import read_acquisition
    from dualpix.reconstruction.transport.light_transport import load_transports
    from dualpix.reconstruction.transport.validation import validate

    if args.figure is not None:
        from dualpix.cli.figures import check_figure

        check_figure(args.figure)
    transports = load_transports(args.transport_file)
    acquisition = read_acquisition(args.scan_file)
    if args.figure is not None and acquisition.validation is None:
        raise DualpixError(
            f"{args.scan_file}: --figure shows held-out random patterns and this scan has none "
            "(scan transport --validation V); leave --figure out"
        )
    report = validate(transports, acquisition)
    lines = []
    if report.patterns:
        relative = _percent(report.relative_error)
        differential = _percent(report.differential_error)
        lines += [
            f"{report.patterns} held-out patterns (measured, never used to reconstruct T), "
            "relit with T and compared with what the camera took:",
            f"  photographs (positive half less the dark frame): relative error {relative}, "
            f"PSNR {report.psnr_db:.2f} dB (peak: the brightest photographed value)",
            "  differential images (positive less negative half, which cancels the dark "
            f"level and ambient light): relative error {differential}",
        ]
    if report.structured:
        lines.append(
            f"{len(report.structured)} structured patterns (grey levels, held out), relit and "
            "compared with their photographs less the dark frame:"
        )
        lines += [f"  {_pattern_error(error)}" for error in report.structured]
    if report.flood is not None:
        lines.append(f"{_pattern_error(report.flood)} (T 1 against the flood frame less dark)")
    result = {
        "patterns": report.patterns,
        "relative_error": report.relative_error,
        "psnr_db": report.psnr_db,
        "differential_error": report.differential_error,
        "structured": [dataclasses.asdict(error) for error in report.structured],
        "flood_error": report.flood.relative_error if report.flood else None,
    }
    if args.figure is not None:
        from dualpix.cli.figures import validation_figure

        shown = validation_figure(
            args.figure,
            transports,
            acquisition,
            f"dualpix validate {args.transport_file} {args.scan_file}",
            [
                f"{report.patterns} held-out patterns: photographs' relative error {relative}, "
                f"PSNR {report.psnr_db:.2f} dB; differential images' (y₊ − y₋) relative error "
                f"{differential}"
            ],
        )
        lines.append(f"figure of {shown} held-out pattern(s) -> {args.figure}")
        result["figure"] = str(args.figure)
    if not args.json:
        print("\n".join(lines))
    return result


def _pattern_error(error) -> str:
    """``NAME: relative error 1.23 %, PSNR 40.00 dB``, or why there are no figures."""
    if error.relative_error is None:
        return f"{error.name}: the photograph is black (nothing above the dark frame)"
    return (
        f"{error.name}: relative error {_percent(error.relative_error)}, "
        f"PSNR {error.psnr_db:.2f} dB"
    )


def _percent(fraction: float) -> str:
    """``3.48 %`` (two decimals: a share below 0.005 % reads 0.00 %; --json has it whole)."""
    return f"{100 * fraction:.2f} %"


def _writable(outs: list[Path]) -> None:
    """Every output's folder exists and is writable: checked before any long computation."""
    from dualpix.io.atomic import check_output_folder

    for out in outs:
        check_output_folder(out)


def _grey(image):
    """Light patterns are intensities: a colour image counts by its mean over channels."""
    return image.mean(axis=-1) if image.ndim == 3 else image


def _save_all(outs: list[Path], image, tiff16: bool) -> None:
    """``image`` to every ``--out``, each in the format its suffix names."""
    from dualpix.io.images import save_image

    for out in outs:
        save_image(out, image, tiff16=tiff16)


def _write_images(outs: list[Path], image, what: str, tiff16: bool = False) -> dict:
    _save_all(outs, image, tiff16)
    print(f"{what} {image.shape[1]}x{image.shape[0]} -> {', '.join(str(o) for o in outs)}")
    return {"out": [str(o) for o in outs], "shape": list(image.shape)}


def _align(args) -> dict:
    from dualpix.acquisition.align import run_align

    report = run_align(args.projector, args.size, args.region, args.seconds, args.out)
    x, y, width, height = report["region"]
    print(
        f"region {width}x{height}+{x}+{y} of {report['frame'][0]}x{report['frame'][1]}, "
        f"{report['cell']} projector pixels per pattern pixel",
        file=sys.stderr if args.json else sys.stdout,
    )
    return report


def _calibrate(args) -> dict:
    from dualpix.acquisition.calibrate import calibrate

    result = calibrate(
        args.sensor, args.projector, args.size, args.region, args.flashes, args.window
    )
    print(
        f"latency {result.latency_ms:.1f} ms, settle {result.settle_ms:.1f} ms over "
        f"{result.flashes} flashes: scan with --wait {result.wait_ms:g}",
        file=sys.stderr if args.json else sys.stdout,
    )
    return result.as_dict()


def _devices(args) -> dict:
    from dualpix.display.gl import list_monitors
    from dualpix.hardware.discovery import format_devices, list_devices

    found = list_devices(list_monitors)
    if not args.json:
        print(format_devices(found))
    return found


def _sim(args) -> dict:
    if args.board == "rp2040":
        from dualpix.cli.pico import serve_emulated_pico

        return serve_emulated_pico(args)
    refuse_emulated_pico_options(args)
    from dualpix_sim.board import serve_with
    from dualpix_sim.faults import FaultSpecError
    from dualpix_sim.photodiode import SimUrlError
    from dualpix_sim.scenes import SceneError

    try:
        serve_with(args)
    except (SceneError, SimUrlError, FaultSpecError) as error:
        raise DualpixError(str(error)) from None
    return {}


def _firmware(args) -> dict:
    from dualpix.cli.pico import write_firmware_uf2

    return write_firmware_uf2(args)


_COMMANDS = {
    "sim": _sim,
    "firmware": _firmware,
    "align": _align,
    "devices": _devices,
    "calibrate": _calibrate,
    "demo": _demo,
    "scan": _scan,
    "reconstruct": _reconstruct,
    "dual": _dual,
    "relight": _relight,
    "validate": _validate,
}
