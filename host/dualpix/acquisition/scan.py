"""The scan engine: show each pattern's two halves, measure each, store as it goes.

Both modes share it: single-pixel scans take one value per frame, transport scans one camera
image per frame.
"""

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dualpix.acquisition.loop import LoopReport, ScanLoop
from dualpix.acquisition.plane_mode import check_plane_mode, projector_mode, reference_reading
from dualpix.acquisition.preview import Preview
from dualpix.acquisition.progress import ProgressBar
from dualpix.display.frame_timing import FrameStats
from dualpix.display.projector import shown_levels
from dualpix.display.spec import open_projector
from dualpix.errors import DualpixError
from dualpix.hardware.cameras import open_camera
from dualpix.hardware.interfaces import ground_truth_of
from dualpix.hardware.sensors import open_sensor
from dualpix.io.acquisition_file import read_header
from dualpix.io.acquisition_writer import AcquisitionWriter, check_free_space, planned_bytes
from dualpix.io.limits import byte_size, memory_budget
from dualpix.io.structured_patterns import load_structured_patterns
from dualpix.patterns import DEFAULT_SHARE, PatternSet, grid_problem
from dualpix.patterns.families import ORDERED


@dataclass(frozen=True)
class ScanPlan:
    """What to measure: pattern grid, how many patterns, and the family and seed they come
    from."""

    grid_shape: tuple[int, int]
    count: int
    seed: int
    validation: int = 0
    """held-out patterns, measured after the scan's, never used to reconstruct"""
    family: str = "bernoulli"
    order: str = "sequency"
    """how ordered Hadamard rows follow each other (``hadamard``, ``hadamard-vd``)"""
    share: float = DEFAULT_SHARE
    """``hadamard-vd``: the part of the rows that are the lowest in order"""

    def __post_init__(self) -> None:
        problem = grid_problem(self.grid_shape)
        if problem is not None:
            raise DualpixError(f"{problem}; choose a smaller --size")
        if self.count < 1:
            raise DualpixError(f"pattern count {self.count} must be at least 1")
        if self.validation < 0:
            raise DualpixError(f"--validation {self.validation} must be 0 or more")
        if not (0 <= self.seed < 2**63):
            raise DualpixError(f"--seed {self.seed} must be a non-negative integer")
        _ = self.patterns  # made now: a family that cannot fill the plan is refused here

    @property
    def patterns(self) -> PatternSet:
        """The scan's rows 0 … count−1."""
        return PatternSet(
            self.family, self.grid_shape, self.count, self.seed, 0, self.order, self.share
        )

    @property
    def held_out(self) -> PatternSet:
        """The held-out rows: Bernoulli rows count … count+validation−1 of the seed, whatever
        the scan's family, so random halves test every family's transport alike."""
        return PatternSet("bernoulli", self.grid_shape, self.validation, self.seed, self.count)

    @classmethod
    def from_ratio(
        cls, grid_shape: tuple[int, int], ratio: float, seed: int, validation: int = 0, **family
    ) -> "ScanPlan":
        """``ratio`` of the grid's pixel count, as the paper counts sampling; ``family``:
        the pattern family's fields (family, order, share)."""
        if not (0.0 < ratio <= 1.0):
            raise DualpixError(f"--ratio {ratio} is impossible; give a fraction in (0, 1]")
        count = round(ratio * grid_shape[0] * grid_shape[1])
        if count < 1:
            raise DualpixError(f"--ratio {ratio} gives no pattern at this size; raise it")
        return cls(grid_shape, count, seed, validation, **family)

    @classmethod
    def of_file(cls, header) -> "ScanPlan":
        """The plan a scan file was made from (its ``Header``), to resume it."""
        patterns = header.pattern_set
        if patterns is None:
            raise DualpixError(
                f"--resume: {header.attrs.get('pattern_kind')!r} patterns were made by another "
                "tool and dualpix cannot make more of them; the file reconstructs as it is"
            )
        return cls(
            header.pattern_shape,
            header.count,
            header.seed,
            header.validation,
            patterns.family,
            patterns.order,
            patterns.share,
        )


