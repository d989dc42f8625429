"""Across specimens: each specimen's fit, and the population against the drawing's band.

    from rig.fit_population import runs_by_specimen, fit_per_specimen
    groups = runs_by_specimen(run_dirs)            # {specimen id: [run folder, ...]}
    doc = fit_per_specimen(groups, ["b_mm"], bounds, workers=2)
    doc["specimens"][id]["params"]["b_mm"]  -> value, ci95, ...  (simulator.fit.FitResult)
    doc["population"]["b_mm"] -> n, mean, mean_ci95, sd, sd_ci95, band, verdict

The specimen is the replicate of the population: its mean's 95 % interval is
t(0.975, n - 1) s / sqrt(n) over the specimens' values, the s.d.'s is the chi-square
interval (both assume the specimens are a random sample of the lab's casting, normal). The
manufacturing band is rig.specimen.TOLERANCES (+/- band around the nominal, the band taken
as +/- 3 sigma): the verdict says whether the mean is off the nominal (its interval
excludes it), whether the scatter is wider than the drawing allows (the s.d.'s interval lies
above band / 3) and which specimens lie outside the band (their whole interval outside it).
"""

from __future__ import annotations

import math
from pathlib import Path

from rig.errors import BadInput


def specimen_of(run_dir) -> str:
    """A run's specimen: its manifest's meta.specimen_id, else the run itself."""
    import json

    try:
        m = json.loads((Path(run_dir) / "manifest.json").read_text())
    except (OSError, ValueError) as exc:
        raise BadInput(f"{run_dir}: cannot read its manifest ({exc})") from None
    sid = (m.get("meta") or {}).get("specimen_id")
    return str(sid) if sid not in (None, "") else f"run {m.get('run_id') or Path(run_dir).name}"


def runs_by_specimen(run_dirs) -> dict[str, list[Path]]:
    out: dict[str, list[Path]] = {}
    for d in run_dirs:
        out.setdefault(specimen_of(d), []).append(Path(d))
    return out


def runs_from_catalogue(
    data_dir, specimens=(), campaign: str | None = None, with_precondition: bool = True
) -> list[Path]:
    """The complete ramp and block runs of the named specimens and/or campaign, and their
    precondition runs (with_precondition: the first loading the rubber-law fit reads)."""
    from rig.catalogue import Catalogue

    cat = Catalogue(data_dir)
    rows = []
    for sid in specimens:
        cat.require_specimen(sid)
        got = cat.runs(specimen=sid)
        if not got:
            raise BadInput(f"specimen {sid} has no run in {data_dir}")
        rows += got
    if campaign:
        got = [r for r in cat.runs() if r.get("campaign") == campaign]
        if not got:
            raise BadInput(f"campaign {campaign!r} has no run in {data_dir}")
        rows += got
    seen, out = set(), []
    kinds = ("ramp", "block", "precondition") if with_precondition else ("ramp", "block")
    for r in rows:
        if r["kind"] in kinds and r["status"] == "complete" and r["path"] not in seen:
            seen.add(r["path"])
            out.append(Path(r["path"]))
    if not any(r["kind"] != "precondition" for r in rows if Path(r["path"]) in out):
        raise BadInput("no complete ramp or block run to fit among them")
    return out


def tolerance_band(name: str, nominal: float) -> tuple[float, float] | None:
    """The drawing's band of a Design field around its nominal value, or None."""
    from simulator.tolerances import TOLERANCES, E_with_shore_offset

    if name not in TOLERANCES:
        return None
    band = TOLERANCES[name][0]
    if name == "E_MPa":  # a Shore A band, through Table 1
        return (E_with_shore_offset(nominal, -band), E_with_shore_offset(nominal, band))
    return (nominal - band, nominal + band)


