"""Resume points (bench/resume.py): a job interrupted after a resume point continues from it,
runs only the steps it had not run, and ends bit for bit where the uninterrupted job ends (DSM,
curve, Gaussian count); a state that is unreadable or not the job's is not used; a method that
is not resumable still keeps its curve points on disk."""
import json

import numpy as np
import pytest
import rasterio

import test_cli_fakemethod  # noqa: F401  (registers the fake methods)
from bench import records, resume
from bench.cli import main
from methods.registry import get

AOI = "SYN_SUBURB"


def _common(tiny_root, method, out, *extra):
    return ["run", "--methods", method, "--aois", AOI, "--data-root", str(tiny_root),
            "--preset", "tiny", "--threads", "1", "--out", str(out), *map(str, extra)]


class _Interrupt:
    """Counts the steps a method class trains and raises KeyboardInterrupt before ``at``."""

    def __init__(self, monkeypatch, cls, at: int | None):
        self.steps = []
        original = cls.train_step

        def train_step(method, step):
            if at is not None and step == at:
                raise KeyboardInterrupt
            self.steps.append(step)
            return original(method, step)

        monkeypatch.setattr(cls, "train_step", train_step)


def _dsm(folder):
    with rasterio.open(folder / "dsm.tif") as ds:
        return ds.read(1)


def _only(out):
    (r,) = records.load_records(out)
    assert r.record["status"] == "ok"
    return r


@pytest.mark.parametrize("method", ["eogs", "hlcgs", "3dgs", "2dgs"])
def test_interrupted_job_resumes_bit_for_bit(method, tiny_root, tmp_path, monkeypatch):
    cls = get(method)
    assert cls.resumable
    extra = ["--curve-every", 10]
    if method == "hlcgs":  # HLC acts from step 12 of 40 in the tiny preset: across the cut
        extra += ["--set", "hlc.t_start=12"]
    assert main(_common(tiny_root, method, tmp_path / "whole", *extra)) == 0
    whole = _only(tmp_path / "whole")

    out = tmp_path / "cut"
    with monkeypatch.context() as mp:
        first = _Interrupt(mp, cls, at=26)
        assert main(_common(tiny_root, method, out, *extra)) == 130
    assert first.steps == list(range(1, 26))
    assert records.load_records(out) == []
    final = records.run_dir(out, AOI, method, whole.folder.name)
    kept = resume.read_curve_file(final)
    assert [p["step"] for p in kept] == [10, 20]  # each point on disk as it was taken
    assert (resume.resume_dir(final) / resume.STATE_FILE).is_file()

    with monkeypatch.context() as mp:
        second = _Interrupt(mp, cls, at=None)
        assert main(_common(tiny_root, method, out, *extra)) == 0
    assert second.steps == list(range(21, 41))  # only the steps after the resume point
    cut = _only(out)
    assert np.array_equal(_dsm(cut.folder), _dsm(whole.folder), equal_nan=True)
    rec, ref = cut.record, whole.record
    assert [p["step"] for p in rec["curve"]] == [10, 20, 30, 40]
    assert [p["mae"] for p in rec["curve"]] == [p["mae"] for p in ref["curve"]]
    assert rec["method_info"]["gaussians"] == ref["method_info"]["gaussians"]
    assert rec["final_losses"] == ref["final_losses"]
    assert [a["from_step"] for a in rec["resumed"]] == [0, 20]
    if method == "hlcgs":
        assert rec["method_info"]["hlc_stats"] == ref["method_info"]["hlc_stats"]
        assert rec["method_info"]["hlc_gradients"] == ref["method_info"]["hlc_gradients"]
    assert rec["times_s"]["train"] > 0 and "resumed" not in ref
    assert not resume.resume_dir(final).exists()  # gone with the commit


def test_checkpoint_every_without_curve(tiny_root, tmp_path, monkeypatch):
    out = tmp_path / "runs"
    args = _common(tiny_root, "eogs", out, "--checkpoint-every", 15)
    with monkeypatch.context() as mp:
        _Interrupt(mp, get("eogs"), at=35)
        assert main(args) == 130
    (folder,) = [p for p in (out / AOI / "eogs").iterdir() if p.name.endswith(".resume")]
    state = resume_state(folder)
    assert state["step"] == 30 and state["curve"] is None
    with monkeypatch.context() as mp:
        second = _Interrupt(mp, get("eogs"), at=None)
        assert main(args) == 0
    assert second.steps == list(range(31, 41))
    assert _only(out).record["resumed"][-1]["from_step"] == 30


def resume_state(folder):
    import torch

    return torch.load(folder / resume.STATE_FILE, weights_only=False)


def test_unusable_state_is_said_and_the_job_starts_over(tiny_root, tmp_path, monkeypatch,
                                                        capsys):
    out = tmp_path / "runs"
    args = _common(tiny_root, "eogs", out, "--checkpoint-every", 10)
    with monkeypatch.context() as mp:
        _Interrupt(mp, get("eogs"), at=15)
        assert main(args) == 130
    (folder,) = [p for p in (out / AOI / "eogs").iterdir() if p.name.endswith(".resume")]
    (folder / resume.STATE_FILE).write_bytes(b"not a torch file")
    capsys.readouterr()
    with monkeypatch.context() as mp:
        second = _Interrupt(mp, get("eogs"), at=None)
        assert main(args) == 0
    assert second.steps == list(range(1, 41))
    assert f"{folder / resume.STATE_FILE}: unreadable" in capsys.readouterr().err
    assert "resumed" not in _only(out).record


def test_state_of_another_job_is_not_used(tiny_root, tmp_path, monkeypatch, capsys):
    out = tmp_path / "runs"
    args = _common(tiny_root, "eogs", out, "--checkpoint-every", 10)
    with monkeypatch.context() as mp:
        _Interrupt(mp, get("eogs"), at=15)
        assert main(args) == 130
    (folder,) = [p for p in (out / AOI / "eogs").iterdir() if p.name.endswith(".resume")]
    # the same state presented as seed 1's
    seed1 = folder.parent / folder.name.replace(".0-", ".1-", 1)
    folder.rename(seed1)
    capsys.readouterr()
    with monkeypatch.context() as mp:
        second = _Interrupt(mp, get("eogs"), at=None)
        assert main(args + ["--seeds", "1"]) == 0
    assert second.steps == list(range(1, 41))
    assert "the state of another job" in capsys.readouterr().err


def test_method_without_resume_keeps_its_curve_points(tiny_root, tmp_path, monkeypatch):
    cls = get("test-plane")
    assert not cls.resumable
    out = tmp_path / "runs"
    args = ["run", "--methods", "test-plane", "--aois", AOI, "--data-root", str(tiny_root),
            "--out", str(out), "--set", "iterations=9", "--curve-every", "3"]
    with monkeypatch.context() as mp:
        _Interrupt(mp, cls, at=8)
        assert main(args) == 130
    (folder,) = [p for p in (out / AOI / "test-plane").iterdir() if p.name.endswith(".resume")]
    lines = [json.loads(x) for x in (folder / resume.CURVE_FILE).read_text().splitlines()]
    assert [p["step"] for p in lines] == [3, 6] and all("mae" in p for p in lines)
    assert not (folder / resume.STATE_FILE).exists()
    with monkeypatch.context() as mp:
        second = _Interrupt(mp, cls, at=None)
        assert main(args) == 0
    assert second.steps == list(range(1, 10))  # from step 1: nothing to resume from
    assert [p["step"] for p in _only(out).record["curve"]] == [3, 6, 9]
    assert not folder.exists()
