"""docs/results.md is current: made by make experiments from the numerics of the code at hand."""

from __future__ import annotations

from pathlib import Path

from reconfig_insmc.analysis import results_doc

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "results.md"


def test_the_committed_results_page_has_the_fingerprint_of_the_code_at_hand():
    """A change of the numerics changes the fingerprint: then run make experiments again."""
    first = PAGE.read_text().splitlines()[0]
    assert first == results_doc.fingerprint_line(results_doc.numerics_fingerprint()), (
        "docs/results.md was made with other numerics: run make experiments"
    )


def test_the_page_has_every_table_make_experiments_makes():
    text = PAGE.read_text()
    for heading in ("# Results", "## Leaderboard", "## SMC's switching gain"):
        assert heading in text, heading
    for law in ("SMC", "INSMC", "PID", "ADRC"):
        assert f"| {law} |" in text, law


def test_the_fingerprint_line_names_its_run():
    line = results_doc.fingerprint_line("0" * 64)
    assert line.startswith(results_doc.MARK) and "(A, smc, 1 s)" in line and line.endswith("-->")
