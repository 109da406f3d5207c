"""The run record has one definition (bench.run_record.RunRecord): every record the project
writes (ok, failed, not committed, lost) validates against it and declares no field beyond it,
its check is derived from it, and a record of the previous format still loads."""
import json
import shutil
from pathlib import Path

import pytest

import test_cli_fakemethod  # noqa: F401  (registers the fake methods)
from bench import records
from bench.cli import main
from bench.run_record import (FIELDS, FORMAT, REQUIRED, STATUS_FAILED, STATUS_OK, new_record,
                              record_problems, upgrade)

FIXTURES = Path(__file__).parent / "fixtures"


def _conforms_fully(rec: dict) -> None:
    assert record_problems(rec) == []
    assert set(rec) <= set(FIELDS), sorted(set(rec) - set(FIELDS))


def test_records_the_harness_writes_validate_against_the_definition(tiny_root, tmp_path,
                                                                    capsys):
    out = tmp_path / "runs"
    argv = ["run", "--methods", "test-plane,test-reuse", "--aois", "SYN_SUBURB",
            "--data-root", str(tiny_root), "--out", str(out), "--curve-every", "1"]
    assert main(argv) == 0
    bad = ["run", "--methods", "test-plane", "--aois", "SYN_SUBURB", "--data-root",
           str(tiny_root), "--out", str(out), "--set", "test-plane.fail_at=1"]
    assert main(bad) == 1  # the fake fails at its first step: a failed record
    capsys.readouterr()
    loaded = records.load_records(out, strict=True)
    assert sorted(lr.record["status"] for lr in loaded) == [STATUS_FAILED, STATUS_OK, STATUS_OK]
    for lr in loaded:
        assert lr.record["format"] == FORMAT
        _conforms_fully(lr.record)


def test_the_one_constructor_makes_ok_failed_and_uncommitted_records():
    header = {"method": "eogs", "aoi": "SYN_A", "seed": 0}
    ok = new_record(header, STATUS_OK, {"metrics": {"mae": 1.0}})
    _conforms_fully(ok)
    try:
        raise RuntimeError("boom\nsecond line")
    except RuntimeError as exc:
        failed = new_record(header, STATUS_FAILED, error=exc, committed=False)
    _conforms_fully(failed)
    assert failed["error"]["message"] == "boom" and "RuntimeError" in failed["error"]["traceback"]
    assert failed["committed"] is False and "error" not in ok
    with pytest.raises(ValueError):
        new_record(header, STATUS_FAILED)
    with pytest.raises(ValueError):
        new_record(header, "done")


def test_the_record_of_a_lost_dask_task_follows_the_definition():
    from bench.executors import _lost

    class Job:  # the fields _lost reads
        method, aoi, seed, run_hash = "eogs", "SYN_A", 0, "ab" * 32

    rec = _lost(Job(), ConnectionError("worker gone"))
    _conforms_fully(rec)
    assert rec["status"] == STATUS_FAILED and rec["committed"] is False


def test_the_check_is_derived_from_the_definition():
    assert REQUIRED == ("status", "method", "aoi", "seed")
    assert "missing field 'seed'" in record_problems({"status": "ok", "method": "m",
                                                      "aoi": "a", "metrics": None})
    assert record_problems({"status": "ok", "method": "m", "aoi": "a", "seed": 0,
                            "metrics": None, "diagnostics": "H_dom"}) == \
        ["diagnostics: expected a list, got 'H_dom'"]


def test_a_record_of_the_previous_format_still_loads(tmp_path):
    """tests/fixtures/record_hlc-bench-run-1.json: an hlcgs record written by the code before
    the run record had its one definition."""
    fixture = FIXTURES / "record_hlc-bench-run-1.json"
    old = json.loads(fixture.read_text())
    assert old["format"] == "hlc-bench-run/1"
    folder = records.run_dir(tmp_path, old["aoi"], old["method"], "0-fixture")
    folder.mkdir(parents=True)
    shutil.copy(fixture, folder / "record.json")
    rec = records.read_record(folder)
    assert upgrade(old) == rec and rec["format"] == FORMAT
    _conforms_fully(rec)
    (lr,) = records.load_records(tmp_path, strict=True)
    assert lr.record["metrics"]["mae"] == old["metrics"]["mae"]
    from bench.results import load

    df = load(tmp_path)
    assert list(df["method"]) == ["hlcgs"] and df["mae"][0] == old["metrics"]["mae"]


def test_an_unknown_format_is_no_record(tmp_path):
    folder = tmp_path / "A" / "m" / "0-x"
    folder.mkdir(parents=True)
    (folder / "record.json").write_text(json.dumps({"format": "hlc-bench-run/99", "status": "ok"}))
    with pytest.raises(records.RecordError, match="not a run record"):
        records.read_record(folder)
