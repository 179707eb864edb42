"""The README's Python code blocks run exactly as written, one after the other in one namespace
(the planning block uses the memory the quick start made), in a scratch folder."""

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def blocks():
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_readme_python_blocks_run(tmp_path, monkeypatch):
    code = blocks()
    assert len(code) >= 2
    monkeypatch.chdir(tmp_path)
    ns: dict = {"__name__": "__readme__"}
    for i, block in enumerate(code):
        exec(compile(block, f"README.md python block {i + 1}", "exec"), ns)
    assert (tmp_path / "map.db").is_file()
    assert len(ns["mem"].place_ids()) > 10 and ns["p"].ok and ns["g"].number_of_nodes() > 10