@dataclass(frozen=True)
class ScanOptions:
    """How to run a scan, as opposed to what to measure (the plan)."""

    progress: bool = True
    overwrite: bool = False
    """replace an existing ``out``"""
    resume: bool = False
    """go on with the file ``out`` where it stopped"""
    region: tuple[int, int, int, int] | None = None
    """bounds (x, y, width, height in projector pixels) the grid is centred in"""
    repeats: int | None = None
    """readings per half, averaged; None: 1 for a new scan, the file's own when resuming"""
    wait: float | None = None
    """seconds between showing a frame and measuring it (software synchronisation); None: 0 for
    a new scan, the file's own when resuming"""
    preview: int = 0
    """reconstruct the scan so far every this many patterns (0: never)"""
    preview_out: Path | None = None
    """the preview image; default ``out`` with ``.preview.png``"""
    validation_patterns: Path | None = None
    """transport: a folder of images measured as structured held-out frames, after the rest"""

    def __post_init__(self) -> None:
        if self.resume and self.overwrite:
            raise DualpixError("--resume and --overwrite contradict each other; choose one")
        if self.repeats is not None and not (1 <= self.repeats <= 1000):
            raise DualpixError(f"--repeats {self.repeats} must be 1..1000")
        if self.wait is not None and not (0.0 <= self.wait <= 10.0):
            raise DualpixError(f"--wait {self.wait * 1e3:g} ms must be 0..10000 ms")
        if self.preview < 0:
            raise DualpixError(f"--preview {self.preview} must be 0 (off) or a pattern count")


@dataclass(frozen=True)
class ScanSummary:
    path: Path
    measured: int
    validated: int
    seconds: float
    interrupted: bool
    resumed_from: int
    """patterns (scan, then held-out) already measured when this run began"""
    plan: ScanPlan
    loop: LoopReport
    frames: FrameStats
    preview: dict | None = None
    """where the live preview went: its PNG, its window's monitor (None: none), updates"""
    structured: tuple[int, int] = (0, 0)
    """structured validation patterns measured, and planned"""


def scan_single_pixel(
    plan: ScanPlan | None,
    sensor_url: str | None,
    projector_spec: str | None,
    out: str | Path,
    progress: bool = True,
    overwrite: bool = False,
    **options,
) -> ScanSummary:
    """A single-pixel scan: one sensor value per frame (a camera counts as the sum of its
    pixels). With ``resume=True`` a ``None`` plan, URL or projector is taken from the file."""
    options = ScanOptions(progress=progress, overwrite=overwrite, **options)
    return _scan("single-pixel", plan, sensor_url, projector_spec, Path(out), options)


def scan_transport(
    plan: ScanPlan | None,
    camera_url: str | None,
    projector_spec: str | None,
    out: str | Path,
    progress: bool = True,
    overwrite: bool = False,
    **options,
) -> ScanSummary:
    """A full-transport scan: one camera image per frame."""
    options = ScanOptions(progress=progress, overwrite=overwrite, **options)
    return _scan("transport", plan, camera_url, projector_spec, Path(out), options)


_DEVICE = {"single-pixel": "sensor", "transport": "camera"}


@dataclass(frozen=True)
class _Setup:
    """A scan's plan, sensor, projector and region, from the caller or the file it resumes."""

    plan: ScanPlan
    url: str
    projector_spec: str
    region: tuple[int, int, int, int] | None
    """the bounds to place the grid in"""
    stored_region: tuple[int, int, int, int] | None = None
    """where the file being resumed had it: the placement must come out the same"""
    repeats: int = 1
    """readings per half, from the caller or the file resumed"""
    wait: float = 0.0
    """seconds to wait before each reading, from the caller or the file resumed"""
    stored_mode: str | None = None
    """the projector mode of the file being resumed (``frames``, ``bitplanes``)"""
    stored_planes: int | None = None
    """its bitplanes"""
    structured: tuple[list[str], np.ndarray] | None = None
    """a new transport scan's structured validation patterns: names and levels as shown"""


