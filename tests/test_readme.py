"""The README's two set-up commands are what CI and users actually run."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def readme_commands() -> list[str]:
    return re.findall(r"```bash\n(.+?)\n```", (ROOT / "README.md").read_text())[:2]


def test_readme_top_has_the_two_commands():
    install_run, install_test = readme_commands()
    assert "map-sim bench --scenario intersection" in install_run
    assert "constraints.txt" in install_run and "constraints.txt" in install_test
    assert "pytest" in install_test


def test_ci_runs_the_readme_test_command():
    assert readme_commands()[1] in (ROOT / ".ci" / "run").read_text().splitlines()


def test_torch_is_pinned_to_the_cpu_wheel():
    assert "torch==2.13.0" in (ROOT / "constraints.txt").read_text().splitlines()


def test_map_sim_never_imports_torch_or_policies_at_module_level():
    import subprocess
    import sys

    code = (
        "import sys, pkgutil, importlib, map_sim\n"
        "skip = {'map_sim.record.rerun'}\n"
        "for m in pkgutil.walk_packages(map_sim.__path__, 'map_sim.'):\n"
        "    if m.name not in skip: importlib.import_module(m.name)\n"
        "bad = [n for n in ('torch', 'policies') if n in sys.modules]\n"
        "assert not bad, bad"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
