"""The benchmark scripts' shared pieces: checked options and results that merge.

The scripts themselves are measured by hand (README "Benchmarks"); what is tested
here is what decides whether their tables can be trusted: a re-run case replaces
its row, cases not re-run keep theirs, and a metric a run could not measure is
NaN, not a crash that loses the rows already run.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))

from bench_args import key_value, merge_csv, positive_float, positive_floats, positive_int


def _read(path: Path) -> list[dict]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def test_a_case_run_again_replaces_its_row_and_the_others_stay(tmp_path):
    path = tmp_path / "t.csv"
    key = ("variant", "dx_m")
    merge_csv(
        path,
        [{"variant": "a", "dx_m": 0.02, "x": 1.0}, {"variant": "a", "dx_m": 0.01, "x": 2.0}],
        key,
    )
    merge_csv(
        path,
        [{"variant": "a", "dx_m": 0.02, "x": 3.0}, {"variant": "b", "dx_m": 0.02, "x": 4.0}],
        key,
    )
    rows = _read(path)
    got = {(r["variant"], r["dx_m"]): r["x"] for r in rows}
    assert got == {("a", "0.02"): "3.0", ("b", "0.02"): "4.0", ("a", "0.01"): "2.0"}
    assert len(rows) == 3
    # keys compare as numbers (a default of ints against the CSV's '4.0'); a column
    # the new rows lack stays in the old ones; None is an empty field; a key column
    # that older rows lack takes their documented default
    path.write_text("dx_m,order,extra\n4.0,2,kept\n2.0,2,kept\n")
    merge_csv(
        path, [{"dx_m": 4, "order": 2.0, "t": 40.0, "y": None}], ("dx_m", "order", "t"), {"t": 40.0}
    )
    rows = _read(path)
    assert [(r["dx_m"], r["extra"], r["y"]) for r in rows] == [("4", "", ""), ("2.0", "kept", "")]


def test_option_types_refuse_what_a_script_cannot_run():
    assert positive_int("3") == 3
    assert positive_float("0.5") == 0.5
    assert positive_floats("4,2,0.5") == [4.0, 2.0, 0.5]
    assert key_value("params.delta=20") == ("params.delta", "20")
    for f, text in (
        (positive_int, "0"),
        (positive_int, "a"),
        (positive_float, "0"),
        (positive_float, "nan"),
        (positive_float, "-5"),
        (positive_floats, "4,,2"),
        (positive_floats, "abc"),
        (key_value, "foo"),
        (key_value, "=1"),
    ):
        with pytest.raises(argparse.ArgumentTypeError):
            f(text)


def test_the_sensitivity_table_keeps_rows_of_other_end_times_and_reads_null_as_nan(tmp_path):
    from lituya_sensitivity import _number, merge_rows, write_csv

    assert math.isnan(_number(None))
    assert _number(3) == 3.0
    path = tmp_path / "s.csv"
    old = {"row": "base", "settings": "defaults", "runup_m": "411.7"}  # before t_end_s
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(old))
        w.writeheader()
        w.writerow(old)
    short = {"row": "base", "settings": "defaults", "t_end_s": 1.0, "runup_m": math.nan}
    write_csv(path, [short])
    rows = _read(path)
    assert [(r["row"], float(r["t_end_s"])) for r in rows] == [("base", 1.0), ("base", 40.0)]
    assert rows[1]["runup_m"] == "411.7"
    again = dict(short, runup_m=2.0)
    assert [r["runup_m"] for r in merge_rows(path, [again])] == [2.0, "411.7"]