def _setup(mode: str, plan, url, projector_spec, out: Path, options: ScanOptions) -> _Setup:
    """What to scan: as given, or, resuming, as the file says (anything given must agree)."""
    if not options.resume:
        if out.exists() and not options.overwrite:
            raise DualpixError(f"{out} already exists; choose another --out or pass --overwrite")
        if plan is None:
            raise DualpixError("a new scan needs a plan; give --size and --patterns or --ratio")
        if url is None:
            raise DualpixError(f"a new {mode} scan needs --{_DEVICE[mode]} URL")
        if not out.parent.is_dir():
            raise DualpixError(f"cannot create {out}: folder {out.parent} does not exist")
        structured = _structured(mode, plan, options)
        _check_room(plan, out, ())  # the patterns alone, before anything is opened
        return _Setup(
            plan,
            url,
            projector_spec or "offscreen",
            options.region,
            repeats=options.repeats or 1,
            wait=options.wait or 0.0,
            structured=structured,
        )
    if options.validation_patterns is not None:
        raise DualpixError(
            f"--resume: {out} holds its own structured patterns (or none); leave "
            "--validation-patterns out"
        )
    if not out.exists():
        raise DualpixError(f"--resume: {out} does not exist; start the scan without --resume")
    header = read_header(out)
    if header.mode != mode:
        raise DualpixError(f"{out} is a {header.mode} scan; resume it with scan {header.mode}")
    stored = ScanPlan.of_file(header)
    if plan is not None and plan != stored:
        raise DualpixError(
            f"--resume: {out} holds {_describe(stored)}, not {_describe(plan)}; give the same "
            "--size, --patterns, --seed, --validation and pattern family, or leave them out"
        )
    attrs = header.attrs
    region = attrs.get("region")
    region = tuple(int(v) for v in region) if region is not None else None
    return _Setup(
        stored,
        url or _attribute_text(attrs, "sensor", out),
        projector_spec or _attribute_text(attrs, "projector", out),
        options.region or region,
        region,
        repeats=options.repeats or _stored_number(attrs, "repeats", 1),
        wait=options.wait
        if options.wait is not None
        else _stored_number(attrs, "wait_ms", 0) / 1e3,
        stored_mode=_stored_text(attrs, "projector_mode", "frames"),
        stored_planes=int(_stored_number(attrs, "bitplanes", 0)),
    )


def _stored_text(attrs: dict, name: str, default: str) -> str:
    """A text attribute of the resumed file, or ``default`` (files from before it existed)."""
    value = attrs.get(name)
    value = value.decode() if isinstance(value, bytes) else value
    return value if isinstance(value, str) else default


def _structured(mode: str, plan: ScanPlan, options: ScanOptions):
    """The folder's structured patterns, checked and rounded to the levels the projector shows,
    before anything is opened or measured; None without a folder."""
    if options.validation_patterns is None:
        return None
    if mode != "transport":
        raise DualpixError("--validation-patterns needs a transport scan (a camera image each)")
    names, levels = load_structured_patterns(options.validation_patterns, plan.grid_shape)
    return names, shown_levels(levels)


def _stored_number(attrs: dict, name: str, default: float):
    """A number the resumed file records (its own repeats and wait), or ``default``."""
    value = attrs.get(name)
    if isinstance(value, np.ndarray) and value.size == 1:
        value = value.item()
    return value if isinstance(value, (int, float, np.integer, np.floating)) else default


def _describe(plan: ScanPlan) -> str:
    h, w = plan.grid_shape
    family = "" if plan.family == "bernoulli" else f"{plan.family} "
    if plan.family in ORDERED:
        share = f", share {plan.share:g}" if plan.family == "hadamard-vd" else ""
        family = f"{plan.family} ({plan.order}{share}) "
    return f"{plan.count} {family}patterns of {w}x{h}, seed {plan.seed}, {plan.validation} held out"


def _attribute_text(attrs: dict, name: str, out: Path) -> str:
    value = attrs.get(name)
    value = value.decode() if isinstance(value, bytes) else value
    if not isinstance(value, str):
        raise DualpixError(f"--resume: {out} does not record its {name}; give it again")
    return value


def _scan(mode, plan, url, projector_spec, out: Path, options: ScanOptions) -> ScanSummary:
    """Measure the plan, writing the acquisition file ``out`` as it goes.

    Dark and flood readings come first; then each pattern's positive and negative halves,
    then the held-out validation patterns (further rows of the same pattern set), then any
    structured validation patterns, one image each. Ctrl-C stops after the current pattern
    with everything measured so far on disk, and ``resume`` goes on from there. An existing
    file is never replaced unless ``overwrite`` says so: it may hold a scan.
    """
    setup = _setup(mode, plan, url, projector_spec, out, options)
    options = dataclasses.replace(options, repeats=int(setup.repeats), wait=float(setup.wait))
    plan = setup.plan
    started = time.perf_counter()
    with open_projector(setup.projector_spec) as projector:
        placement = projector.place(plan.grid_shape, setup.region)
        if setup.stored_region not in (None, placement.region):
            raise DualpixError(
                f"--resume: {setup.projector_spec} places the grid at {placement.region}, "
                f"not at the file's {setup.stored_region}; resume with the scan's own "
                "--projector and --region"
            )
        opener = open_sensor if mode == "single-pixel" else open_camera
        sensor = opener(setup.url, projector)
        try:
            check_plane_mode(mode, projector, sensor, setup, options)
            if options.resume:
                writer, again = AcquisitionWriter.reopen(out), 0
            else:
                writer, again = _create(
                    mode, plan, setup, placement, projector, sensor, out, options
                )
            with writer, ProgressBar("scan", options.progress) as bar:
                resumed_from = (
                    writer.completed + writer.validation_completed + writer.structured_completed
                )
                preview = _preview(options, out, writer, projector)
                try:
                    loop = ScanLoop(writer, plan.grid_shape, projector, sensor, options, preview)
                    report = loop.run(bar)
                    report.remeasured += again  # the dark and flood frames' too
                finally:
                    if preview is not None:
                        preview.close()
                report.warnings[:0] = writer.repaired
                if preview is not None:
                    report.warnings.extend(preview.warnings)
                writer.flush()
                measured, validated = writer.completed, writer.validation_completed
                structured = (writer.structured_completed, writer.structured_count)
        finally:
            sensor.close()
        frames = projector.timer.stats()
    seconds = time.perf_counter() - started
    return ScanSummary(
        out,
        measured,
        validated,
        seconds,
        report.interrupted,
        resumed_from,
        plan,
        report,
        frames,
        preview.report() if preview is not None else None,
        structured,
    )


