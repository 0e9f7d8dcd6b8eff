"""One exception root: every exception class bpc defines derives from `BpcError`, and the exit code a
class names (compiler/errors.py) is the one the CLI gives when that error reaches it."""

from __future__ import annotations

import importlib
import inspect
import pkgutil
from pathlib import Path

import pytest

from bpc.cli import main
from bpc.compiler.budget import Exhausted
from bpc.compiler.diagnostics import CompileError
from bpc.compiler.errors import BpcError, IncompleteError, InputError, UsageError
from bpc.compiler.safeio import OutputError
from bpc.runtime.env import EnvNotFound

PACKAGES = ("bpc", "bpc.compiler", "bpc.verify", "bpc.runtime", "bpc.casestudies")
# every class joins the root; a name listed here would be one that does not yet
PENDING: set[str] = set()
HOT_COLD = Path(__file__).resolve().parents[1] / "rules" / "examples" / "hot_cold.bp"


def _modules() -> list[str]:
    names: set[str] = set()
    for pkg in PACKAGES:
        mod = importlib.import_module(pkg)
        names.add(pkg)
        for info in pkgutil.walk_packages(mod.__path__, pkg + "."):
            if not info.name.endswith("__main__"):       # importing it runs the CLI
                names.add(info.name)
    return sorted(names)


def _exception_classes() -> dict[str, type[BaseException]]:
    found: dict[str, type[BaseException]] = {}
    for name in _modules():
        mod = importlib.import_module(name)
        for attr, obj in vars(mod).items():
            if inspect.isclass(obj) and issubclass(obj, Exception) and obj.__module__ == mod.__name__:
                found[f"{name}.{attr}"] = obj
    return found


def test_every_exception_class_derives_from_bpc_error() -> None:
    classes = _exception_classes()
    assert len(classes) >= 25, sorted(classes)       # the walk really saw the package
    outside = {name for name, cls in classes.items() if not issubclass(cls, BpcError)}
    assert outside == PENDING


def test_exit_codes_are_the_documented_ones() -> None:
    assert (BpcError.exit_code, InputError.exit_code, IncompleteError.exit_code) == (70, 2, 3)
    for name, cls in _exception_classes().items():
        if issubclass(cls, BpcError):
            assert cls.exit_code in (2, 3, 70), name


def test_old_bases_are_kept() -> None:
    """Code that catches these by their standard base still does."""
    from bpc.compiler.types import DomainTooLarge
    from bpc.runtime.shield import ShieldDeadlock

    assert issubclass(DomainTooLarge, ValueError)
    assert issubclass(EnvNotFound, LookupError)
    assert issubclass(ShieldDeadlock, RuntimeError)


def test_compile_error_is_exit_2(tmp_path: Path) -> None:
    bad = tmp_path / "bad.bp"
    bad.write_text("event A\nscenario S { request B }\n")
    assert main(["check", str(bad)]) == CompileError.exit_code == 2


def test_bound_is_exit_3() -> None:
    assert main(["check", str(HOT_COLD), "--max-states", "1"]) == Exhausted.exit_code == 3


def test_output_error_is_exit_2(tmp_path: Path) -> None:
    sarif = tmp_path / "no-such-folder" / "out.sarif"
    assert main(["check", str(HOT_COLD), "--sarif", str(sarif)]) == OutputError.exit_code == 2


def test_run_usage_error_is_exit_2(tmp_path: Path) -> None:
    prog = tmp_path / "p.bp"
    prog.write_text("input event O\noutput event A\nscenario S { loop { wait O\n request A } }\n")
    assert main(["run", str(prog), "--env", "no-such-env"]) == UsageError.exit_code == EnvNotFound.exit_code


def test_internal_bpc_error_is_exit_70(monkeypatch: pytest.MonkeyPatch) -> None:
    """A BpcError of the internal kind that escapes is a bug: exit 70, not a traceback."""
    import bpc.commands.check

    def boom(args: object) -> int:
        raise BpcError("an internal control-flow exception escaped")

    monkeypatch.setattr(bpc.commands.check, "execute", boom)
    assert main(["check", str(HOT_COLD)]) == BpcError.exit_code == 70


@pytest.mark.parametrize("cls", [InputError, IncompleteError])
def test_cli_maps_any_bpc_error_to_its_exit_code(cls: type[BpcError], monkeypatch: pytest.MonkeyPatch) -> None:
    import bpc.commands.check

    def boom(args: object) -> int:
        raise cls("raised where no handler names the class")

    monkeypatch.setattr(bpc.commands.check, "execute", boom)
    assert main(["check", str(HOT_COLD)]) == cls.exit_code
