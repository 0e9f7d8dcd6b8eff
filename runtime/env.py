"""Environments: the real side of the implicit environment scenario (docs/reference.md §2).

Two protocols; a case study implements one or both and registers under a name:

* :class:`Environment` — one episode at a time, dict payloads.  ``reset(seed)`` returns the first
  observation, ``step(output)`` applies a triggered output event and returns ``(observation, done,
  info)``.  An observation is ``{input event name: {field: value}}``, or just ``{field: value}`` when
  the program has one input event.  ``info`` may carry ``outcome`` (how the episode ended, e.g.
  ``"goal"``), ``reward`` and ``message``.  For a program with inputs but no outputs, ``step(None)``
  asks for the next input.
* :class:`VecEnvironment` — ``num_envs`` episodes stepped together with numpy arrays (one row per
  episode), for the batched engine: ``reset(seeds)`` and ``step(rows, outputs)`` with
  :class:`OutputBatch`; observations are ``{event: {field: array with one row per listed row}}``.

Either may offer ``selection_generators()`` / ``selection_generator()``: the numpy generators the
agent's sampling should draw from (the Turtlebot world's own, so a program with no rules replays the
raw agent's evaluation exactly).  Otherwise each episode draws from ``SeedSequence([seed, episode])``.

Registry: :func:`register_env` (name -> factories).  The case studies' environments are listed in
one table, ``bpc.casestudies.ENVIRONMENTS`` (name -> the module and attribute of its
:class:`EnvEntry`), whose module :func:`get_env` imports when that name is asked for, so the runtime
names no case study; installed packages register through the entry-point group ``bpc.environments``;
``--env module:attr`` loads any other factory and ``--env gym:ID`` any gymnasium environment
(:mod:`.gym_env`).  Built in: ``random`` (uniform inputs from the declared domains, ``steps=100`` per
episode, outputs ignored).
"""

from __future__ import annotations

import importlib
import importlib.machinery
import importlib.util
import inspect
import os
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from bpc.compiler.errors import InputError
from bpc.compiler.ir import Program

from .values import Event, EventSpec, event_specs

Observation = Mapping[str, Any]


@runtime_checkable
class Environment(Protocol):
    def reset(self, seed: int | None) -> Observation: ...

    def step(self, output: Event | None) -> tuple[Observation, bool, Mapping[str, Any]]: ...


@dataclass
class OutputBatch:
    """Output events of some rows: names, unified field arrays (enums as member index) and enum members."""

    names: list[str | None]
    fields: dict[str, np.ndarray]
    enums: dict[str, tuple[str, ...]] = field(default_factory=dict)

    def member(self, f: str, i: int) -> str:
        return self.enums[f][int(self.fields[f][i])]


@runtime_checkable
class VecEnvironment(Protocol):
    num_envs: int

    def reset(self, seeds: Sequence[int]) -> dict[str, dict[str, np.ndarray]]: ...

    def step(self, rows: np.ndarray, outputs: OutputBatch
             ) -> tuple[dict[str, dict[str, np.ndarray]], np.ndarray, dict[str, Any]]: ...


SingleFactory = Callable[[Program, Mapping[str, str]], Environment]
VecFactory = Callable[[Program, int, Mapping[str, str]], VecEnvironment]


@dataclass(frozen=True)
class EnvEntry:
    name: str
    single: SingleFactory | None
    vec: VecFactory | None
    description: str = ""
    options: tuple[str, ...] | None = None     # the `--env-opt` keys it reads (None: not declared)

    def unknown_options(self, given: Mapping[str, str]) -> list[str]:
        """Messages for option keys this environment does not read (a misspelling is not ignored)."""
        if self.options is None:
            return []
        import difflib

        out = []
        for k in given:
            if k not in self.options:
                near = difflib.get_close_matches(k, self.options, n=1)
                hint = f"; did you mean `{near[0]}`?" if near else ""
                out.append(f"the environment `{self.name}` has no option `{k}`{hint} "
                           f"(it reads: {', '.join(self.options) or 'none'})")
        return out


_REGISTRY: dict[str, EnvEntry] = {}
_PLUGINS_LOADED = False


def register_env(name: str, *, single: SingleFactory | None = None, vec: VecFactory | None = None,
                 description: str = "", options: Sequence[str] | None = None) -> None:
    """Make an environment available to ``bpc run --env NAME`` (re-registering replaces it).

    ``options`` lists the ``--env-opt`` keys the environment reads; when given, any other key is a
    usage error naming the closest known one."""
    if single is None and vec is None:
        raise ValueError("register_env needs a single or a vectorized factory")
    _REGISTRY[name] = EnvEntry(name, single, vec, description, None if options is None else tuple(options))


