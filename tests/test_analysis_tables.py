"""Tables 2-5 and Figs. 8-11 on simulated runs of experiment 1 (33 participants) and 2 (30), checked against scipy."""

from __future__ import annotations

import math
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from analysis.data import load_trials
from analysis.tables import TABLES, comparison_frame, paper_layout, specs_for
from thaumatrope.cli import main

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def studies(tmp_path_factory) -> dict[str, Path]:
    """Simulated study databases of both experiments (stand-in phantoms for missing scans)."""
    folder = tmp_path_factory.mktemp("studies")
    paths = {}
    for name in ("experiment1", "experiment2"):
        paths[name] = folder / f"{name}.db"
        assert main(["run", str(ROOT / "protocols" / f"{name}.toml"), "--simulate-study", "--stand-in",
                     "--data", str(paths[name])]) == 0
    return paths


def scipy_rows(path: Path, dataset: str, condition: str, column: str) -> np.ndarray:
    """A dataset's trial values in one condition (practice never analysed), read straight from SQLite."""
    with sqlite3.connect(f"file:{path}?mode=ro", uri=True) as db:
        rows = db.execute(
            f"SELECT {column} FROM trials WHERE dataset = ? AND condition = ? AND practice = 0", (dataset, condition)
        )
        return np.array([r[0] for r in rows], dtype=float)


@pytest.mark.parametrize("name, participants", [("experiment1", 33), ("experiment2", 30)])
def test_tables_match_scipy(studies, name, participants):
    data = load_trials(studies[name])
    assert data.frame["participant_id"].nunique() == participants and not data.bad_rows
    specs = specs_for(data)
    assert [s.name for s in specs] == (["table2", "table3"] if name == "experiment1" else ["table4", "table5"])
    for spec in specs:
        table = comparison_frame(data, spec).set_index("dataset")
        assert list(table.index) == ["Frog", "Engine", "Head", "Brain", "Bonsai", "Chest"]
        for dataset, row in table.iterrows():
            x = scipy_rows(studies[name], dataset, spec.x, spec.measure)
            y = scipy_rows(studies[name], dataset, spec.y, spec.measure)
            student = stats.ttest_ind(x, y, alternative=spec.alternative)
            welch = stats.ttest_ind(x, y, equal_var=False, alternative=spec.alternative)
            assert row["dof"] == 2 * participants - 2 == len(x) + len(y) - 2
            assert math.isclose(row["T"], student.statistic, rel_tol=1e-9)
            assert math.isclose(row["p"], student.pvalue, rel_tol=1e-9)
            assert math.isclose(row["welch_T"], welch.statistic, rel_tol=1e-9)
            assert math.isclose(row["welch_p"], welch.pvalue, rel_tol=1e-9)
            assert math.isclose(row["mean_x"], x.mean()) and math.isclose(row["mean_y"], y.mean())
        layout = paper_layout(comparison_frame(data, spec), spec)
        assert layout.loc["df"].tolist() == [str(2 * participants - 2)] * 6


def test_table4_reports_t_positive_for_static_above_thaumatrope(studies):
    data = load_trials(studies["experiment2"])
    spec = next(s for s in TABLES if s.name == "table4")
    row = comparison_frame(data, spec).iloc[0]
    static = scipy_rows(studies["experiment2"], row["dataset"], "static", "rating")
    ours = scipy_rows(studies["experiment2"], row["dataset"], "thaumatrope", "rating")
    assert np.sign(row["T"]) == np.sign(static.mean() - ours.mean())
    assert math.isclose(row["p"], stats.ttest_ind(ours, static, alternative="less").pvalue, rel_tol=1e-9)


def test_csv_export_gives_the_same_tables(studies, tmp_path):
    csv = tmp_path / "e1.csv"
    assert main(["export", str(studies["experiment1"]), "--csv", str(csv)]) == 0
    from_db, from_csv = load_trials(studies["experiment1"]), load_trials(csv)
    for spec in specs_for(from_db):
        a, b = comparison_frame(from_db, spec), comparison_frame(from_csv, spec)
        assert np.allclose(a["T"], b["T"]) and np.allclose(a["p"], b["p"])


def test_analyze_writes_tables_figures_and_report(studies, tmp_path, capsys):
    out = tmp_path / "analysis"
    assert main(["analyze", str(studies["experiment1"]), str(studies["experiment2"]), "--out", str(out)]) == 0
    for table in ("table2", "table3", "table4", "table5"):
        for suffix in (".csv", ".md", ".tex"):
            assert (out / f"{table}{suffix}").stat().st_size > 0
    for figure in ("fig8", "fig9", "fig10", "fig11"):
        assert (out / f"{figure}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert "<svg" in (out / f"{figure}.svg").read_text()
    report = (out / "report.html").read_text()
    assert "SIMULATED participants" in report and report.count('src="data:image/png;base64,') == 12
    assert load_trials(studies["experiment1"]).protocol_sha256[0] in report
    assert f"report: {out / 'report.html'}" in capsys.readouterr().out
    assert "\\toprule" in (out / "table3.tex").read_text()
