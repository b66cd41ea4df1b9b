"""Pattern sets that stream: rows are made, stored and shown a block at a time, so a scan's
memory does not grow with its pattern count; a plan too large is refused before it starts."""

import tracemalloc

import numpy as np
import pytest

from dualpix.acquisition import scan as scan_module
from dualpix.acquisition.scan import ScanPlan
from dualpix.cli.command import main
from dualpix.errors import DualpixError
from dualpix.io.acquisition_writer import AcquisitionWriter
from dualpix.patterns import PatternSet, bernoulli_signs, pack_signs


def test_rows_made_by_blocks_are_the_set_itself():
    rows = PatternSet("bernoulli", (5, 7), 600, 9, 13)
    streamed = np.concatenate(list(rows.packed_blocks(rows=256)))
    np.testing.assert_array_equal(streamed, pack_signs(bernoulli_signs(9, (5, 7), 600, 13)))
    assert rows.packed_width == 5


def _peak_bytes_laying_out(path, count: int) -> int:
    tracemalloc.start()
    try:
        AcquisitionWriter(
            path, "single-pixel", (256, 256), 3, PatternSet("bernoulli", (256, 256), count, 3)
        ).close()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_laying_out_a_scan_takes_the_same_memory_for_8x_the_patterns(tmp_path):
    small = _peak_bytes_laying_out(tmp_path / "small.h5", 300)
    large = _peak_bytes_laying_out(tmp_path / "large.h5", 2400)
    whole = 2400 * 256 * 256  # the int8 signs of the whole set
    assert large < 1.5 * small and large < whole / 3, (small, large)


def test_a_plan_too_large_for_memory_is_refused_before_anything_opens(
    tmp_path, capsys, monkeypatch
):
    monkeypatch.setattr(scan_module, "memory_budget", lambda: 8 << 30)
    out = tmp_path / "huge.h5"
    argv = ["scan", "single-pixel", "--sensor", "sim://", "--size", "1024", "--ratio", "0.5"]
    assert main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and not out.exists()
    assert "its file takes 64.0 GiB on disk and its patterns alone take 64.0 GiB" in err
    assert "(2.0 TiB as a dense operator), more than the 8.0 GiB" in err


def test_a_large_grid_at_one_percent_is_planned(tmp_path, monkeypatch):
    """10,486 patterns of 1024 x 1024: 1.3 GiB of packed rows, made and stored by blocks."""
    monkeypatch.setattr(scan_module, "memory_budget", lambda: 8 << 30)
    free = {"free": 2 << 30}
    monkeypatch.setattr(
        "dualpix.io.acquisition_writer.shutil.disk_usage", lambda _: type("U", (), free)
    )
    plan = ScanPlan.from_ratio((1024, 1024), 0.01, seed=1)
    assert plan.count == 10486
    scan_module._check_room(plan, tmp_path / "big.h5", ())
    free["free"] = 512 << 20
    with pytest.raises(DualpixError, match=r"needs 1\.3 GiB on disk and .* has 512\.0 MiB free"):
        scan_module._check_room(plan, tmp_path / "big.h5", ())