def _case_studies() -> dict[str, str]:
    """The case studies' registry (``bpc.casestudies.ENVIRONMENTS``: name -> "module:attribute")."""
    try:
        from bpc.casestudies import ENVIRONMENTS
    except ImportError:         # an installation without the case studies
        return {}
    return ENVIRONMENTS


def _case_study(name: str) -> EnvEntry | None:
    """The case study's environment ``name``, its module imported now (and only its own)."""
    target = _case_studies().get(name)
    if target is None:
        return None
    mod, _, attr = target.partition(":")
    entry = getattr(importlib.import_module(mod), attr)
    if not isinstance(entry, EnvEntry):  # pragma: no cover - a wrong line in the registry
        raise TypeError(f"{target} is not an EnvEntry")
    _REGISTRY.setdefault(name, entry)
    return _REGISTRY[name]


def _load_plugins() -> None:
    """Load every entry point of the group ``bpc.environments`` once (installed packages call
    :func:`register_env` when imported); one that fails to load is skipped."""
    global _PLUGINS_LOADED
    if _PLUGINS_LOADED:
        return
    _PLUGINS_LOADED = True
    from importlib.metadata import entry_points

    for ep in entry_points(group="bpc.environments"):
        try:
            ep.load()
        except Exception:  # a broken third-party plugin must not break `bpc run`
            continue


def known_envs() -> list[str]:
    """Every environment name `--env` takes as it is (besides ``gym:ID`` and ``module:factory``)."""
    _load_plugins()
    return sorted(set(_REGISTRY) | set(_case_studies()))


class EnvNotFound(InputError, LookupError):
    """No environment has that name (a usage error: exit 2, with the names there are)."""


def get_env(name: str) -> EnvEntry:
    """The registered environment ``name``, or ``module:attr`` naming a factory (class or function)."""
    if name in _REGISTRY:
        return _REGISTRY[name]
    entry = _case_study(name)
    if entry is not None:
        return entry
    _load_plugins()
    if name in _REGISTRY:
        return _REGISTRY[name]
    if name.startswith("gym:"):         # any gymnasium environment by id (runtime/gym_env.py)
        from .gym_env import GymEnvironment

        env_id = name[len("gym:"):]
        return EnvEntry(name, lambda program, options: GymEnvironment(program, env_id, options), None,
                        f"gymnasium environment {env_id}")
    if ":" in name:
        mod, _, attr = name.rpartition(":")
        try:
            obj = getattr(import_factory_module(mod), attr)
        except EnvNotFound:
            raise
        except AttributeError:
            raise EnvNotFound(f"cannot load the environment factory `{name}`: the module `{mod}` has no "
                              f"`{attr}`") from None
        except ImportError as exc:
            raise EnvNotFound(f"cannot load the environment factory `{name}`: {exc}") from None
        except Exception as exc:  # the user's module failed while it was imported (its own code)
            raise EnvNotFound(f"cannot load the environment factory `{name}`: importing `{mod}` raised "
                              f"{type(exc).__name__}: {exc}") from None
        if isinstance(obj, EnvEntry):
            return obj
        try:
            n_params = len(inspect.signature(obj).parameters)
        except (TypeError, ValueError):
            n_params = 2
        if n_params == 3:  # (program, n, options): a vectorized factory
            return EnvEntry(name, None, lambda program, n, options: obj(program, n, options))
        if n_params != 2:
            raise EnvNotFound(f"the environment factory `{name}` must take (program, options) or "
                              f"(program, n, options); it takes {n_params} arguments")
        return EnvEntry(name, lambda program, options: obj(program, options), None)
    raise EnvNotFound(f"no environment `{name}`; known: {', '.join(known_envs()) or 'none'}")


def _installed(top: str, folder: str) -> str | None:
    """Where the top-level module ``top`` comes from without ``folder`` (None: nowhere else)."""
    if top in sys.builtin_module_names or top in getattr(sys, "stdlib_module_names", ()):
        return "the standard library"
    here = os.path.realpath(folder)
    paths = [p for p in sys.path if os.path.realpath(p or os.curdir) != here]
    try:
        spec = importlib.machinery.PathFinder.find_spec(top, paths)
    except (ImportError, ValueError):
        return None
    if spec is None:
        return None
    return spec.origin or (list(spec.submodule_search_locations or []) or ["an installed package"])[0]


