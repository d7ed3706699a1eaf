"""docs/streaming.md: every python block runs as written, in order, in a fresh folder, on the real head file."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

PAGE = Path(__file__).resolve().parents[1] / "docs" / "streaming.md"


def test_every_snippet_of_the_streaming_page_runs(tmp_path, monkeypatch, head_txt, capsys):
    blocks = re.findall(r"```python\n(.*?)```", PAGE.read_text(), flags=re.S)
    assert len(blocks) == 3
    monkeypatch.chdir(tmp_path)
    namespace = {"FEED": str(head_txt)}
    for number, block in enumerate(blocks, start=1):
        try:
            exec(compile(block, f"docs/streaming.md block {number}", "exec"), namespace)
        except Exception as error:  # pragma: no cover - the failure message names the block
            pytest.fail(f"docs/streaming.md block {number} failed: {error!r}\n{block}")
    printed = capsys.readouterr().out
    assert "vehicle 7: position (nan, 10.0) is not finite" in printed and "vehicle 7: lane 2.5" in printed
    assert "frame 9223372036854775808: frame numbers run from 0" in printed and "frame '441'" in printed
    assert "stream minus batch" in printed
