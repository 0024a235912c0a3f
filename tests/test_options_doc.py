"""docs/OPTIONS.md lists every option and every tracker setting, as the parser and TrackerConfig have them."""

from __future__ import annotations

from pathlib import Path

from wtrack.config import TrackerConfig
from wtrack.options_doc import options_markdown

PAGE = Path(__file__).resolve().parents[1] / "docs" / "OPTIONS.md"


def test_the_options_page_is_current():
    text = options_markdown()
    assert PAGE.read_text() == text, "docs/OPTIONS.md is stale: python -m wtrack.options_doc > docs/OPTIONS.md"
    for option in ("--offline", "--set", "--ids", "--frames", "--formats", "--min-track-frames", "--camera"):
        assert f"`{option}`" in text
    for name in TrackerConfig.field_names():
        assert f"| `{name}` |" in text