def import_factory_module(mod: str) -> Any:
    """The module of ``--env module:factory``, imported without letting the working folder shadow
    anything: the folder is never put first on ``sys.path``.

    * ``path/to/file.py`` loads that file by path (``spec_from_file_location``);
    * a name found in the working folder (``mymod.py`` or a package ``mymod/``) is imported with the
      folder appended *after* site-packages for that one import and removed after, so a ``torch.py`` or
      ``rich.py`` lying there is never imported in place of the real package.  A name that is itself an
      installed or standard module is refused (it would run the other one, or shadow it);
    * any other name is imported as it is (an installed module)."""
    folder = os.getcwd()
    if mod.endswith(".py") or os.sep in mod or (os.altsep and os.altsep in mod):
        path = os.path.abspath(mod)
        if not os.path.isfile(path):
            raise EnvNotFound(f"cannot load the environment factory module {mod}: no such file")
        stem = os.path.splitext(os.path.basename(path))[0]
        key = f"_bpc_env_{stem}_{abs(hash(path)):x}"
        if key in sys.modules:
            return sys.modules[key]
        spec = importlib.util.spec_from_file_location(key, path)
        if spec is None or spec.loader is None:
            raise EnvNotFound(f"cannot load the environment factory module {mod}: not a Python file")
        module = importlib.util.module_from_spec(spec)
        sys.modules[key] = module
        with _folder_last(os.path.dirname(path)):
            try:
                spec.loader.exec_module(module)
            except BaseException:
                sys.modules.pop(key, None)
                raise
        return module
    if not mod or not all(part.isidentifier() for part in mod.split(".")):
        raise EnvNotFound(f"`{mod}` is not a module name (write `--env module:factory` or "
                          "`--env path/to/file.py:factory`)")
    top = mod.split(".")[0]
    local = os.path.isfile(os.path.join(folder, top + ".py")) or \
        os.path.isfile(os.path.join(folder, top, "__init__.py"))
    if not local:
        return importlib.import_module(mod)
    other = _installed(top, folder)
    if other is not None:
        raise EnvNotFound(f"the working folder holds a module `{top}`, but `{top}` is also {other}; bpc never "
                          f"imports a module from the working folder in place of an installed one: rename "
                          f"the file, or give its path: --env ./{top}.py:FACTORY")
    with _folder_last(folder):
        return importlib.import_module(mod)


class _folder_last:
    """``folder`` appended to the end of ``sys.path`` for one import, removed after (if it was not there)."""

    def __init__(self, folder: str) -> None:
        self.folder = folder
        self.added = False

    def __enter__(self) -> None:
        here = os.path.realpath(self.folder)
        if not any(os.path.realpath(p or os.curdir) == here for p in sys.path):
            sys.path.append(self.folder)
            self.added = True

    def __exit__(self, *exc: object) -> None:
        if self.added:
            try:
                sys.path.remove(self.folder)
            except ValueError:
                pass


# ---------------------------------------------------------------- built in: random inputs

def _draw(spec: EventSpec, rng: np.random.Generator) -> dict[str, Any]:
    p: dict[str, Any] = {}
    for f in spec.fields:
        lo = 0.0 if f.lo is None else f.lo
        hi = lo + 1.0 if f.hi is None else f.hi
        if f.kind == "real":
            p[f.name] = float(rng.uniform(lo, hi))
        elif f.kind == "vec":
            p[f.name] = tuple(float(x) for x in rng.uniform(lo, hi, size=f.size))
        elif f.finite_domain is not None:
            p[f.name] = f.finite_domain[int(rng.integers(len(f.finite_domain)))]
        else:   # an int without a listed domain (wide): uniform, inside ±2^52 when the bounds are wider
            big = float(1 << 52)  # (the batched engine holds payloads as float64: exact up to 2^53)
            a, b = int(max(lo, -big)), int(min(hi, big))
            p[f.name] = int(rng.integers(a, b + 1))
    return p


class RandomEnv:
    """Uniform inputs from the declared domains, ``steps`` steps per episode, outputs ignored."""

    def __init__(self, program: Program, options: Mapping[str, str]) -> None:
        self.specs = [s for s in event_specs(program.events).values() if s.direction == "input"]
        self.steps = int(options.get("steps", 100))
        self.rng = np.random.default_rng(0)
        self.t = 0

    def reset(self, seed: int | None) -> Observation:
        self.rng = np.random.default_rng(seed)
        self.t = 0
        return self._obs()

    def _obs(self) -> Observation:
        return {s.name: _draw(s, self.rng) for s in self.specs}

    def step(self, output: Event | None) -> tuple[Observation, bool, Mapping[str, Any]]:
        self.t += 1
        done = self.t >= self.steps
        return self._obs(), done, {"outcome": "done"} if done else {}


register_env("random", single=lambda program, options: RandomEnv(program, options),
             description="uniform random inputs from the declared domains; option steps=N (100)",
             options=("steps",))


# ---------------------------------------------------------------- adapters between the protocols

