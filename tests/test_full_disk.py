"""A full disk, a failing disk or a vanished folder never costs a counted pattern.

The full-disk tests run on a real, small tmpfs (mounted here, so they need root: .ci/run is
root); the failing disk is an fsync that reports EIO, the one failure a test cannot make real.
"""

import errno
import os
import re
import shutil

import h5py
import numpy as np
import pytest
from tmpfs import mounted_tmpfs

from dualpix.acquisition import scan as scan_module
from dualpix.cli.command import main
from dualpix.errors import DualpixError
from dualpix.io.acquisition_file import read_acquisition
from dualpix.io.acquisition_writer import AcquisitionWriter
from dualpix.patterns import PatternSet

SENSOR = "sim://?scene=camera&noise=realistic&seed=3"
PLAN = ["--size", "8", "--patterns", "300", "--validation", "10", "--seed", "2"]


def _fill(folder) -> None:
    """Another program takes every byte left on the disk."""
    with open(folder / "other-program.bin", "wb") as hog:
        try:
            while True:
                hog.write(b"\0" * (1 << 16))
                hog.flush()
        except OSError as error:
            assert error.errno == errno.ENOSPC


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    path = tmp_path_factory.mktemp("reference") / "whole.h5"
    argv = ["scan", "single-pixel", "--sensor", SENSOR, *PLAN, "--out", str(path), "--quiet"]
    assert main(argv) == 0
    return path


def _same(path, reference) -> None:
    with h5py.File(path, "r") as got, h5py.File(reference, "r") as want:
        for name in ("patterns", "positive", "negative", "validation/positive", "dark"):
            np.testing.assert_array_equal(got[name][()], want[name][()], err_msg=name)
        assert got.attrs["completed"] == 300 and got["validation"].attrs["completed"] == 10


def _scan(out, *extra) -> list[str]:
    return ["scan", "single-pixel", "--sensor", SENSOR, *PLAN, "--out", str(out), *extra]


def test_a_scan_that_cannot_fit_is_refused_before_it_starts(tmp_path, capsys):
    with mounted_tmpfs(tmp_path / "small", "64k") as disk:
        assert main(_scan(disk / "scan.h5", "--quiet")) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "Traceback" not in err
        assert re.search(r"this scan needs \d+\.\d KiB on disk and .* has \d+\.\d KiB free", err)
        assert not (disk / "scan.h5").exists()


def test_a_disk_filled_by_another_program_mid_scan_costs_nothing(
    tmp_path, reference, monkeypatch, capsys
):
    """The file holds its whole size from the start, so the scan goes on and ends equal."""
    real = scan_module.open_sensor

    def filled_after_twenty(url, screen):
        sensor = real(url, screen)
        measure = sensor.measure

        def measure_and_fill(index, half):
            if (index, half) == (20, "positive"):
                _fill(disk)
            return measure(index, half)

        sensor.measure = measure_and_fill
        return sensor

    monkeypatch.setattr(scan_module, "open_sensor", filled_after_twenty)
    with mounted_tmpfs(tmp_path / "disk", "2m") as disk:
        out = disk / "scan.h5"
        assert main(_scan(out, "--quiet")) == 0
        assert shutil.disk_usage(disk).free < 64 << 10  # it really was full
        _same(out, reference)


def test_a_failing_disk_stops_with_the_safe_count_and_resumes_to_the_same_file(
    tmp_path, reference, monkeypatch, capsys
):
    syncs = {"left": 3}
    real_fsync = os.fsync

    def failing_fsync(descriptor):
        syncs["left"] -= 1
        if syncs["left"] < 0:
            raise OSError(errno.EIO, os.strerror(errno.EIO))
        real_fsync(descriptor)

    monkeypatch.setattr("dualpix.io.acquisition_writer.os.fsync", failing_fsync)
    out = tmp_path / "scan.h5"
    assert main(_scan(out, "--quiet")) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert "writing failed (Input/output error) after 128 and 0 held-out patterns" in err
    assert f"dualpix scan single-pixel --out {out} --resume" in err
    assert read_acquisition(out).completed == 128
    monkeypatch.setattr("dualpix.io.acquisition_writer.os.fsync", real_fsync)
    assert main(_scan(out, "--resume", "--quiet")) == 0
    _same(out, reference)


def test_a_vanished_folder_stops_the_scan_with_one_line(tmp_path, monkeypatch, capsys):
    real = scan_module.open_sensor
    folder = tmp_path / "usb"
    folder.mkdir()

    def unplugged_after_ten(url, screen):
        sensor = real(url, screen)
        measure = sensor.measure

        def measure_then_unplug(index, half):
            if (index, half) == (10, "positive"):
                shutil.rmtree(folder)
            return measure(index, half)

        sensor.measure = measure_then_unplug
        return sensor

    monkeypatch.setattr(scan_module, "open_sensor", unplugged_after_ten)
    assert main(_scan(folder / "scan.h5", "--quiet")) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "vanished while the scan wrote it" in err


def test_a_file_that_cannot_be_laid_out_is_not_left_behind(tmp_path):
    with mounted_tmpfs(tmp_path / "tiny", "16k") as disk:
        rows = PatternSet("bernoulli", (64, 64), 400, 1)
        with pytest.raises(DualpixError, match=r"cannot create .*: No space left on device"):
            AcquisitionWriter(disk / "scan.h5", "transport", (64, 64), 1, rows, (16, 16))
        assert list(disk.iterdir()) == []
