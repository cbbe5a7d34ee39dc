import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))


def pytest_terminal_summary(terminalreporter):
    """The foreign-log score table (tests/identify/test_foreign_cases.py), when it ran."""
    mod = sys.modules.get("test_foreign_cases")
    text = mod.foreign_table() if mod is not None else None
    if text:
        terminalreporter.write_sep("=", "identification on foreign logs")
        terminalreporter.write_line(text)
