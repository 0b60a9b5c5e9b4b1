"""The report of ``rsip reproduce`` (``rsip.report``) and the figures it shows first (Figs. 3b, 4, 5).

The report tests build the job's context from a summary shaped like a real quick run's (values
rounded from one), so they need no run; the figure tests use the real zero-dynamics maps.
"""

from __future__ import annotations

import math
import re
from html.parser import HTMLParser
from types import SimpleNamespace

import numpy as np
import pytest

from rsip import reproduce
from rsip.report import COLUMNS, MISSING, PAPER, key_numbers

# a summary as a quick run writes it (shapes and types from summary.json; numbers rounded)
SUMMARY = {
    "fig2": {"n_branches": 2, "folds_in_window": [], "fold_torques_wide_window": [-6.108313668, 6.108313668]},
    "fig3": {
        "cond_max": {f"{r}, {t}": {"max": v, "theta0": 0.0, "theta1": 0.0}
                     for (r, t), v in {("CP closed form", "tip"): 2.22e16, ("CP quadrature", "tip"): 1.93e17,
                                       ("SP", "tip"): 1.41e17, ("CP closed form", "rho=0.1"): 211990.2,
                                       ("CP quadrature", "rho=0.1"): 211990.2, ("SP", "rho=0.1"): 211990.2}.items()},
        "cost_us": {"CP default": {"M": 112.2, "G": 99.3, "C": 94.2, "qdd (numpy)": 216.0, "qdd (compiled)": 16.2},
                    "CP closed form": {"M": 138.8, "G": 128.6, "C": 162.8, "qdd (numpy)": None,
                                       "qdd (compiled)": None},
                    "SP": {"M": 176.3, "G": 165.2, "C": 287.6, "qdd (numpy)": 463.0, "qdd (compiled)": 19.8}},
        "cost_ratio_to_cp": {"SP": {"M": 1.571, "G": 1.663, "C": 3.054, "qdd (numpy)": 2.14, "qdd (compiled)": 1.22}},
    },
    "fig4": {"theta_star": {"CP": {"0": 1.5838501152368398, "0.3": 2.024795350382298},
                            "SP": {"0": 1.5838501152368785, "0.3": 2.0247953503824965},
                            "chain": {"0": 1.5015044885289452, "0.3": 1.8549171076800786},
                            "elastica": {"0": 1.4991606362302479, "0.3": 1.852816877482369}},
             "paper_claim_theta_star_0": math.pi / 2, "chain_links": 21},
    "fig5": {"arctan/CP": {"t_final": 24.0, "tip_final": [0.4512, 0.2416], "snap_times": []},
             "arctan/chain": {"t_final": 24.0, "tip_final": [0.3579, 0.2743], "snap_times": []},
             "step/CP": {"t_final": 24.0, "tip_final": [-0.7654, -0.585], "snap_times": [17.226519824597293]},
             "step/SP": {"t_final": 20.0, "tip_final": [-0.2977, -0.8448], "snap_times": [17.22651982459736]},
             "step/chain": {"t_final": 24.0, "tip_final": [-0.619, -0.7179], "snap_times": [17.055010680846774]},
             "shapes_t": {"arctan": 24.0, "step": 20.0},
             "step CP-SP state difference": {"t": 20.0, "max_abs": 4.837e-09}},
    "pick_place": {"CP": {"plan": {"m_obj": 0.3, "a": 4.0, "t_act": 8.0}, "snap_time": 47.53435499235815,
                          "snap_lag": 2.285962142434798, "n_snaps": 1, "place_error": 0.21487746503239616,
                          "settled_place_error_10s": 0.06917396568309413, "tip_final": [0.048, -0.9366],
                          "controller": {"near_singular_intervals": [[47.4, 47.5]]}},
                   "chain": {"snap_times": [45.84165637721479], "place_error": 0.14336099947809686,
                             "final_tip": [0.1212, -0.9514]}},
    "convergence": {"rows": [{"theta_rd": 0.5, "n": 40, "err": 5.0e-4, "cp_err": 0.03725},
                             {"theta_rd": 2.0, "n": 40, "err": 2.3e-4, "cp_err": 0.01316}],
                    "observed_order": {"0.5": 2.0794572544546712, "2": 2.075976958250821}},
    "timings_s": {"fig2": 2.8, "fig3": 3.9}, "failures": {}, "quick": True,
}


