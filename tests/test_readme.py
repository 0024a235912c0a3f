"""README.md's Python examples run as written (in a temporary folder)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
BLOCKS = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_readme_has_python_examples():
    """The README shows the Python API (so the test below is not vacuous)."""
    assert BLOCKS


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_readme_python_block_runs(index, tmp_path, monkeypatch, capsys):
    """Each ```python block runs; the API example writes its USD, BVH and JSON outputs."""
    monkeypatch.chdir(tmp_path)
    exec(compile(BLOCKS[index], f"README.md python block {index}", "exec"), {"__name__": "__readme__"})
    if "to_usd" in BLOCKS[index]:
        assert (tmp_path / "out.usda").stat().st_size > 0 and (tmp_path / "result.json").stat().st_size > 0
        assert list((tmp_path / "bvh").glob("*.bvh"))
        assert "3 ids" in capsys.readouterr().out
