"""Run records: atomic commit, never overwritten, force / failed runs moved aside, stale
staging folders, strict JSON."""
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from bench import records
from methods.names import RECORD_FILE


def _final(tmp_path):
    return records.run_dir(tmp_path, "AOI", "m", "0-abcdef12")


def test_commit_moves_the_staging_folder_into_place(tmp_path):
    final = _final(tmp_path)
    st = records.Staging(final)
    assert st.path.parent == final.parent and st.path.name.startswith(".0-abcdef12.tmp-")
    (st.path / "dsm.tif").write_bytes(b"x")
    assert records.read_record(final) is None and not records.is_finished(final)
    st.commit({"status": "ok", "metrics": {"mae": 1.0}})
    assert not st.path.exists()
    rec = records.read_record(final)
    assert rec["format"] == records.FORMAT and rec["metrics"] == {"mae": 1.0}
    assert (final / "dsm.tif").read_bytes() == b"x"
    assert records.is_finished(final)
    assert [p.name for p in records.iter_run_dirs(tmp_path)] == ["0-abcdef12"]


def test_finished_record_is_never_overwritten(tmp_path):
    final = _final(tmp_path)
    records.Staging(final).commit({"status": "ok", "n": 1})
    st = records.Staging(final)
    with pytest.raises(records.RecordExists):
        st.commit({"status": "ok", "n": 2})
    assert not st.path.exists()
    assert records.read_record(final)["n"] == 1


def test_force_and_failed_runs_are_moved_aside_not_deleted(tmp_path):
    final = _final(tmp_path)
    records.Staging(final).commit({"status": "failed", "n": 1})
    assert not records.is_finished(final)
    records.Staging(final).commit({"status": "ok", "n": 2})  # a retry replaces a failure
    records.Staging(final).commit({"status": "ok", "n": 3}, force=True)
    assert records.read_record(final)["n"] == 3
    aside = sorted((final.parent / records.SUPERSEDED).iterdir())
    assert sorted(records.read_record(p)["n"] for p in aside) == [1, 2]
    assert records.read_record(final)["superseded"].startswith(str(final.parent / ".superseded"))
    # superseded and staging folders are not records
    assert [p.name for p in records.iter_run_dirs(tmp_path)] == ["0-abcdef12"]


def test_stale_staging_of_a_dead_process_is_removed(tmp_path):
    final = _final(tmp_path)
    final.parent.mkdir(parents=True)
    proc = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    dead = int(proc.stdout)
    host = records._host()
    stale = final.parent / f".{final.name}.tmp-{host}-{dead}-0000"
    alive = final.parent / f".{final.name}.tmp-{host}-{os.getpid()}-1111"
    other_host = final.parent / f".{final.name}.tmp-elsewhere-{dead}-2222"
    for p in (stale, alive, other_host):
        p.mkdir()
    st = records.Staging(final)
    assert not stale.exists() and alive.exists() and other_host.exists()
    st.abort()
    assert not st.path.exists()


def test_records_are_strict_json(tmp_path):
    final = _final(tmp_path)
    records.Staging(final).commit({"status": "ok", "x": float("nan"), "y": np.float32(1.5),
                                   "z": np.arange(3), "t": (1, 2)})
    text = (final / RECORD_FILE).read_text()
    rec = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    assert rec["x"] is None and rec["y"] == 1.5 and rec["z"] == [0, 1, 2] and rec["t"] == [1, 2]
    assert not math.isnan(rec["y"])


def test_unreadable_record_is_a_one_line_error(tmp_path):
    final = _final(tmp_path)
    final.mkdir(parents=True)
    (final / RECORD_FILE).write_text("{broken")
    with pytest.raises(records.RecordError, match="record.json: not valid JSON"):
        records.read_record(final)
    (final / RECORD_FILE).write_text('{"format": "other"}')
    with pytest.raises(records.RecordError, match="not a run record"):
        records.read_record(final)
    assert not records.is_finished(final)