def _ctx(tmp_path, summary, *, failures=None):
    ctx = reproduce._Ctx(out=tmp_path, quick=True, t0=0.0, summary=dict(summary))
    ctx.failures.update(failures or {})
    return ctx


class _Page(HTMLParser):
    """Collects the text, the tables (rows of cell texts) and checks that tags nest."""

    VOID = frozenset({"meta", "img", "br", "hr", "link", "source", "input"})

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.stack, self.errors, self.text, self.tables = [], [], [], []
        self._cell = None

    def handle_starttag(self, tag, attrs):
        if tag in self.VOID:
            return
        self.stack.append(tag)
        if tag == "table":
            self.tables.append([])
        elif tag == "tr" and self.tables:
            self.tables[-1].append([])
        elif tag in ("td", "th"):
            self._cell = []

    def handle_endtag(self, tag):
        if tag in self.VOID:
            return
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"</{tag}> closes {self.stack[-1:] or 'nothing'}")
            return
        self.stack.pop()
        if tag in ("td", "th") and self._cell is not None:
            self.tables[-1][-1].append("".join(self._cell).strip())
            self._cell = None

    def handle_data(self, data):
        self.text.append(data)
        if self._cell is not None:
            self._cell.append(data)


def _parse(page: str) -> _Page:
    parser = _Page()
    parser.feed(page)
    parser.close()
    assert not parser.errors and not parser.stack, (parser.errors, parser.stack)
    return parser


PYTHON_REPRS = [r"\*\*", r"\[\]", r"\{'", r"'\}", r"\barray\(", r"np\.float", r"\bNone\b", r"\bnan\b",
                r"\binf\b", r"\d\.\d{9,}"]


def _key_table(page: _Page):
    tables = [t for t in page.tables if t and t[0][:2] == ["quantity", "unit"]]
    assert len(tables) == 1, "the key numbers must be one table with a quantity and a unit column"
    return tables[0]


def test_html_key_numbers_are_an_escaped_table_with_units(tmp_path):
    page_text = reproduce._report_html(_ctx(tmp_path, SUMMARY))
    page = _parse(page_text)
    text = "".join(page.text)
    for pat in PYTHON_REPRS:  # no Markdown emphasis, no Python lists/dicts/reprs, no 16-digit floats
        assert not re.search(pat, text), f"{pat!r} in the page: {re.search(pat, text).group(0)!r}"
    table = _key_table(page)
    head, rows = table[0], {r[0]: r for r in table[1:]}
    assert head == ["quantity", "unit", *(t for _, t in COLUMNS), "paper", "note"]
    assert all(len(r) == len(head) for r in table)
    col = {name: head.index(name) for name in head}
    bsa = rows["Blue-sky angle θ_rd*(0)"]
    assert bsa[col["unit"]] == "rad" and bsa[col["CP"]] == "1.583850" and bsa[col["exact elastica"]] == "1.499161"
    assert "π/2" in bsa[col["paper"]] and "1.570796" in bsa[col["paper"]]
    step = rows["Fig. 5, step reference: snap time"]
    assert step[col["unit"]] == "s" and step[col["CP"]] == "17.227" and step[col["paper"]] == "snaps"
    arctan = rows["Fig. 5, arctan reference: snap time"]
    assert arctan[col["CP"]] == "no snap" and arctan[col["SP"]] == MISSING and arctan[col["paper"]] == "no snap"
    fd = rows["Time per call: forward dynamics, compiled (Fig. 3b)"]
    assert fd[col["unit"]] == "µs" and fd[col["CP"]].startswith("16.2") and fd[col["SP"]] == "19.8"
    ratio = rows["Cost ratio SP / CP: M (Fig. 3b)"]
    assert "1.865" in ratio[col["paper"]] and ratio[col["SP"]] == "1.57"
    assert rows["Pick and place: place error (tip at the end vs place point)"][col["unit"]] == "mm"
    assert rows["Pick and place: place error (tip at the end vs place point)"][col["CP"]] == "214.88"
    units = {r[col["unit"]] for r in table[1:]}
    assert {"rad", "s", "µs", "mm", "N m"} <= units and "" not in units


def test_html_escapes_text(tmp_path):
    ctx = _ctx(tmp_path, SUMMARY, failures={"fig9": "ValueError: a <b>bold</b> & 'quoted' claim"})
    page_text = reproduce._report_html(ctx)
    assert "<b>bold</b>" not in page_text and "&lt;b&gt;bold&lt;/b&gt; &amp;" in page_text
    _parse(page_text)


