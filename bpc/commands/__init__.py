"""Every `bpc` command: its options (an argparse sub-parser) and its body's entry, one module each.

Each module has ``add_parser(subparsers)`` and ``execute(args) -> int``.  ``execute`` turns the parsed
command line into the command's frozen options record and calls the body with it: the bodies (here,
in verify/report.py for the checker, in runtime/cli_run.py for `bpc run`) never see an argparse
Namespace, and verify/ and runtime/ import no argparse.  :mod:`bpc.cli` assembles the parser from
:data:`COMMANDS` and maps what escapes to an exit code.

Start-up: importing a command module imports argparse and plain Python only (`bpc --version` and
`bpc --help` build every parser); each body's imports happen inside ``execute``.  That is why the
records here are ``typing.NamedTuple`` (immutable and typed like a frozen dataclass): the
``dataclasses`` module imports ``inspect``, ``ast`` and ``tokenize``, 5 ms of every `bpc --version`.
"""

from __future__ import annotations

import importlib
from types import ModuleType

#: command name -> its module under bpc.commands, in the order `bpc --help` lists them
COMMANDS = {"check": "check", "run": "run", "sweep": "sweep", "experiment": "experiment", "train": "train",
            "fmt": "fmt", "graph": "graph", "lsp": "lsp"}


def command_module(name: str) -> ModuleType:
    """The module of the command ``name`` (one of :data:`COMMANDS`)."""
    return importlib.import_module(f"{__name__}.{COMMANDS[name]}")
