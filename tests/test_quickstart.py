"""docs/quickstart.md: the script that makes its pictures still runs (small sizes), and the page
shows the pictures it makes and the commands it runs."""

import re
import subprocess
import sys
from pathlib import Path

from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "docs" / "quickstart_pictures.py"
PAGE = (ROOT / "docs" / "quickstart.md").read_text(encoding="utf-8")
PICTURES = ("demo-figure.png", "align.png", "figure.png")


def test_the_picture_script_runs_the_quickstart_on_the_simulator(tmp_path):
    done = subprocess.run(
        [sys.executable, str(SCRIPT), "--size", "16", "--flashes", "1", "--out-dir", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    for name in PICTURES:
        with Image.open(tmp_path / name) as picture:
            assert picture.format == "PNG" and min(picture.size) >= 100
    transcript = (tmp_path / "transcript.txt").read_text(encoding="utf-8")
    for step in ("dualpix demo", "dualpix sim serve", "dualpix calibrate", "dualpix align",
                 "dualpix scan single-pixel", "dualpix reconstruct scan.h5"):  # fmt: skip
        assert f"$ {step}" in transcript
    assert "virtual board ready: scan with --sensor serial:///dev/pts/" in transcript
    assert re.search(r"done: 102/102 patterns", transcript)
    assert "figure.png (figure)" in transcript


def test_the_page_shows_every_picture_the_script_makes_and_they_are_there():
    for name in PICTURES:
        assert f"(quickstart/{name})" in PAGE
        assert (ROOT / "docs" / "quickstart" / name).is_file()
    assert "docs/quickstart_pictures.py" in PAGE


def test_the_page_gives_the_real_commands():
    """The hardware steps are docs/hardware.md's; the sensor URL is the board's serial port."""
    for command in (
        "mpremote fs cp device/dualpix_device/*.py :dualpix_device/",
        "mpremote fs cp device/dualpix_device/main.py :main.py",
        "dualpix devices",
        "dualpix calibrate --sensor serial:///dev/ttyACM0",
        "dualpix scan single-pixel --sensor 'serial:///dev/ttyACM0?integration_us=16000'",
        "dualpix reconstruct scan.h5 --out image.png",
        "--figure figure.png",
        "dualpix sim serve",
    ):
        assert command in PAGE, command
    hardware = (ROOT / "docs" / "hardware.md").read_text(encoding="utf-8")
    for line in re.findall(r"^mpremote .*$", PAGE, flags=re.MULTILINE):
        assert line in hardware, line