@pytest.mark.parametrize("summary", [{}, {"fig4": SUMMARY["fig4"]}, {"fig5": {"step/CP": {"snap_times": []}}},
                                     {k: v for k, v in SUMMARY.items() if k != "fig3"}])
def test_missing_stages_leave_dashes(tmp_path, summary):
    ctx = _ctx(tmp_path, summary, failures={"fig3": "RsipError: boom"})
    page = _parse(reproduce._report_html(ctx))
    table = _key_table(page)
    cells = [c for r in table[1:] for c in r[2:2 + len(COLUMNS)]]
    assert MISSING in cells
    text = "".join(page.text)
    assert not any(re.search(p, text) for p in PYTHON_REPRS)
    md = reproduce._report_md(ctx)
    assert "## Failed stages" in md and "Blue-sky angle" in md
    if not summary:
        assert all(c == MISSING for c in cells)


def _md_cells(line: str) -> list[str]:
    return [c.strip() for c in re.split(r"(?<!\\)\|", line.strip())[1:-1]]


def test_markdown_report_has_a_proper_table(tmp_path):
    md = reproduce._report_md(_ctx(tmp_path, SUMMARY))
    lines = md.splitlines()
    start = lines.index("| " + " | ".join(["quantity", "unit", *(t for _, t in COLUMNS), "paper", "note"]) + " |")
    assert re.fullmatch(r"\|(---\|)+", lines[start + 1])
    body = []
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        body.append(_md_cells(line))
    assert len(body) == len(key_numbers(SUMMARY)) and all(len(r) == len(_md_cells(lines[start])) for r in body)
    assert ["Blue-sky angle θ_rd\\*(0)", "rad", "1.583850", "1.583850", "1.501504", "1.499161",
            PAPER["theta_star_0"].text] == body[0][:7]
    assert "snaps at []" not in md and "{'" not in md and "**" not in md


def test_numbers_have_sensible_digits():
    from rsip.report import fixed, sig

    assert sig(2.224e16, 2) == "2.2e16" and sig(211990.17, 2) == "2.1e5" and sig(4.84e-9, 2) == "4.8e-9"
    assert sig(112.239) == "112" and sig(1450.3) == "1450" and sig(16.23) == "16.2" and sig(float("nan")) == MISSING and sig(None) == MISSING
    assert fixed(17.226519824597293, 3) == "17.227" and fixed("x", 2) == MISSING


# --- Fig. 3(b): both backends and the paper's ratios ---------------------------------------------
def test_evaluation_cost_times_both_backends():
    from rsip.analysis import evaluation_cost
    from rsip.models.cp import CurvatureModel
    from rsip.params import PAPER as P

    cp, cf = CurvatureModel(P), CurvatureModel(P, route="closed_form")
    table = evaluation_cost({"CP": cp, "CF": cf}, n_configs=3, repeat=1,
                            backends={"CP": ("numpy", "compiled")})
    assert table.terms == ("M", "G", "C", "qdd (numpy)", "qdd (compiled)")
    assert np.all(np.isfinite(table.seconds[0])) and np.all(np.isnan(table.seconds[1, 3:]))
    assert "CF / compiled" in table.meta["unavailable"]
    with pytest.raises(ValueError, match="'gpu'"):
        evaluation_cost({"CP": cp}, n_configs=1, repeat=1, backends=("gpu",))
    with pytest.raises(ValueError, match="unknown model label"):
        evaluation_cost({"CP": cp}, n_configs=1, repeat=1, backends={"SP": ("numpy",)})
    with pytest.raises(TypeError, match="engines"):
        evaluation_cost({"CP": cp}, n_configs=1, repeat=1, engines=("numpy",))


def test_fig3b_shows_compiled_and_paper_ratios():
    from rsip.analysis.conditioning import CostTable
    from rsip.figures import fig3b_cost

    sec = 1e-6 * np.array([[112.0, 99.0, 94.0, 216.0, 16.2], [139.0, 129.0, 163.0, np.nan, np.nan],
                           [176.0, 165.0, 288.0, 463.0, 19.8]])
    cost = CostTable(labels=("CP default", "CP closed form", "SP"),
                     terms=("M", "G", "C", "qdd (numpy)", "qdd (compiled)"), seconds=sec, spread=0 * sec)
    fig, data = fig3b_cost(cost, paper_ratios={"SP": {"M": 1.8649, "G": 2.3825}}, paper_note="paper")
    ax, axr = fig.axes[:2]
    heights = sorted(round(p.get_height(), 1) for p in ax.patches)
    assert 16.2 in heights and 19.8 in heights  # the compiled backend is drawn, not only numpy
    stars = [ln for ln in axr.lines if ln.get_marker() == "*"]
    assert sorted(round(float(ln.get_ydata()[0]), 4) for ln in stars) == [1.8649, 2.3825]
    assert ax.get_yscale() == "log"
    np.testing.assert_allclose(data["ratio"][2, 0], 176.0 / 112.0)