def population(values: list[float], nominal: float, band: tuple[float, float] | None) -> dict:
    """Mean and s.d. over the specimens, with their intervals, against the band."""
    from scipy import stats

    n = len(values)
    out: dict = {"n": n, "nominal": nominal, "band": list(band) if band else None}
    if n == 0:
        return out | {"verdict": "no specimen has a value"}
    mean = sum(values) / n
    out["mean"] = mean
    if n < 2:
        return out | {"verdict": "one specimen: no population statistics (need 2 or more)"}
    sd = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1))
    t = float(stats.t.ppf(0.975, n - 1))
    out["sd"] = sd
    out["mean_ci95"] = [mean - t * sd / math.sqrt(n), mean + t * sd / math.sqrt(n)]
    lo_q, hi_q = stats.chi2.ppf(0.975, n - 1), stats.chi2.ppf(0.025, n - 1)
    out["sd_ci95"] = [sd * math.sqrt((n - 1) / lo_q), sd * math.sqrt((n - 1) / hi_q)]
    if band is None:
        return out | {"verdict": "no manufacturing band for this field"}
    words = []
    m_lo, m_hi = out["mean_ci95"]
    if m_lo > nominal or m_hi < nominal:
        words.append(f"the mean is off the nominal {nominal:.4g} (95 % {m_lo:.4g} .. {m_hi:.4g})")
    else:
        words.append("the mean agrees with the nominal")
    allowed = (band[1] - band[0]) / 2 / 3  # the band is +/- 3 sigma
    out["sd_allowed"] = allowed
    s_lo, s_hi = out["sd_ci95"]
    if s_lo > allowed:
        words.append(f"the scatter is wider than the drawing (s.d. {sd:.3g} > {allowed:.3g})")
    elif s_hi < allowed:
        words.append(f"the scatter is within the drawing (s.d. {sd:.3g} < {allowed:.3g})")
    else:
        words.append(
            f"the scatter cannot be told from the drawing's (s.d. 95 % {s_lo:.3g} .. {s_hi:.3g} "
            f"around {allowed:.3g}: more specimens)"
        )
    out["within_drawing"] = bool(m_lo <= nominal <= m_hi and s_lo <= allowed)
    out["verdict"] = "; ".join(words)
    return out


def fit_per_specimen(
    groups: dict[str, list[Path]],
    names,
    bounds: dict,
    *,
    base=None,
    workers: int = 1,
    dask=None,
    fixture: str = "pinned",
    all_cycles: bool = False,
    rubber_law: bool | None = None,
    progress=None,
    response=None,
) -> dict:
    """Fit each specimen's runs on their own; the population of the values (module doc)."""
    from rig.fit_runs import observations_from_runs
    from simulator import Design
    from simulator.fit import FitError
    from simulator.fit_law import fit_specimen

    say = progress or (lambda m: None)
    specimens: dict = {}
    nominal = None
    for i, (sid, dirs) in enumerate(groups.items(), 1):
        obs, run_design, notes = observations_from_runs(
            dirs, all_cycles=all_cycles, rubber_law=rubber_law
        )
        design = base or (Design.from_dict(run_design) if run_design else Design())
        nominal = nominal or design
        say(f"specimen {i}/{len(groups)} {sid}: {len(dirs)} run(s), {len(obs)} points")
        try:
            res = fit_specimen(
                design,
                obs,
                names,
                bounds,
                workers=workers,
                dask=dask,
                fixture=fixture,
                response=response,
                progress=lambda m, sid=sid: say(f"  {sid}: {m}"),
            )
        except FitError as exc:
            raise BadInput(f"specimen {sid}: {exc}") from None
        doc = res.to_dict()
        doc["runs"] = [str(d) for d in dirs]
        doc["notes"] = notes
        specimens[sid] = doc
    pop = {}
    for k in names:
        vals = [d["params"][k]["value"] for d in specimens.values() if d["params"][k]["ci95"]]
        nom = float(getattr(nominal, k))
        pop[k] = population(vals, nom, tolerance_band(k, nom))
        left = len(specimens) - len(vals)
        if left:
            pop[k]["left_out"] = f"{left} specimen(s) without an interval are left out"
        band = pop[k]["band"]
        if band:
            pop[k]["outside_band"] = [
                sid
                for sid, d in specimens.items()
                if d["params"][k]["ci95"]
                and (d["params"][k]["ci95"][0] > band[1] or d["params"][k]["ci95"][1] < band[0])
            ]
    return {"specimens": specimens, "population": pop}
