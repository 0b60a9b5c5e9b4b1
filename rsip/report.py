"""The report of ``rsip reproduce``: the key numbers beside the paper's, ``report.md`` and ``index.html``.

:func:`key_numbers` turns the job's summary (``summary.json``) into :class:`Row` s, one quantity
each, with units and a column per model (CP, SP, the MuJoCo chain, the exact elastica) and the
paper's value where the paper gives one (:data:`PAPER`, with where it says so). A stage that did
not run or failed leaves a dash, never an error. :func:`report_md` writes the table as Markdown;
:func:`report_html` writes HTML directly (every text escaped; no Markdown syntax in it) with the
figures and videos embedded, so the page is one self-contained file.
"""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["COLUMNS", "MISSING", "PAPER", "PaperValue", "Row", "convergence_section_html", "convergence_section_md",
           "convergence_tables", "key_numbers", "key_numbers_html", "report_html", "report_md"]

MISSING = "—"  # a value the run did not produce (stage not run, failed, or not applicable)


@dataclass(frozen=True)
class PaperValue:
    """A number or claim of the paper (Caradonna et al., RA-L 2024): ``what`` it is, ``value`` if
    it is a number, ``text`` as shown in the table, ``where`` in the paper it is stated."""

    what: str
    value: float | None
    text: str
    where: str


PAPER: dict[str, PaperValue] = {
    "theta_star_0": PaperValue("blue-sky angle θ_rd*(0)", math.pi / 2, "π/2 = 1.570796", "Sec. IV, after eq. (46)"),
    "cond_max": PaperValue("max cond M", None, "CP ≈ 1e14, SP ≈ 1e5", "Sec. III-D.1, Fig. 3(a)"),
    "sp_cost_ratio_M": PaperValue("SP / CP time of M", 1.8649, "1.865 (+86.49 %)", "Sec. III-D.2"),
    "sp_cost_ratio_G": PaperValue("SP / CP time of G", 2.3825, "2.383 (+138.25 %)", "Sec. III-D.2"),
    "cost_times": PaperValue("times per call", None, "MATLAB, bars only",
                             "Fig. 3(b): MATLAB tic/toc on an Intel Core i7, no numbers in the text"),
    "fig2_window": PaperValue("torque range of Fig. 2", None, "Fig. 2 spans [−5, 5] N m", "Sec. III-C.1"),
    "fig5_step": PaperValue("step reference", None, "snaps", "Sec. V, Fig. 5(b)"),
    "fig5_arctan": PaperValue("arctan reference", None, "no snap", "Sec. V, Fig. 5(a)"),
    "fig5_cp_sp": PaperValue("CP vs SP (SoRoSim)", None, "“a slight difference in the transient”",
                             "Sec. V, Fig. 5(e)-(h)"),
    "m_obj": PaperValue("object mass m_obj", 0.3, "0.3", "Sec. V-A"),
    "t_act": PaperValue("activation time t_act", 40.0, "40", "Sec. V-A"),
    "pick_snaps": PaperValue("snaps in the task", 1.0, "1 (one catapult move)", "Sec. V-A, Figs. 6-7"),
}

# (summary key, column title)
COLUMNS: tuple[tuple[str, str], ...] = (("CP", "CP"), ("SP", "SP"), ("chain", "MuJoCo chain"),
                                        ("elastica", "exact elastica"))


@dataclass(frozen=True)
class Row:
    """One quantity of the key-numbers table.

    Attributes:
      quantity: what (plain text); unit: its unit (``"1"`` if dimensionless);
      values: ``{column key: text}`` (keys of :data:`COLUMNS`; a missing key shows :data:`MISSING`);
      paper: the paper's value or claim; note: a short remark (how rsip differs, what was run).
    """

    quantity: str
    unit: str
    values: dict[str, str] = field(default_factory=dict)
    paper: str = MISSING
    note: str = ""

    def cell(self, key: str) -> str:
        return self.values.get(key) or MISSING


# --- formatting ----------------------------------------------------------------------------------
def _get(d: Any, *path, default=None):
    """``d[path[0]][path[1]]...`` or ``default`` where any step is missing."""
    for k in path:
        in_map = isinstance(d, Mapping) and k in d
        in_seq = (isinstance(d, Sequence) and not isinstance(d, str) and isinstance(k, int)
                  and -len(d) <= k < len(d))
        if not (in_map or in_seq):
            return default
        d = d[k]
    return d


def _finite(x) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def fixed(x, decimals: int) -> str:
    """``x`` with ``decimals`` decimals; :data:`MISSING` for None/NaN/non-numbers."""
    v = _finite(x)
    return MISSING if v is None else f"{v:.{decimals}f}"


