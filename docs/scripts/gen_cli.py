"""The command-line reference, generated at build time from the three tools' argparse parsers
(mkdocs-gen-files), so that it cannot drift from the code."""

from __future__ import annotations

import argparse
import os

import mkdocs_gen_files

os.environ.setdefault("COLUMNS", "110")  # argparse wraps help to the terminal's width: the same on every machine

from gcs.cli import build_parser as gcs_parser  # noqa: E402
from planner.cli import build_parser as planner_parser  # noqa: E402
from sim_vehicles.cli import build_parser as vehicles_parser  # noqa: E402


def subcommands(parser: argparse.ArgumentParser, path: str):
    """(command line, parser) of `parser` and of every sub-command below it, depth first."""
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from subcommands(sub, f"{path} {name}")


def page() -> str:
    parts = ["# Command-line reference\n",
             "Generated from the parsers when the site is built: what `--help` prints, for every command.\n"]
    for tool, build in (("gcs", gcs_parser), ("sim-vehicles", vehicles_parser), ("planner", planner_parser)):
        parser = build()
        parser.prog = tool
        for path, sub in subcommands(parser, tool):
            sub.prog = path
            parts.append(f"\n## `{path}`\n\n```text\n{sub.format_help().rstrip()}\n```\n")
    return "".join(parts)


with mkdocs_gen_files.open("cli.md", "w") as f:
    f.write(page())
