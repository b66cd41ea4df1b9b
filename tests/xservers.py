"""X servers for the window projector's tests: Xvfb, and Xorg's dummy driver with two outputs."""

import os
import select
import shutil
import subprocess
from contextlib import contextmanager
from pathlib import Path

import pytest

DUMMY_DRIVER = Path("/usr/lib/xorg/modules/drivers/dummy_drv.so")
DUMMY_CONFIG = """
Section "Device"
    Identifier "dummy"
    Driver "dummy"
    VideoRam 64000
EndSection
Section "Monitor"
    Identifier "monitor"
    HorizSync 5.0-1000.0
    VertRefresh 5.0-200.0
EndSection
Section "Screen"
    Identifier "screen"
    Device "dummy"
    Monitor "monitor"
    DefaultDepth 24
    SubSection "Display"
        Depth 24
        Virtual 2048 1024
    EndSubSection
EndSection
"""


@contextmanager
def _server(command: list[str], what: str):
    """Start an X server that writes its display number to a pipe (-displayfd); stop it after."""
    read, write = os.pipe()
    server = subprocess.Popen(
        [*command, "-displayfd", str(write), "-nolisten", "tcp", "-noreset"],
        pass_fds=(write,),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    os.close(write)
    try:
        ready, _, _ = select.select([read], [], [], 20)
        number = os.read(read, 64).decode().strip() if ready else ""
        if not number:
            pytest.skip(f"{what} did not start (exit status {server.poll()})")
        yield f":{number}"
    finally:
        os.close(read)
        server.terminate()
        server.wait(10)


@contextmanager
def xvfb(width: int, height: int):
    if shutil.which("Xvfb") is None:
        pytest.skip("Xvfb is not installed (Debian: apt-get install xvfb; .ci/run installs it)")
    with _server(["Xvfb", "-screen", "0", f"{width}x{height}x24"], "Xvfb") as display:
        yield display


@contextmanager
def dummy_xorg(folder: Path):
    """Xorg on the dummy driver with DUMMY0 at 640x480 and DUMMY1 at 800x600 to its right."""
    if shutil.which("Xorg") is None or not DUMMY_DRIVER.exists():
        pytest.skip(
            "Xorg's dummy driver is not installed (Debian: apt-get install xserver-xorg-video-dummy"
            " x11-xserver-utils; .ci/run installs it)"
        )
    config = folder / "xorg.conf"
    config.write_text(DUMMY_CONFIG)
    (folder / "conf.d").mkdir()
    command = ["Xorg", "-config", str(config), "-configdir", str(folder / "conf.d")]
    command += ["-logfile", str(folder / "xorg.log")]
    with _server(command, "Xorg with the dummy driver") as display:
        for args in (
            ["--output", "DUMMY0", "--mode", "640x480"],
            ["--addmode", "DUMMY1", "800x600"],
            ["--output", "DUMMY1", "--mode", "800x600", "--right-of", "DUMMY0"],
            ["--query"],  # a full probe: glfw's cheap query sees DUMMY1 connected only after it
        ):
            subprocess.run(
                ["xrandr", "-display", display, *args],
                check=True,
                timeout=20,
                stdout=subprocess.DEVNULL,
            )
        yield display