def sig(x, digits: int = 3) -> str:
    """``x`` to ``digits`` significant digits, plain or as ``1.2e16`` (no ``e+``)."""
    v = _finite(x)
    if v is None:
        return MISSING
    text = f"{v:.{digits}g}" if v == 0 or 1e-3 <= abs(v) < 1e4 else f"{v:.{digits - 1}e}"
    if "e" in text and 1.0 <= abs(v) < 1e4:  # 1450, not 1.45e3
        text = f"{v:.0f}"
    elif "e" in text:
        m, e = text.split("e")
        text = f"{m}e{int(e)}"
    return text


def _point(p, decimals: int = 3) -> str:
    x, y = _finite(_get(p, 0)), _finite(_get(p, 1))
    if x is None or y is None:
        return MISSING
    return f"({x:.{decimals}f}, {y:.{decimals}f})"


def _snaps(times) -> str:
    """Snap times [s] as text: ``17.227``, ``no snap``; :data:`MISSING` if not run."""
    if times is None:
        return MISSING
    vals = [_finite(t) for t in times]
    if not vals:
        return "no snap"
    return ", ".join(MISSING if v is None else f"{v:.3f}" for v in vals)


def mm(x) -> str:
    """A length in metres as millimetres, two decimals."""
    v = _finite(x)
    return fixed(None if v is None else 1e3 * v, 2)


def _joined(parts: Iterable[tuple[str, str]]) -> str:
    """``"a (x), b (y)"`` from ``[(a, x), ...]`` skipping missing ``a``."""
    out = [f"{v} ({w})" if w else v for v, w in parts if v != MISSING]
    return ", ".join(out) if out else MISSING


