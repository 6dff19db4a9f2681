"""In-process CLI calls through the console script's ``main`` (no interpreter start-up per
call) and the one-line error contract."""

from __future__ import annotations

from dataclasses import dataclass

from typer.testing import CliRunner

from map_sim.cli import main

RUNNER = CliRunner()


@dataclass
class Result:
    exit_code: int
    stdout: str
    stderr: str


def invoke(*args) -> Result:
    with RUNNER.isolation() as (out, err, *_):
        code = main([str(a) for a in args])
        return Result(code, out.getvalue().decode(), err.getvalue().decode())


def assert_one_line_error(result: Result, *fragments: str, code: int = 2) -> str:
    """The command failed with ``code`` and its stderr holds exactly one ``error: ...`` line
    (and nothing but ``skipped:`` notes besides), holding every fragment; never a traceback."""
    assert result.exit_code == code, (result.exit_code, result.stdout, result.stderr)
    assert "Traceback" not in result.stderr + result.stdout
    lines = [line for line in result.stderr.splitlines() if line.strip() and not line.startswith("skipped:")]
    assert len(lines) == 1 and lines[0].startswith("error: "), lines
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    return lines[0]
