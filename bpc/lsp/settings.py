"""The language server's settings: the client's (initializationOptions, `workspace/didChangeConfiguration`)
and a project's `bpc.toml`, the nearest one in the document's folder or a folder above it.

`bpc.toml` (docs/editors.md)::

    [set]                 # the `--set` overrides: what hover shows and what the check on save uses
    FRONT = 0.3
    [lsp]
    check_on_save = true
    check_timeout = 5     # seconds the check on save may take (`bpc check --timeout`)
    debounce = 0.1        # seconds of quiet after a keystroke before the diagnostics are redone

The client's settings use the same names in camelCase under `bpc` (`set`, `checkOnSave`,
`checkTimeout`, `debounce`); the file's values win over the client's, key by key, because the file
belongs to the project and the client's settings to one user.
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from ..compiler.diagnostics import Diagnostic, Span, error
from ..compiler.errors import InputError
from ..compiler.semantics import parse_override
from ..compiler.types import Value

FILE_NAME = "bpc.toml"
DEFAULT_CHECK_TIMEOUT = 5.0
DEFAULT_DEBOUNCE = 0.1


@dataclass(frozen=True)
class Settings:
    """What the server does for one document: the const overrides, whether and how long to check on
    save, and how long to wait after typing before the diagnostics are redone."""

    sets: Mapping[str, Value] = field(default_factory=dict)
    check_on_save: bool = True
    check_timeout: float = DEFAULT_CHECK_TIMEOUT
    debounce: float = DEFAULT_DEBOUNCE
    #: where the overrides came from, for hover ("set in /path/bpc.toml")
    origin: Mapping[str, str] = field(default_factory=dict)

    def set_args(self) -> list[str]:
        """The overrides as `bpc check` options."""
        from ..compiler.semantics import show

        out: list[str] = []
        for name, v in self.sets.items():
            out += ["--set", f"{name}={'true' if v is True else 'false' if v is False else show(v)}"]
        return out


class SettingsError(InputError, ValueError):
    """A setting that cannot be used (exit 2 if it ever reached the CLI); ``diagnostic`` says where and why."""

    def __init__(self, diagnostic: Diagnostic) -> None:
        super().__init__(diagnostic.message)
        self.diagnostic = diagnostic


def _override(name: str, value: Any, where: Span) -> Value:
    if isinstance(value, bool):
        return value
    if isinstance(value, (int, float, str)) and not isinstance(value, bool):
        try:
            return parse_override(str(value))
        except ValueError as exc:
            raise SettingsError(error("settings", f"set {name}: {exc}", where,
                                      help="give a number, `true` or `false`")) from None
    raise SettingsError(error("settings", f"set {name}: {value!r} is not a number, `true` or `false`", where,
                              help="give a number, `true` or `false`"))


def _number(key: str, value: Any, where: Span, *, low: float = 0.0) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not low <= value < 1e9:
        raise SettingsError(error("settings", f"{key} must be a number of seconds (at least {low:g}), got {value!r}",
                                  where, help=f"e.g. {key} = 5"))
    return float(value)


def _flag(key: str, value: Any, where: Span) -> bool:
    if not isinstance(value, bool):
        raise SettingsError(error("settings", f"{key} must be true or false, got {value!r}", where,
                                  help=f"e.g. {key} = true"))
    return value


def from_client(options: Any, base: Settings | None = None) -> Settings:
    """The client's settings (a JSON object, the `bpc` section or the whole); unknown keys are ignored
    (clients send their own), a bad value is a :class:`SettingsError`."""
    s = base or Settings()
    if not isinstance(options, Mapping):
        return s
    opts = options.get("bpc", options)
    if not isinstance(opts, Mapping):
        return s
    where = Span("<client settings>", 0, 0, 0, 0)
    sets = dict(s.sets)
    origin = dict(s.origin)
    raw = opts.get("set", {})
    items: list[tuple[str, Any]] = []
    if isinstance(raw, Mapping):
        items = list(raw.items())
    elif isinstance(raw, list):                    # ["FRONT=0.3", ...], as on the command line
        for item in raw:
            name, eq, value = str(item).partition("=")
            if not eq:
                raise SettingsError(error("settings", f"set: expected NAME=VALUE, got `{item}`", where,
                                          help="e.g. \"FRONT=0.3\""))
            items.append((name.strip(), value))
    for name, value in items:
        sets[str(name)] = _override(str(name), value, where)
        origin[str(name)] = "the editor's settings"
    return _options(replace(s, sets=sets, origin=origin), opts, where, client=True)


#: the server's options: the Settings field (and its key in `bpc.toml`'s [lsp]) -> the client's key
_OPTIONS = {"check_on_save": "checkOnSave", "check_timeout": "checkTimeout", "debounce": "debounce"}


def _options(s: Settings, table: Mapping[str, Any], where: Span, *, client: bool) -> Settings:
    """``s`` with the options ``table`` gives (the client's keys, or `bpc.toml`'s)."""
    for name, client_key in _OPTIONS.items():
        key = client_key if client else name
        if key not in table:
            continue
        if name == "check_on_save":
            s = replace(s, check_on_save=_flag(key, table[key], where))
        elif name == "check_timeout":
            s = replace(s, check_timeout=_number(key, table[key], where, low=0.1))
        else:
            s = replace(s, debounce=_number(key, table[key], where))
    return s


def find_file(document: Path) -> Path | None:
    """The nearest `bpc.toml` in the document's folder or a folder above it."""
    for folder in document.resolve().parents:
        candidate = folder / FILE_NAME
        if candidate.is_file():
            return candidate
    return None


def for_document(document: Path, client: Settings) -> Settings:
    """The settings of one document: the client's, with its project's `bpc.toml` over them."""
    path = find_file(document)
    if path is None:
        return client
    whole = Span(str(path), 0, 0, 0, 0)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise SettingsError(error("settings", f"cannot read {path}: {exc.strerror}", whole)) from None
    except UnicodeDecodeError:
        raise SettingsError(error("settings", f"{path} is not valid UTF-8", whole, help="save it as UTF-8")) from None
    except tomllib.TOMLDecodeError as exc:
        at = re.search(r"\(at line (\d+), column (\d+)\)", str(exc))
        line, col = (int(at[1]), int(at[2])) if at else (0, 0)
        raise SettingsError(error("settings", f"{path}:{line}:{col}: {str(exc).split(' (at ')[0]}",
                                  Span(str(path), line, col, line, col + 1),
                                  help="fix the TOML syntax (https://toml.io)")) from None
    s = client
    sets, origin = dict(s.sets), dict(s.origin)
    table = data.get("set", {})
    if not isinstance(table, dict):
        raise SettingsError(error("settings", f"{path}: [set] must be a table of NAME = VALUE", whole,
                                  help="[set]\nFRONT = 0.3"))
    for name, value in table.items():
        sets[name] = _override(name, value, whole)
        origin[name] = str(path)
    lsp = data.get("lsp", {})
    if not isinstance(lsp, dict):
        raise SettingsError(error("settings", f"{path}: [lsp] must be a table", whole,
                                  help="[lsp]\ncheck_timeout = 5"))
    s = _options(replace(s, sets=sets, origin=origin), lsp, whole, client=False)
    unknown = sorted(set(data) - {"set", "lsp"}) + sorted(f"lsp.{k}" for k in set(lsp) - set(_OPTIONS))
    if unknown:
        raise SettingsError(error("settings", f"{path}: unknown setting `{unknown[0]}`", whole,
                                  help="known: [set] NAME = VALUE; [lsp] check_on_save, check_timeout, debounce"))
    return s