# --- the table ---------------------------------------------------------------------------------
def key_numbers(summary: Mapping[str, Any]) -> list[Row]:
    """The key numbers of a ``reproduce`` summary beside the paper's (see the module notes)."""
    s = summary or {}
    rows: list[Row] = []
    f4 = _get(s, "fig4", "theta_star", default={})
    n_links = _get(s, "fig4", "chain_links")
    for dm, name, paper in (("0", "Blue-sky angle θ_rd*(0)", PAPER["theta_star_0"].text),
                            ("0.3", "Blue-sky angle θ_rd*(0.3 kg)", MISSING)):
        rows.append(Row(name, "rad", {lab: fixed(_get(f4, lab, dm), 6) for lab, _ in COLUMNS}, paper,
                        note=("the affine-curvature models (CP, SP) fold above the exact rod" if dm == "0" else
                              "the paper reads it off Fig. 4 only")
                        + (f"; chain N = {n_links}" if n_links else "")))
    f2 = _get(s, "fig2")
    folds = _get(f2, "fold_torques_wide_window")
    rows.append(Row("Torque folds of eq. (31) (Fig. 2)", "N m",
                    {"CP": ", ".join(fixed(v, 6) for v in folds) if folds else MISSING},
                    PAPER["fig2_window"].text,
                    note=(f"{len(_get(f2, 'folds_in_window', default=[]))} folds within [−5, 5] N m" if f2 else "")))
    cm = _get(s, "fig3", "cond_max", default={})
    for tag, name in (("tip", "tip mass (the paper's)"), ("rho=0.1", "rod 0.1 kg/m")):
        rows.append(Row(f"Max cond M over the grid, {name} (Fig. 3a)", "1", {
            "CP": _joined([(sig(_get(cm, f"CP quadrature, {tag}", "max"), 2), "quadrature"),
                           (sig(_get(cm, f"CP closed form, {tag}", "max"), 2), "closed form")]),
            "SP": sig(_get(cm, f"SP, {tag}", "max"), 2)},
            PAPER["cond_max"].text if tag == "tip" else MISSING,
            note=("M is singular on a curve through q = 0 in every route (null vector [1, −4, 6])"
                  if tag == "tip" else "a distributed rod bounds cond M")))
    cost = _get(s, "fig3", "cost_us", default={})
    for term, name in (("M", "M(q)"), ("G", "G(q)"), ("C", "C(q, q̇)"), ("qdd (numpy)", "forward dynamics, numpy"),
                       ("qdd (compiled)", "forward dynamics, compiled")):
        if cost and term not in _get(cost, "CP default", default={}):
            continue  # a summary from before the engines were timed
        rows.append(Row(f"Time per call: {name} (Fig. 3b)", "µs", {
            "CP": _joined([(sig(_get(cost, "CP default", term), 3), "default"),
                           (sig(_get(cost, "CP closed form", term), 3), "closed form")]),
            "SP": sig(_get(cost, "SP", term), 3)},
            PAPER["cost_times"].text, note="one configuration per call, median"))
    ratio = _get(s, "fig3", "cost_ratio_to_cp", "SP", default={})
    for term, name, paper in (("M", "M", PAPER["sp_cost_ratio_M"].text), ("G", "G", PAPER["sp_cost_ratio_G"].text),
                              ("C", "C", MISSING), ("qdd (compiled)", "forward dynamics, compiled", MISSING)):
        if ratio and term not in ratio:
            continue
        rows.append(Row(f"Cost ratio SP / CP: {name} (Fig. 3b)", "1", {"SP": sig(_get(ratio, term), 3)}, paper,
                        note="rsip: Python/numpy or numba; paper: MATLAB" if term == "M" else ""))
    f5 = _get(s, "fig5", default={})
    for ref, paper in (("step", PAPER["fig5_step"].text), ("arctan", PAPER["fig5_arctan"].text)):
        rows.append(Row(f"Fig. 5, {ref} reference: snap time", "s",
                        {lab: _snaps(_get(f5, f"{ref}/{lab}", "snap_times")) for lab, _ in COLUMNS}, paper))
    def end_tip(lab):
        t = _get(f5, f"step/{lab}", "t_final")
        return _joined([(_point(_get(f5, f"step/{lab}", "tip_final")), f"t = {sig(t, 3)} s" if _finite(t) else "")])

    rows.append(Row("Fig. 5, step reference: tip at the end of the run", "m", {lab: end_tip(lab) for lab, _ in COLUMNS},
                    note="shapes at a common time: Fig. 5"))
    d = _get(f5, "step CP-SP state difference")
    rows.append(Row("Fig. 5, step: max |q_CP − q_SP| at the common end"
                    + (f" t = {sig(_get(d, 't'), 3)} s" if d else ""), "rad",
                    {"SP": sig(_get(d, "max_abs"), 2)}, PAPER["fig5_cp_sp"].text,
                    note="same model, two formulations: equal to the integrator tolerance" if d else ""))
    pp = _get(s, "pick_place", default={})
    cp_pp, ch_pp = _get(pp, "CP", default={}), _get(pp, "chain", default={})
    rows.append(Row("Pick and place: object m_obj", "kg", {"CP": sig(_get(cp_pp, "plan", "m_obj"), 3)},
                    PAPER["m_obj"].text))
    rows.append(Row("Pick and place: activation time t_act", "s", {"CP": sig(_get(cp_pp, "plan", "t_act"), 3)},
                    PAPER["t_act"].text, note="the quick run grasps earlier" if _get(s, "quick") else ""))
    rows.append(Row("Pick and place: snap time", "s",
                    {"CP": fixed(_get(cp_pp, "snap_time"), 3), "chain": _snaps(_get(ch_pp, "snap_times"))},
                    note="the chain runs CP's plan"))
    rows.append(Row("Pick and place: snap after the ramp crosses the fold", "s",
                    {"CP": fixed(_get(cp_pp, "snap_lag"), 3)}))
    n_chain = _get(ch_pp, "snap_times")
    rows.append(Row("Pick and place: number of snaps", "1",
                    {"CP": fixed(_get(cp_pp, "n_snaps"), 0), "chain": str(len(n_chain)) if n_chain is not None
                     else MISSING}, PAPER["pick_snaps"].text))
    rows.append(Row("Pick and place: place error (tip at the end vs place point)", "mm",
                    {"CP": mm(_get(cp_pp, "place_error")), "chain": mm(_get(ch_pp, "place_error"))}))
    rows.append(Row("Pick and place: place error after 10 s settling", "mm",
                    {"CP": mm(_get(cp_pp, "settled_place_error_10s"))}))
    cv = _get(s, "convergence", default={})
    order = _get(cv, "observed_order", default={})
    rows.append(Row("Statics: chain → exact elastica, observed order", "1",
                    {"chain": _joined([(fixed(v, 2), f"θ_rd = {k}") for k, v in order.items()])},
                    note="second order expected (midpoint links)" if order else ""))
    cp_err = {}
    for r in _get(cv, "rows", default=[]):
        cp_err.setdefault(_get(r, "theta_rd"), _get(r, "cp_err"))
    rows.append(Row("Statics: CP (affine curvature) tip error vs exact elastica", "mm",
                    {"CP": _joined([(mm(v), f"θ_rd = {sig(k, 3)}") for k, v in cp_err.items()])},
                    note="the truncation, not a formula"))
    return rows


