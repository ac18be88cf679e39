"""benchmarks/scale.py: its table on a tiny run (the numbers themselves are the benchmark's job)."""

import re

import pytest
from conftest import benchmark_module, tiny_run_files


def test_scale_prints_a_row_per_size_and_the_largest(tmp_path, tiny_library, capsys):
    lib, cfg = tiny_run_files(tmp_path, tiny_library)
    assert benchmark_module("scale").main(["--sizes", "2", "3", "--steps", "2", "--iterations", "1",
                                           "--config", str(cfg), "--motion-lib", str(lib)]) == 0
    out = capsys.readouterr().out.splitlines()
    rows = [line for line in out if re.match(r"\| [0-9]+ \|", line)]
    assert [r.split("|")[1].strip() for r in rows] == ["2", "3"]
    for r in rows:  # env steps/s, physics steps/s (6 substeps), s per iteration, trained steps/s: all numbers
        cells = [float(c) for c in r.strip("|").split("|")[1:]]
        assert cells[1] == pytest.approx(6 * cells[0], rel=0.01) and min(cells) > 0
    assert re.fullmatch(r"largest: 3 envs, [0-9]+ env steps/s", out[-1])
