"""The sim-versus-experiment report: `write_report(run_dirs, out=None, sim="auto")`, and the
study's numbers for a notebook: `study_summary(...)` (the same `groups` as the report's JSON)."""

from __future__ import annotations


def write_report(run_dirs, out=None, sim="auto", **kwargs):
    """See rig.report.report.write_report (imported lazily: matplotlib is heavy)."""
    from rig.report.report import write_report as _write

    return _write(run_dirs, out=out, sim=sim, **kwargs)


def study_summary(run_dirs=(), *, campaign=None, specimen=None, data=None, band="auto", log=None):
    """The study of run folders, a campaign (`campaign=NAME` in the data folder) or a
    specimen's runs: {"groups": [...], "comparisons": {...}, "rows": [...]}, the numbers the
    study report shows (rig/report/study.py defines them), without drawing anything."""
    from rig.report.load import load_run
    from rig.report.study_page import build_study, study_run_dirs

    dirs = study_run_dirs(run_dirs, campaign=campaign, specimen=specimen, data=data)
    st = build_study([load_run(d) for d in dirs], band=band, log=log, draw=False)
    return {"groups": st.groups, "comparisons": st.comparisons, "rows": st.rows}


__all__ = ["study_summary", "write_report"]
