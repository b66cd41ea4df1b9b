"""Messages that lead on: the URL to give, the command that resumes, "m of k", numbers that say
what they are, progress off a terminal, and nothing on stderr that is not a message."""

import io
import itertools
import json
import os
import re
import shlex
import signal
import subprocess
import sys
import threading
import time

import h5py
import pytest

from dualpix.acquisition.progress import DEFAULT_INTERVAL_S, ProgressBar, interval_seconds
from dualpix.cli import command
from dualpix.cli.command import main
from dualpix.errors import DualpixError
from dualpix_sim.board import read_first_line, spawn_command

TIMEOUT_S = 30
SENSOR = "sim://?scene=camera&noise=realistic&seed=3"
PROGRESS = re.compile(
    r"^scan: (\d+)/(\d+) patterns \(\d+ %\), [\d.]+ patterns/s, (.+) left, .+ elapsed; "
    r"dropped 0, saturated 0, suspect 0$"
)


def _dualpix(*argv: str, env=None, **options) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "dualpix", *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, **(env or {})},
        **options,
    )


def _completed(path) -> int:
    try:
        with h5py.File(path, "r", locking=False) as handle:
            return int(handle.attrs["completed"])
    except (OSError, KeyError):
        return 0


def test_sim_serve_says_the_sensor_url_to_give():
    board = subprocess.Popen(spawn_command(), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        port = read_first_line(board.stdout, TIMEOUT_S)
        assert port.startswith("/dev/pts/")  # the first line stays the bare port, for programs
        said = read_first_line(board.stderr, TIMEOUT_S)
        assert f"--sensor serial://{port}" in said and "Ctrl-C" in said
    finally:
        board.terminate()
        board.wait(TIMEOUT_S)
        board.stdout.close()
        board.stderr.close()


def test_ctrl_c_prints_the_command_that_resumes_and_a_partial_scan_says_m_of_k(tmp_path, capsys):
    path = tmp_path / "stopped scan.h5"  # a space: the command must quote it
    plan = ["--size", "8", "--patterns", "300", "--seed", "2", "--wait", "1", "--repeats", "2"]
    child = _dualpix(
        "scan", "single-pixel", "--sensor", f"{SENSOR}&fps=400", *plan, "--out", str(path)
    )
    deadline = time.monotonic() + TIMEOUT_S
    while _completed(path) < 64:
        assert child.poll() is None, child.communicate()
        assert time.monotonic() < deadline, "the scan never wrote its first batch"
        time.sleep(0.02)
    child.send_signal(signal.SIGINT)
    out, err = child.communicate(timeout=TIMEOUT_S)
    assert child.returncode == 130, err
    stopped = int(re.match(r"interrupted: (\d+)/300 patterns", out).group(1))
    resume = out.splitlines()[1]
    quoted = shlex.quote(str(path))
    assert resume == (
        f"resume with: dualpix scan single-pixel --out {quoted} --resume --repeats 2 --wait 1"
    )

    image = tmp_path / "partial.npy"
    assert main(["reconstruct", str(path), "--out", str(image)]) == 0
    out, err = capsys.readouterr()
    assert out.startswith(f"{stopped} of 300 patterns, tv")
    assert f"partial scan ({stopped} of its 300 patterns)" in err
    assert f"single-pixel --out {quoted} --resume --repeats 2 --wait 1 measures the rest" in err

    words = shlex.split(resume.removeprefix("resume with: "))
    assert words[0] == "dualpix" and main([*words[1:], "--json"]) == 0
    assert '"measured": 300' in capsys.readouterr().out


def test_a_finished_scan_says_what_to_run_next_and_stderr_holds_only_messages(tmp_path):
    path = tmp_path / "s.h5"
    child = _dualpix("scan", "single-pixel", "--sensor", SENSOR, "--size", "8", "--patterns",
                     "50", "--out", str(path))  # fmt: skip
    out, err = child.communicate(timeout=TIMEOUT_S)
    assert child.returncode == 0
    assert err == ""  # no empty line before done:, no progress for a run shorter than a line
    assert out.startswith("done: 50/50 patterns")
    assert f"next: dualpix reconstruct {path} --out {tmp_path / 's.png'}" in out


def test_validate_says_what_each_number_is(tmp_path, capsys):
    scan, transport = tmp_path / "scan.h5", tmp_path / "T.npz"
    camera = "camera://sim?scene=card&camera=16x16&interreflection=0"
    argv = ["scan", "transport", "--camera", camera, "--size", "12", "--patterns", "120"]
    assert main([*argv, "--validation", "3", "--out", str(scan), "--quiet"]) == 0
    assert main(["reconstruct", str(scan), "--out", str(transport), "--quiet"]) == 0
    capsys.readouterr()
    assert main(["validate", str(transport), str(scan)]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "3 held-out patterns (measured, never used to reconstruct T)" in out
    assert re.search(
        r"photographs \(positive half less the dark frame\): relative error [\d.e-]+ %, PSNR", out
    )
    assert re.search(
        r"differential images \(positive less negative half, which cancels the dark level and "
        r"ambient light\): relative error [\d.e-]+ %",
        out,
    )


def test_a_camera_that_does_not_open_is_one_line_without_opencv_warnings(tmp_path):
    pytest.importorskip("cv2")
    env = {key: value for key, value in os.environ.items() if key != "OPENCV_LOG_LEVEL"}
    done = subprocess.run(
        [sys.executable, "-m", "dualpix", "scan", "transport", "--camera", "camera://opencv/99",
         "--size", "8", "--patterns", "5", "--out", str(tmp_path / "c.h5")],
        capture_output=True, text=True, env=env, timeout=TIMEOUT_S,
    )  # fmt: skip
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dualpix: error: camera://opencv/99"), lines
    assert "WARN" not in done.stderr


def test_a_scan_off_a_terminal_prints_progress_every_interval(tmp_path):
    """A scaled-down form of "a 20 s scan prints progress at least every 5 s": 4 s at 0.4 s
    (a busy machine may hold the child back a second; silence to the end would be 4 s)."""
    interval = 0.4
    child = _dualpix(
        "scan", "single-pixel", "--sensor", f"{SENSOR}&fps=400", "--size", "8", "--patterns",
        "800", "--out", str(tmp_path / "s.h5"), env={"DUALPIX_PROGRESS_SECONDS": str(interval)},
    )  # fmt: skip
    lines: list[tuple[float, str]] = []

    def read_stderr():
        for line in child.stderr:
            lines.append((time.monotonic(), line.rstrip("\n")))

    reader = threading.Thread(target=read_stderr)
    reader.start()
    out = child.stdout.read()
    child.wait(TIMEOUT_S)
    reader.join(TIMEOUT_S)
    ended = time.monotonic()
    assert child.returncode == 0 and out.startswith("done: 800/800 patterns")
    progress = [(at, PROGRESS.match(text)) for at, text in lines]
    assert all(match for _, match in progress), lines  # nothing else on stderr
    assert len(progress) >= 5, lines
    done = [int(match.group(1)) for _, match in progress]
    assert done == sorted(done) and all(int(m.group(2)) == 800 for _, m in progress)
    times = [at for at, _ in progress] + [ended]
    gaps = [later - earlier for earlier, later in itertools.pairwise(times)]
    assert max(gaps) < interval + 1.0, gaps  # never silent much longer than the interval


def test_quiet_and_json_print_no_progress(tmp_path):
    env = {"DUALPIX_PROGRESS_SECONDS": "0.2"}
    argv = ["scan", "single-pixel", "--sensor", f"{SENSOR}&fps=400", "--size", "8"]
    quiet = _dualpix(
        *argv, "--patterns", "150", "--out", str(tmp_path / "q.h5"), "--quiet", env=env
    )
    as_json = _dualpix(
        *argv, "--patterns", "150", "--out", str(tmp_path / "j.h5"), "--json", env=env
    )
    for child in (quiet, as_json):
        out, err = child.communicate(timeout=TIMEOUT_S)
        assert child.returncode == 0 and "scan:" not in err, err
    assert out.splitlines()[-1].startswith("{")


def test_plain_lines_say_n_of_m_rate_and_time_left():
    stream = io.StringIO()
    with ProgressBar("reconstruct", True, unit="pixels", interval=0.05, stream=stream) as bar:
        time.sleep(0.12)  # no count yet: still a line, so the log shows work going on
        bar(100, 1000)
        time.sleep(0.05)
        bar(300, 1000)
        bar.note("a warning")
        time.sleep(0.12)
    lines = stream.getvalue().splitlines()
    assert lines[0].startswith("reconstruct: working, ")
    assert "dualpix: warning: a warning" in lines
    counted = [line for line in lines if line.startswith("reconstruct: 300/1000 pixels (30 %), ")]
    assert counted and re.search(r"pixels/s, \d+ s left, \d+ s elapsed$", counted[-1]), lines


def test_plain_lines_are_off_when_disabled_and_on_a_terminal_it_is_the_bar():
    stream = io.StringIO()
    with ProgressBar("scan", False, interval=0.02, stream=stream) as bar:
        bar(1, 2)
        time.sleep(0.06)
    assert stream.getvalue() == ""
    assert ProgressBar("scan", True, stream=stream, terminal=True)._lines is None


def test_the_interval_is_a_few_seconds_unless_the_environment_says(monkeypatch):
    assert 1.0 <= DEFAULT_INTERVAL_S <= 5.0
    monkeypatch.delenv("DUALPIX_PROGRESS_SECONDS", raising=False)
    assert interval_seconds() == DEFAULT_INTERVAL_S
    monkeypatch.setenv("DUALPIX_PROGRESS_SECONDS", "60")
    assert interval_seconds() == 60.0
    monkeypatch.setenv("DUALPIX_PROGRESS_SECONDS", "often")
    with pytest.raises(DualpixError, match="seconds between progress lines"):
        interval_seconds()


def test_a_reader_that_leaves_early_ends_the_command_quietly(tmp_path):
    child = _dualpix("demo", "--size", "16", "--out-dir", str(tmp_path), "--json")
    child.stdout.close()  # as `dualpix demo | head -0` does
    _, err = child.communicate(timeout=TIMEOUT_S)
    assert child.returncode == 141 and "Traceback" not in err and "Exception" not in err, err
    assert (tmp_path / "demo-scan.h5").exists()


def test_json_has_no_infinity_where_a_figure_is_not_finite(monkeypatch, capsys):
    """An exact relight has an infinite PSNR: it is reported as null, which any reader takes."""
    report = {"psnr_db": float("inf"), "structured": [{"psnr_db": float("nan")}], "n": 1}
    monkeypatch.setitem(command._COMMANDS, "devices", lambda args: report)
    assert main(["devices", "--json"]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert json.loads(line) == {"psnr_db": None, "structured": [{"psnr_db": None}], "n": 1}