# --- transfer: the design on other plants -------------------------------------------------------
TRANSFER_HEAD = ("plant", "controller", "max base error [rad]", "rms base error [rad]", "final base error [rad]",
                 "tracked", "snap [s]", "final branch", "place error [mm]", "peak |τ| [N m]")


def _tracked_text(r: Mapping[str, Any]) -> str:
    """``yes``, ``no`` (ran to the end, final error above the tolerance) or ``no: diverged at t s:
    reason``; missing where the row has no ``tracked``."""
    if _get(r, "failed"):
        t = _finite(_get(r, "failure_time"))
        return "no: diverged" + (f" at {t:.3g} s" if t is not None else "") + f": {_get(r, 'failure_reason') or '?'}"
    tracked = _get(r, "tracked")
    return MISSING if tracked is None else ("yes" if tracked else "no")


def _transfer_cells(r: Mapping[str, Any]) -> list[str]:
    """One row of the transfer table (keys of :data:`rsip.transfer.ROW_KEYS`) as text."""
    snap = fixed(_get(r, "snap_time"), 3) if _get(r, "snapped") else "no snap"
    branch = _get(r, "final_branch")
    ctrl = str(_get(r, "controller", default=MISSING)) + (f" ({_get(r, 'plan')} plan)" if _get(r, "plan") else "")
    return [str(_get(r, "plant", default=MISSING)), ctrl,
            sig(_get(r, "base_error_max"), 3), sig(_get(r, "base_error_rms"), 3), sig(_get(r, "base_error_final"), 3),
            _tracked_text(r), snap, MISSING if branch is None else f"{int(branch):+d}", mm(_get(r, "place_error")),
            sig(_get(r, "peak_torque"), 3)]


_MC_QUANTITIES = (("base_error_max", "max base error [rad]", 1.0), ("base_error_final", "final base error [rad]", 1.0),
                  ("snap_time", "snap time [s]", 1.0), ("place_error", "place error [mm]", 1e3))


def _monte_carlo_tables(mc: Mapping[str, Any]) -> list[tuple[str, list[str], list[list[str]], str]]:
    """The Monte Carlo study's tables (its summary, :meth:`rsip.transfer.MonteCarloStudy.summary`):
    the tracked fraction and the quantiles of each quantity, and the worst samples."""
    tol = _get(mc, "tracking_tol")
    unc = _get(mc, "uncertainty", default={})
    unc_text = ", ".join(f"{k} ~ {v[0]}({sig(v[1], 3)}, {sig(v[2], 3)})" for k, v in unc.items()
                         if isinstance(v, Sequence) and len(v) == 3) if isinstance(unc, Mapping) else MISSING
    rate = _finite(_get(mc, "success_rate"))
    note = (f"{_get(mc, 'controller', default=MISSING)} controller of {_get(mc, 'design', default=MISSING)} (fixed "
            f"design) on {_get(mc, 'samples', default=MISSING)} plants {_get(mc, 'plant', default=MISSING)} drawn from "
            f"{unc_text or MISSING} (seed {_get(mc, 'seed', default=MISSING)}); tracked: "
            + (f"{100 * rate:.1f} %" if rate is not None else MISSING)
            + f" (no divergence and final base error <= {sig(tol, 3)} rad), {_get(mc, 'n_failed', default=MISSING)} "
            "diverged. Quantiles over the samples that define the quantity.")
    head = ["quantity", "samples", "5 %", "50 %", "95 %", "max"]
    rows = []
    for key, label, scale in _MC_QUANTITIES:
        q = _get(mc, "quantiles", key, default={})
        if not isinstance(q, Mapping):
            continue

        def cell(name, q=q, scale=scale):
            v = _finite(_get(q, name))
            return MISSING if v is None else sig(v * scale, 3)

        rows.append([label, str(_get(q, "n", default=MISSING)), cell("q5"), cell("q50"), cell("q95"), cell("max")])
    tables = [("Monte Carlo transfer", head, rows, note)]
    worst = _get(mc, "worst", default=[])
    names = [k for k in unc] if isinstance(unc, Mapping) else []
    if isinstance(worst, Sequence) and worst:
        tables.append(("Monte Carlo transfer: the worst samples (each re-run from its sample_seed)",
                       ["sample", "sample_seed", *names, "tracked", "max base error [rad]", "final base error [rad]"],
                       [[str(_get(w, "sample", default=MISSING)), str(_get(w, "sample_seed", default=MISSING)),
                         *(sig(_get(w, k), 4) for k in names), _tracked_text(w), sig(_get(w, "base_error_max"), 3),
                         sig(_get(w, "base_error_final"), 3)] for w in worst if isinstance(w, Mapping)], ""))
    return tables