def _preview(options: ScanOptions, out: Path, writer, projector) -> Preview | None:
    """The live preview, if asked for; its window keeps off the projector's monitor."""
    if not options.preview:
        return None
    path = options.preview_out or out.with_suffix(".preview.png")
    return Preview(path, options.preview, writer, getattr(projector, "monitor", None))


def _check_room(
    plan: ScanPlan, out: Path, measurement_shape: tuple[int, ...], structured_bytes: int = 0
) -> None:
    """Refuse, before measuring, a plan whose file the disk cannot hold, or whose patterns
    alone (one bit per cell, the least any reconstruction must hold) exceed this machine's
    memory, with the figures; the dense operator of today's solvers takes 32 times that."""
    pixels = plan.grid_shape[0] * plan.grid_shape[1]
    packed = plan.count * ((pixels + 7) // 8)
    needed = planned_bytes(plan.count + plan.validation, pixels, measurement_shape)
    budget = memory_budget()
    memory = (
        f"its patterns alone take {byte_size(packed)} of memory to reconstruct "
        f"({byte_size(4 * plan.count * pixels)} as a dense operator)"
    )
    if packed > budget:
        memory = f"its file takes {byte_size(needed)} on disk and {memory}"
        fits = max(1, budget // ((pixels + 7) // 8))
        raise DualpixError(
            f"{out}: {memory}, more than the {byte_size(budget)} this machine allows; scan at "
            f"most {fits} patterns (--ratio {fits / pixels:.3g}) or a smaller --size"
        )
    check_free_space(out, needed + structured_bytes)


def _create(mode, plan: ScanPlan, setup: _Setup, placement, projector, sensor, out, options):
    """Measure dark and flood, then create the file with everything known before the
    patterns: attributes, all patterns, dark, flood and the simulator's ground truth. Returns
    the writer and how many times the dark and flood frames were shown again."""
    attrs = {
        "sensor": setup.url,
        "projector": setup.projector_spec,
        "projector_mode": projector_mode(projector),
        "bitplanes": projector.bitplanes,
        "region": np.asarray(placement.region, dtype=np.int64),
        "cell": placement.cell,
        "repeats": options.repeats,
        "wait_ms": options.wait * 1e3,
        **{f"sensor_{k}": v for k, v in sensor.describe().items()},
    }
    dark, dark_again = reference_reading(
        projector, sensor, np.zeros(plan.grid_shape, np.uint8), "dark", options
    )
    flood, flood_again = reference_reading(
        projector, sensor, np.ones(plan.grid_shape, np.uint8), "flood", options
    )
    structured = setup.structured
    extra = 0 if structured is None else structured[1].nbytes + 4 * len(structured[0]) * dark.size
    _check_room(plan, out, dark.shape, extra)
    writer = AcquisitionWriter(
        out,
        mode,
        plan.grid_shape,
        plan.seed,
        plan.patterns,
        measurement_shape=dark.shape,
        attrs=attrs,
        validation_patterns=plan.held_out,
        structured=structured,
    )
    writer.write_dataset("dark", dark)
    writer.write_dataset("flood", flood)
    for name, value in ground_truth_of(sensor).items():
        writer.write_dataset(f"ground_truth/{name}", value.astype(np.float32))
    return writer, dark_again + flood_again
