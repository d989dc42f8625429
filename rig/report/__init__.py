"""The sim-versus-experiment report: `write_report(run_dirs, out=None, sim="auto")`."""

from __future__ import annotations


def write_report(run_dirs, out=None, sim="auto", **kwargs):
    """See rig.report.report.write_report (imported lazily: matplotlib is heavy)."""
    from rig.report.report import write_report as _write

    return _write(run_dirs, out=out, sim=sim, **kwargs)


__all__ = ["write_report"]
