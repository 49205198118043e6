"""The README's Python example runs as written (README "Python")."""

from __future__ import annotations

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_the_python_example_of_the_readme_runs(tmp_path, monkeypatch, capsys):
    text = README.read_text()
    section = text[text.index("\n## Python\n") :]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    monkeypatch.chdir(tmp_path)  # it writes runs/api-dam
    exec(compile(code, "README.md (Python)", "exec"), {})
    out = capsys.readouterr().out.splitlines()
    status, l1 = out[0].split()
    assert status == "completed" and 0.0 < float(l1) < 0.05
    assert (tmp_path / "runs" / "api-dam" / "summary.json").exists()
    t, steps, volume = (float(v) for v in out[1].split()[:3])
    assert t == 0.5 and steps > 0 and abs(volume - 0.2) < 1e-12
