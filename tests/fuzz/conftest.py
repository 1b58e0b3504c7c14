"""The fuzzing suite's figures, printed at the end of the run (its case count, how they ended)."""

from __future__ import annotations

from typing import Any

FIGURES: dict[str, Any] = {}


def pytest_terminal_summary(terminalreporter: Any) -> None:
    if FIGURES:
        terminalreporter.write_line(
            f"fuzz: {FIGURES['cases']} mutated files from {FIGURES['sources']} corpus files through import and map in "
            f"{FIGURES['seconds']:.0f} s: {FIGURES['counts']}; problems: {FIGURES['problems']}"
        )