_DIAG_HIDDEN = ("q", "dm", "kp", "kd", "period", "observer_gain")  # the same in every record, or shapes


def _diag_text(v) -> str:
    """A diagnosis value (number, bool, list or dict of them) as short text."""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, Mapping):
        return ", ".join(f"{k} = {_diag_text(x)}" for k, x in v.items()) or MISSING
    if isinstance(v, Sequence) and not isinstance(v, str):
        return ", ".join(_diag_text(x) for x in v) or MISSING
    return sig(v, 3) if _finite(v) is not None else (MISSING if v is None else str(v))


def transfer_tables(summary: Mapping[str, Any]) -> list[tuple[str, list[str], list[list[str]], str]]:
    """The transfer section's tables ``(title, header, rows, note)``: the plant x controller rows
    (with ``tracked`` and the rms base error), the diagnosis (effective base inertia of CP, SP and
    chain(N); CP's static base-torque error at the chain's equilibria; the discrete-time stability
    limit) and the Monte Carlo study (tracked fraction, quantiles, worst samples), each where the
    run has it. Empty when the ``transfer`` stage did not run."""
    tr = _get(summary, "transfer")
    if not isinstance(tr, Mapping):
        return []
    ref = _get(tr, "reference", default={})
    note = (f"Step of {sig(_get(ref, 'amplitude'), 4)} rad at t = {sig(_get(ref, 't_step'), 3)} s, "
            f"{sig(_get(tr, 't_final'), 3)} s, kp = {sig(_get(tr, 'kp'), 3)}, kd = {sig(_get(tr, 'kd'), 3)}"
            + (f", control period {sig(_get(tr, 'control_period'), 3)} s" if _get(tr, "control_period") else "")
            + ". Max and rms base error: from 1 s after the step to the end (the jump itself does not count); "
            "tracked: the run did not diverge and its final base error is at most "
            + (f"{sig(_get(tr, 'tracking_tol'), 3)} rad" if _finite(_get(tr, "tracking_tol")) is not None
               else "the study's tracking tolerance") + ".")
    tables = [("Transfer: every controller on every plant", list(TRANSFER_HEAD),
               [_transfer_cells(r) for r in _get(tr, "rows", default=[])], note)]
    dg = _get(tr, "diagnosis", default={})
    eff = _get(dg, "effective_base_inertia")
    if isinstance(eff, Mapping) and eff:
        cols = list(dict.fromkeys(k for col in eff.values() if isinstance(col, Mapping) for k in col))
        tables.append(("Diagnosis: effective base inertia M11 − M12 M22⁻¹ M21 at the initial state [kg m²]",
                       ["J_r [kg m²]", *cols],
                       [[j, *(_diag_text(_get(col, c)) for c in cols)] for j, col in eff.items()],
                       f"at q = {_diag_text(_get(dg, 'q'))}; chain: from mj_fullM at the same shape"))
    for key, title, note2 in (
            ("static_torque_error", "Diagnosis: CP's static base torque at the chain's equilibria [N m]",
             "error = CP's G_0 + (K q)_0 − the chain's holding torque; pfl_error: the same for the collocated "
             "PFL's static feed-forward (with the coupling through M22)"),
            ("discrete_stability_limit", "Diagnosis: discrete-time stability of the sampled collocated loop",
             f"the paper's law with CP's effective base inertia (J_model) on the chain's (J_plant), sample period "
             f"{sig(_get(dg, 'period'), 3)} s; min_hub_inertia: the smallest J_r that makes it stable, max_period: "
             "the longest stable sample period")):
        recs = _get(dg, key)
        if isinstance(recs, Sequence) and not isinstance(recs, str) and recs:
            cols = [c for c in dict.fromkeys(k for r in recs if isinstance(r, Mapping) for k in r)
                    if c not in _DIAG_HIDDEN]
            tables.append((title, cols, [[_diag_text(_get(r, c)) for c in cols] for r in recs], note2))
    if len(tables) == 1:
        tables.append(("Diagnosis", ["what", "value"],
                       [["rsip.analysis.actuation", "not in this version (no diagnosis computed)"]], ""))
    mc = _get(tr, "monte_carlo")
    if isinstance(mc, Mapping):
        tables += _monte_carlo_tables(mc)
    return tables