class SingleFromVec:
    """A one-row VecEnvironment seen as an Environment (for the scalar engine)."""

    def __init__(self, vec: VecEnvironment, program: Program) -> None:
        self.vec = vec
        self.specs = event_specs(program.events)

    def reset(self, seed: int | None) -> Observation:
        obs = self.vec.reset([0 if seed is None else seed])
        return _row(obs, 0)

    def selection_generator(self) -> np.random.Generator | None:
        gens = getattr(self.vec, "selection_generators", None)
        out = gens() if gens is not None else None
        return out[0] if out else None

    def step(self, output: Event | None) -> tuple[Observation, bool, Mapping[str, Any]]:
        fields: dict[str, np.ndarray] = {}
        enums: dict[str, tuple[str, ...]] = {}
        names: list[str | None] = [None]
        if output is not None:
            names = [output.name]
            spec = self.specs[output.name]
            for f in spec.fields:
                v = output.p[f.name]
                if f.kind == "enum":
                    enums[f.name] = tuple(m.member for m in f.members)
                    fields[f.name] = np.array([f.member_index(v)])
                else:
                    fields[f.name] = np.array([v])
        obs, done, info = self.vec.step(np.array([0]), OutputBatch(names, fields, enums))
        row_info = {k: (v[0] if isinstance(v, np.ndarray | list | tuple) else v) for k, v in info.items()}
        return _row(obs, 0), bool(done[0]), row_info


def _row(obs: Mapping[str, Mapping[str, np.ndarray]], i: int) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for name, fields in obs.items():
        out[name] = {}
        for k, arr in fields.items():
            v = arr[i]
            out[name][k] = tuple(float(x) for x in v) if np.ndim(v) else v.item() if hasattr(v, "item") else v
    return out


class VecFromSingle:
    """N Environments seen as one VecEnvironment (plain Python loops; for the batched engine)."""

    def __init__(self, envs: Sequence[Environment], program: Program) -> None:
        self.envs = list(envs)
        self.num_envs = len(self.envs)
        self.specs = event_specs(program.events)
        self.program = program

    def selection_generators(self) -> list[np.random.Generator] | None:
        gens = [getattr(e, "selection_generator", lambda: None)() for e in self.envs]
        return [g for g in gens if g is not None] if all(g is not None for g in gens) else None

    def reset(self, seeds: Sequence[int]) -> dict[str, dict[str, np.ndarray]]:
        return self._stack([self.envs[i].reset(s) for i, s in enumerate(seeds)])

    def _stack(self, rows: Sequence[Observation]) -> dict[str, dict[str, np.ndarray]]:
        norm = [normalize_inputs_plan(self.specs, r) for r in rows]
        out: dict[str, dict[str, np.ndarray]] = {}
        for name in norm[0] if norm else []:
            spec = self.specs[name]
            out[name] = {}
            for f in spec.fields:
                vals = [r[name][f.name] for r in norm]
                if f.kind == "enum":
                    out[name][f.name] = np.array([f.member_index(v) for v in vals], dtype=np.int64)
                else:
                    out[name][f.name] = np.asarray(vals)
        return out

    def step(self, rows: np.ndarray, outputs: OutputBatch
             ) -> tuple[dict[str, dict[str, np.ndarray]], np.ndarray, dict[str, Any]]:
        obs_rows, dones, infos = [], [], []
        for j, i in enumerate(rows):
            name = outputs.names[j]
            ev = None
            if name is not None:
                spec = self.specs[name]
                p: dict[str, Any] = {}
                for f in spec.fields:
                    v = outputs.fields[f.name][j]
                    if f.kind == "enum":
                        p[f.name] = f.members[int(v)]
                    elif f.kind == "vec":
                        p[f.name] = tuple(float(x) for x in v)
                    else:
                        p[f.name] = f.convert(v.item() if hasattr(v, "item") else v)
                ev = Event(name, p, (name, *p.values()), -1)
            o, d, info = self.envs[int(i)].step(ev)
            obs_rows.append(o)
            dones.append(bool(d))
            infos.append(dict(info))
        keys = sorted({k for inf in infos for k in inf})
        info_out: dict[str, Any] = {k: np.array([inf.get(k) for inf in infos], dtype=object) for k in keys}
        live = [o for o, d in zip(obs_rows, dones, strict=True) if not d]
        template = live[0] if live else None
        filled = [o if not d or template is None else template for o, d in zip(obs_rows, dones, strict=True)]
        return (self._stack(filled) if template is not None else {}), np.array(dones, dtype=bool), info_out


def normalize_inputs_plan(specs: Mapping[str, EventSpec], obs: Observation) -> dict[str, Mapping[str, Any]]:
    """{input event: payload} from an observation (a bare payload belongs to the only input event)."""
    inputs = [n for n, s in specs.items() if s.direction == "input"]
    if obs and all(k in specs and specs[k].direction == "input" for k in obs) \
            and all(isinstance(v, Mapping) for v in obs.values()):
        return dict(obs)
    if len(inputs) == 1:
        return {inputs[0]: obs}
    raise TypeError("an environment must return {input event name: payload dict}")