# --- Fig. 4: folds on their branches, legend clear of the data -----------------------------------
@pytest.fixture(scope="module")
def zd_maps():
    from rsip.analysis import trace_zero_dynamics
    from rsip.models.cp import CurvatureModel
    from rsip.params import PAPER as P

    cp = CurvatureModel(P)
    return {dm: trace_zero_dynamics(cp, dm=dm) for dm in (0.0, 0.3)}


def test_fig4_marks_folds_where_they_lie(zd_maps):
    from rsip.figures import fig4_zero_dynamics

    folds = {"CP": {dm: [(f.value, f.q[1], f.q[2]) for f in m.folds] for dm, m in zd_maps.items()}}
    critical = {"CP": {dm: max(f.value for f in m.folds) for dm, m in zd_maps.items()},
                "chain": {0.0: 1.5015}}  # no fold points: its angle goes on the axis
    fig, _ = fig4_zero_dynamics(zd_maps, critical=critical, folds=folds)
    fig.canvas.draw()
    pts = np.array([p for per in folds["CP"].values() for p in per])
    for k, ax in enumerate(fig.axes[:2]):
        marks = [ln for ln in ax.lines if ln.get_marker() == "o" and ln.get_transform() == ax.transData]
        assert len(marks) == 1
        xy = np.column_stack([marks[0].get_xdata(), marks[0].get_ydata()])
        np.testing.assert_allclose(xy, pts[:, [0, 1 + k]])
        for x, y in xy:  # on a branch of its payload: within plotting resolution of a branch point
            d = min(np.min(np.hypot(b.value - x, b.q[:, 1 + k] - y)) for m in zd_maps.values() for b in m.branches)
            assert d < 0.05, (x, y, d)
    # the legend is outside both axes: no overlap with any data area
    assert all(ax.get_legend() is None for ax in fig.axes)
    (leg,) = fig.legends
    lb = leg.get_window_extent()
    for ax in fig.axes[:2]:
        assert not lb.overlaps(ax.get_window_extent()), "the legend covers an axes"


# --- Fig. 5: shapes at a common time ---------------------------------------------------------------
def test_fig5_shapes_compared_at_the_latest_common_time():
    class Model:  # backbone that remembers which state it drew
        def backbone(self, q, s):
            return np.column_stack([np.full_like(s, q[0]), s])

    class Chain:
        def backbone(self, qpos):
            return np.array([[qpos[0], 0.0], [qpos[0], 1.0]])

    t24, t20 = np.round(np.arange(0, 2401) * 0.01, 10), np.round(np.arange(0, 2001) * 0.01, 10)
    runs = {("step", "CP"): SimpleNamespace(t=t24, q=t24[:, None] * [1, 0, 0]),
            ("step", "SP"): SimpleNamespace(t=t20, q=t20[:, None] * [1, 0, 0]),
            ("step", "chain"): SimpleNamespace(t=t24, qpos=t24[:, None] * np.ones(21)),
            ("arctan", "CP"): SimpleNamespace(t=t24, q=t24[:, None] * [1, 0, 0])}
    finals, when = reproduce._common_shapes(runs, {"CP": Model(), "SP": Model()}, Chain())
    assert when == {"arctan": 24.0, "step": 20.0}
    for key in (("step", "CP"), ("step", "SP"), ("step", "chain")):
        assert finals[key][0, 0] == pytest.approx(20.0), key  # every step shape drawn at t = 20 s
    assert finals[("arctan", "CP")][0, 0] == pytest.approx(24.0)


def test_fig5_titles_state_the_time():
    from rsip.figures import fig5_closed_loop

    t = np.linspace(0, 20, 5)
    tr = SimpleNamespace(t=t, q=np.zeros((5, 3)))
    bb = np.zeros((3, 2))
    fig, _ = fig5_closed_loop({("step", "CP"): tr, ("step", "SP"): tr}, finals={("step", "CP"): bb, ("step", "SP"): bb},
                              final_times={"step": 20.0})
    assert fig.axes[3].get_title() == "shapes at t = 20 s"