def transfer_section_md(summary: Mapping[str, Any]) -> list[str]:
    """The transfer section of ``report.md`` (lines; none when the stage did not run)."""
    parts: list[str] = []
    for title, head, rows, note in transfer_tables(summary):
        parts += [f"## {title}" if not parts else f"### {title}", "",
                  "| " + " | ".join(_md(h) for h in head) + " |", "|" + "|".join(["---"] * len(head)) + "|"]
        parts += ["| " + " | ".join(_md(c) for c in r) + " |" for r in rows]
        parts += ["", _md(note), ""] if note else [""]
    return parts


def transfer_section_html(summary: Mapping[str, Any]) -> str:
    """The transfer section of ``index.html`` (escaped; empty when the stage did not run)."""
    out = []
    for i, (title, head, rows, note) in enumerate(transfer_tables(summary)):
        out.append(f"<h{2 if i == 0 else 3}>{html.escape(title)}</h{2 if i == 0 else 3}>")
        out.append('<table class="key"><thead><tr>' + "".join(f"<th>{html.escape(h)}</th>" for h in head)
                   + "</tr></thead><tbody>" + "".join("<tr>" + "".join(_td(c) for c in r) + "</tr>" for r in rows)
                   + "</tbody></table>")
        if note:
            out.append(f'<p class="small">{html.escape(note)}</p>')
    return "".join(out)


# --- Markdown ----------------------------------------------------------------------------------
def _md(text: str) -> str:
    """A Markdown table cell: pipes and emphasis markers escaped, one line."""
    return " ".join(str(text).split()).replace("\\", "\\\\").replace("|", "\\|").replace("*", "\\*")


def _legend() -> str:
    return (f"{MISSING}: not produced by this run (stage not run or failed) or not given by the paper. "
            "Paper values from the text of Caradonna et al., RA-L 9(6), 2024: "
            + "; ".join(f"{v.what}: {v.text} ({v.where})" for v in PAPER.values()) + ".")


def _timings(summary) -> str:
    t = _get(summary, "timings_s", default={})
    return ", ".join(f"{k} {fixed(v, 1)}" for k, v in t.items()) if t else MISSING


def report_md(*, summary: Mapping[str, Any], quick: bool, failures: Mapping[str, str],
              figures: Sequence[tuple[str, str]], videos: Sequence[tuple[str, str]]) -> str:
    """``report.md``: mode and timings, failed stages, the key numbers as a Markdown table, the
    figures (``stem.png`` beside the report) and the videos."""
    head = ["quantity", "unit", *(t for _, t in COLUMNS), "paper", "note"]
    parts = ["# rsip reproduction report", "",
             f"Mode: {'quick' if quick else 'full'}. Stage timings [s]: {_timings(summary)}.", ""]
    if failures:
        parts += ["## Failed stages", ""] + [f"- {k}: {_md(v)}" for k, v in failures.items()] + [""]
    parts += ["## Key numbers: rsip beside the paper", "",
              "| " + " | ".join(head) + " |", "|" + "|".join(["---"] * len(head)) + "|"]
    for r in key_numbers(summary):
        cells = [r.quantity, r.unit, *(r.cell(k) for k, _ in COLUMNS), r.paper, r.note or ""]
        parts.append("| " + " | ".join(_md(c) for c in cells) + " |")
    parts += ["", _md(_legend()), ""]
    parts += convergence_section_md(summary)
    parts += transfer_section_md(summary)
    parts += ["## Figures", ""]
    for stem, cap in figures:
        parts += [f"![{stem}]({stem}.png)", "", _md(cap), ""]
    if videos:
        parts += ["## Videos", ""] + [f"- [{p}]({p}): {_md(c)}" for p, c in videos] + [""]
    parts += ["All numbers: `summary.json`.", ""]
    return "\n".join(parts)


# --- HTML --------------------------------------------------------------------------------------
_CSS = ("body{font-family:sans-serif;max-width:1100px;margin:auto;padding:1em}"
        "figcaption{font-size:90%;color:#444}"
        "table.key{border-collapse:collapse;font-size:85%;margin:0.5em 0}"
        "table.key th,table.key td{border:1px solid #ccc;padding:3px 6px;vertical-align:top}"
        "table.key th{background:#f0f0f0;text-align:left}"
        "table.key td.num{text-align:right;white-space:nowrap}"
        "table.key td.paper{background:#fbf7e8}"
        "td.missing{color:#999;text-align:center}p.small{font-size:85%;color:#444}")


