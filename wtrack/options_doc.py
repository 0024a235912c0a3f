"""docs/OPTIONS.md: every command-line option and every tracker setting, generated from the parser and from
:class:`wtrack.TrackerConfig` (``python -m wtrack.options_doc > docs/OPTIONS.md``; a test keeps the page current)."""

from __future__ import annotations

import argparse

from .cli import build_parser
from .config import config_fields


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, tuple[argparse.ArgumentParser, str]]:
    """Each subcommand's parser and one-line help (argparse keeps them here; there is no public accessor)."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help or "" for a in action._choices_actions}
            return {name: (sub, helps.get(name, "")) for name, sub in action.choices.items()}
    return {}


def _cell(text: str) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def options_markdown() -> str:
    """The Markdown of docs/OPTIONS.md."""
    parser = build_parser()
    lines = ["# Command-line options", "",
             "Generated from the parser (`python -m wtrack.options_doc > docs/OPTIONS.md`); `wtrack COMMAND --help` "
             "prints the same.", ""]  # fmt: skip
    for name, (sub, text) in _subparsers(parser).items():
        lines += [f"## `wtrack {name}`", "", _cell(text[:1].upper() + text[1:]) + ".", "",
                  "| option | default | meaning |", "|---|---|---|"]  # fmt: skip
        for a in sub._actions:
            if isinstance(a, argparse._HelpAction):
                continue
            flags = ", ".join(f"`{o}`" for o in a.option_strings) or f"`{a.dest}` (positional)"
            if a.metavar and a.option_strings:
                flags += f" `{a.metavar if isinstance(a.metavar, str) else ' '.join(a.metavar)}`"
            default = "" if a.default in (None, False, argparse.SUPPRESS) else f"`{a.default}`"
            if "/" in str(a.default):  # a path made from where the package is installed: say what it is
                default = "`../shared` beside the checkout"
            if a.choices and not isinstance(a, argparse._SubParsersAction):
                default += f" (one of {', '.join(map(str, a.choices))})"
            lines.append(f"| {flags} | {default} | {_cell(a.help or '')} |")
        lines.append("")
    lines += ["## Tracker settings (`--set KEY=VALUE`)", "",
              "Applied after `--preset` and `--height`; `--help-config` lists them too.", "",
              "| setting | type | default | meaning |", "|---|---|---|---|"]  # fmt: skip
    for name, kind, default, doc in config_fields():
        lines.append(f"| `{name}` | {kind} | `{default}` | {_cell(doc)} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(options_markdown(), end="")
