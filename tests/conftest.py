import pytest

from commplan_study.domains.kitchen import models


@pytest.fixture(scope="session")
def task():
    return models.default_task()


@pytest.fixture(scope="session")
def comm_model():
    return models.default_comm()


def pytest_terminal_summary(terminalreporter):
    """One line saying whether the R-comparison tests ran (CI's log must show they did, not that
    they skipped): their outcomes, and the R they ran against."""
    counts = {}
    for outcome in ("passed", "failed", "error", "skipped"):
        for rep in terminalreporter.stats.get(outcome, []):
            if getattr(rep, "nodeid", "").startswith("tests/test_against_r.py") and (
                rep.when == "call" or outcome == "skipped" or rep.failed
            ):
                counts[outcome] = counts.get(outcome, 0) + 1
    if not counts:
        return
    import subprocess

    try:
        r = subprocess.run(["Rscript", "--version"], capture_output=True, text=True, timeout=30)
        version = (r.stdout or r.stderr).strip().splitlines()[0]
    except (OSError, IndexError, subprocess.SubprocessError):
        version = "Rscript not found"
    said = ", ".join(f"{n} {k}" for k, n in counts.items())
    terminalreporter.write_line(f"R-comparison tests (tests/test_against_r.py): {said}; {version}")