def _td(text: str, cls: str = "") -> str:
    classes = " ".join(c for c in (cls, "missing" if text == MISSING else "") if c)
    return f'<td class="{classes}">{html.escape(text)}</td>' if classes else f"<td>{html.escape(text)}</td>"


def key_numbers_html(summary: Mapping[str, Any]) -> str:
    """The key numbers as an HTML ``<table class="key">`` (escaped text)."""
    head = ["quantity", "unit", *(t for _, t in COLUMNS), "paper", "note"]
    out = ['<table class="key"><thead><tr>' + "".join(f"<th>{html.escape(h)}</th>" for h in head)
           + "</tr></thead><tbody>"]
    for r in key_numbers(summary):
        out.append("<tr>" + _td(r.quantity) + _td(r.unit) + "".join(_td(r.cell(k), "num") for k, _ in COLUMNS)
                   + _td(r.paper, "paper") + _td(r.note) + "</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def report_html(*, summary: Mapping[str, Any], quick: bool, failures: Mapping[str, str],
                figures: Sequence[tuple[str, str]], videos: Sequence[tuple[str, str]], out: Path) -> str:
    """``index.html``, self-contained: the figures (``out/stem.png``) and videos (``out/name``)
    embedded as base64 data; all text escaped."""
    esc = html.escape
    body = ["<h1>rsip reproduction report</h1>",
            f"<p>Mode: {'quick' if quick else 'full'}. Stage timings [s]: {esc(_timings(summary))}.</p>"]
    if failures:
        body.append("<h2>Failed stages</h2><ul>" + "".join(
            f"<li>{esc(k)}: {esc(v)}</li>" for k, v in failures.items()) + "</ul>")
    body.append("<h2>Key numbers: rsip beside the paper</h2>")
    body.append(key_numbers_html(summary))
    body.append(f'<p class="small">{esc(_legend())}</p>')
    body.append(convergence_section_html(summary))
    body.append(transfer_section_html(summary))
    body.append("<h2>Figures</h2>")
    out = Path(out)
    for stem, cap in figures:
        b64 = base64.b64encode((out / f"{stem}.png").read_bytes()).decode()
        body.append(f'<figure><img alt="{esc(stem)}" style="max-width:100%" src="data:image/png;base64,{b64}">'
                    f"<figcaption>{esc(cap)}</figcaption></figure>")
    if videos:
        body.append("<h2>Videos</h2>")
        for p, cap in videos:
            b64 = base64.b64encode((out / p).read_bytes()).decode()
            body.append(f'<figure><video controls muted style="max-width:100%" src="data:video/mp4;base64,{b64}">'
                        f"</video><figcaption>{esc(cap)}</figcaption></figure>")
    body.append("<p>All numbers: <code>summary.json</code>.</p>")
    return ("<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>rsip report</title>"
            f"<style>{_CSS}</style></head><body>" + "".join(body) + "</body></html>")


# --- the convergence study (rsip.convergence) ----------------------------------------------------
def _res_label(model, resolution) -> str:
    if model == "chain":
        return f"chain N = {resolution}"
    return "elastica" if model == "elastica" else f"{model}({resolution})"


def convergence_tables(summary: Mapping[str, Any]) -> list[tuple[str, list[str], list[list[str]]]]:
    """The convergence study's tables of a ``reproduce`` summary as ``(title, header, rows)`` of
    text: the observed orders, the blue-sky angles, the dynamics runs and the Pareto front. Empty
    when the study did not run."""
    cs = _get(summary, "convergence_study")
    if not isinstance(cs, Mapping):
        return []
    out = []
    rows = [[str(_get(r, "quantity")), str(_get(r, "model")), str(_get(r, "case")), fixed(_get(r, "order"), 2),
             sig(_get(r, "geometric_factor"), 3), str(_get(r, "n_points")),
             ", ".join(str(x) for x in _get(r, "resolutions", default=[]))]
            for r in _get(cs, "orders", default=[])]
    out.append(("Observed convergence orders (error ~ resolution^-p; CP/SP also error ~ r^n)",
                ["quantity", "model", "case", "order p", "factor r", "points", "resolutions"], rows))
    rows = [[_res_label(_get(r, "model"), _get(r, "resolution")), sig(_get(r, "dm"), 3), fixed(_get(r, "theta_star"), 6),
             sig(_get(r, "error"), 3), sig(_get(r, "wall_s"), 3)]
            for r in _get(cs, "bluesky", default=[])]
    out.append(("Blue-sky angle θ_rd*(dm) against the exact elastica",
                ["model", "dm [kg]", "θ_rd* [rad]", "error [rad]", "solve [s]"], rows))
    rows = [[str(_get(r, "scenario")), _res_label(_get(r, "model"), _get(r, "resolution")),
             mm(_get(r, "error_pre_snap")), fixed(_get(r, "snap_time"), 3), sig(_get(r, "snap_time_error"), 3),
             sig(_get(r, "cost"), 3), str(_get(r, "note", default="") or "")]
            for r in _get(cs, "dynamics", default=[])]
    out.append(("Dynamics against the reference run (tip error before the snap, snap time, cost)",
                ["run", "model", "tip error [mm]", "snap [s]", "snap error [s]", "wall / sim s", "note"], rows))
    rows = [[str(_get(r, "measure")), _res_label(_get(r, "model"), _get(r, "resolution")),
             f"{sig(_get(r, 'error'), 3)} {_get(r, 'error_unit', default='')}",
             f"{sig(_get(r, 'cost'), 3)} {_get(r, 'cost_unit', default='')}"]
            for r in _get(cs, "pareto", default=[]) if _get(r, "pareto")]
    out.append(("Pareto front: error vs cost", ["measure", "model", "error", "cost"], rows))
    return out


