"""What ``bench run`` prints: one line per finished job, the summary table of the finished runs
(:func:`bench.report.sections.summary_table`) and the list of failed jobs, all read from the run
records (:class:`bench.run_record.RunRecord`)."""
from __future__ import annotations

from bench import records
from bench.run_record import STATUS_OK, RunRecord
from methods.names import RECORD_FILE


def job_state(rec: RunRecord) -> str:
    """A finished job in a few words: done (time, MAE, PAG_2.5), skipped or FAILED (error)."""
    if rec.get("busy"):
        return f"skipped: {rec['error']['message']}"
    if rec.get("status") != STATUS_OK:
        return f"FAILED: {rec['error']['type']}: {rec['error']['message']}"
    if rec.get("skipped"):
        return "skipped (finished elsewhere)"
    m = rec.get("metrics") or {}
    score = (f"MAE {m['mae']:.3f} m, PAG_2.5 {m['pag_2.5']:.1f} %" if "mae" in m
             else (rec.get("metrics_note") or ""))
    return f"done in {rec['times_s']['total']:.1f} s; {score}"


def is_failure(rec: RunRecord) -> bool:
    """A job that failed (not one skipped because another process runs it)."""
    return not rec.get("busy") and rec.get("status") != STATUS_OK


def summary_markdown(jobs, out, warn) -> str | None:
    """The summary table of the jobs' successful records under ``out`` (Markdown), None when
    there is none; an unreadable record is passed to ``warn``."""
    from bench.report.runs import Run
    from bench.report.sections import summary_table

    runs = []
    for j in jobs:
        folder = records.run_dir(out, j.aoi, j.method, j.dirname)
        try:
            rec = records.read_record(folder)
        except records.RecordError as exc:
            warn(str(exc))
            continue
        if rec is not None and rec.get("status") == STATUS_OK:
            runs.append(Run(rec, folder))
    # printed to a terminal or a log, not a page: never split into parts
    return summary_table(runs).to_markdown(split=False) if runs else None


def failure_lines(failed, out) -> str:
    """The failed jobs, one line each with the error and where its record is."""
    lines = [f"{len(failed)} job(s) failed:"]
    for job, rec in failed:
        where = records.run_dir(out, job.aoi, job.method, job.dirname) / RECORD_FILE
        where = "no record written" if rec.get("committed") is False else where
        lines.append(f"  {job.label}: {rec['error']['type']}: {rec['error']['message']} "
                     f"({where})")
    return "\n".join(lines)