def _convergence_notes(summary) -> list[str]:
    cs = _get(summary, "convergence_study", default={})
    notes = list(_get(cs, "sentences", default=[]))
    for sc, v in (_get(cs, "reference", default={}) or {}).items():
        if not _get(v, "model"):
            continue
        state = "converged" if _get(v, "converged") else "NOT converged"
        label = _res_label(_get(v, "model"), _get(v, "resolution"))
        tc = _get(v, "timestep_correction")
        if _get(v, "model") == "chain" and _get(v, "pairs") is not None:
            pairs = _get(v, "pairs", default=[]) or []
            last = pairs[-1]["links"] if pairs else ["-", "-"]
            if isinstance(tc, Mapping):
                fix = (f"its timestep error taken off: 2 (x(h/2) - x(h)) at N = {_get(tc, 'used')}, "
                       f"{mm(_get(tc, 'size'))} mm, N-dependence {mm(_get(tc, 'spread'))} mm")
            else:
                fix = "its timestep error NOT taken off"
            notes.append(f"{sc} reference: {label} ({fix}), {state}: estimated tip error before the snap "
                         f"{mm(_get(v, 'self_error'))} mm (Richardson from N = {last[0]} to {last[1]}, "
                         f"observed order {fixed(_get(v, 'order'), 2)}; snap time "
                         f"{sig(_get(v, 'snap_error'), 2)} s, "
                         f"order {fixed(_get(v, 'snap_order'), 2)})")
        else:
            notes.append(f"{sc} reference: {label}, {state} (distance to {_get(v, 'next')} before the snap: "
                         f"{mm(_get(v, 'self_error'))} mm)")
    fails = _get(cs, "failures", default={}) or {}
    notes += [f"failed: {k}: {v}" for k, v in fails.items()]
    return notes


def convergence_section_md(summary: Mapping[str, Any]) -> list[str]:
    """The report's "Model hierarchy" section (Markdown lines); nothing if the study did not run."""
    tables = convergence_tables(summary)
    if not tables:
        return []
    parts = ["## Model hierarchy: CP(n), SP(n) and the chain(N) against the exact rod", ""]
    parts += [f"- {_md(n)}" for n in _convergence_notes(summary)] + [""]
    for title, head, rows in tables:
        parts += [f"**{_md(title)}**", "", "| " + " | ".join(_md(h) for h in head) + " |",
                  "|" + "|".join(["---"] * len(head)) + "|"]
        parts += ["| " + " | ".join(_md(c) for c in r) + " |" for r in rows] + [""]
    return parts


def convergence_section_html(summary: Mapping[str, Any]) -> str:
    """The "Model hierarchy" section as HTML (escaped text); empty if the study did not run."""
    tables = convergence_tables(summary)
    if not tables:
        return ""
    esc = html.escape
    body = ["<h2>Model hierarchy: CP(n), SP(n) and the chain(N) against the exact rod</h2><ul>"
            + "".join(f"<li>{esc(n)}</li>" for n in _convergence_notes(summary)) + "</ul>"]
    for title, head, rows in tables:
        body.append(f"<p><b>{esc(title)}</b></p><table class=\"key\"><thead><tr>"
                    + "".join(f"<th>{esc(h)}</th>" for h in head) + "</tr></thead><tbody>"
                    + "".join("<tr>" + "".join(_td(c) for c in r) + "</tr>" for r in rows) + "</tbody></table>")
    return "".join(body)
