"""Any gymnasium environment as a `bpc run` environment: ``--env gym:CartPole-v1``.

The program declares one input event, the observation, and the output event(s) the actions are.
The mappings are the ones :class:`~bpc.runtime.Shield` uses by default, so one `.bp` file serves
both ways of running rules around a gymnasium policy:

* observation -> input event: the flattened observation split over the event's fields in
  declaration order (``real`` takes one number, ``real[K]`` K numbers, ``int``/``bool``/enum one);
* output event -> action: the member index of its enum field (a ``Discrete`` space in member order),
  else the array of its real fields (a ``Box`` space).

``--env-opt KEY=VALUE`` pairs go to ``gymnasium.make`` as keyword arguments (numbers and ``true``/
``false`` are converted), e.g. ``--env-opt max_episode_steps=200``.  An episode ends when the
environment says ``terminated`` (outcome ``terminated``) or ``truncated`` (outcome ``truncated``);
the reward is summed.  Episode ``j`` of a run seeded ``s`` resets the environment with seed ``s + j``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from bpc.compiler.ir import Program

from .values import Event, EventSpec, event_specs

PREFIX = "gym:"


def payload_from_flat(spec: EventSpec, obs: Any) -> dict[str, Any]:
    """An observation (any array-like) as the payload of ``spec``, fields in declaration order."""
    flat = np.asarray(obs, dtype=np.float64).reshape(-1)
    if flat.size != spec.width:
        raise ValueError(f"the observation has {flat.size} numbers, `{spec.name}` has {spec.width} "
                         f"({', '.join(f'{f.name}: {f.size}' for f in spec.fields)})")
    out: dict[str, Any] = {}
    i = 0
    for f in spec.fields:
        if f.kind == "vec":
            out[f.name] = tuple(float(x) for x in flat[i:i + f.size])
        elif f.kind == "enum":
            out[f.name] = f.members[int(flat[i])]
        elif f.kind == "int":
            out[f.name] = int(flat[i])
        elif f.kind == "bool":
            out[f.name] = bool(flat[i])
        else:
            out[f.name] = float(flat[i])
        i += f.size
    return out


def action_of(spec: EventSpec, ev: Event, enum_field: str | None = None) -> Any:
    """The action an output event stands for: an enum member's index, else its real fields."""
    f = spec.field(enum_field) if enum_field is not None else None
    if f is None:
        f = next((x for x in spec.fields if x.kind == "enum"), None)
    if f is not None:
        return int(f.member_index(ev.p[f.name]))
    vals: list[float] = []
    for x in spec.fields:
        if x.kind == "vec":
            vals.extend(ev.p[x.name])
        elif x.kind == "real":
            vals.append(float(ev.p[x.name]))
    return np.asarray(vals, dtype=np.float64)


def _value(text: str) -> Any:
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text


class GymEnvironment:
    """One gymnasium environment behind the Environment protocol of :mod:`bpc.runtime.env`."""

    def __init__(self, program: Program, env_id: str, options: Mapping[str, str]) -> None:
        try:
            import gymnasium as gym
        except ImportError:
            raise ValueError("`--env gym:...` needs gymnasium (pip install 'bpc[runtime]')") from None
        specs = event_specs(program.events)
        inputs = [s for s in specs.values() if s.direction == "input"]
        self.outputs = {s.name: s for s in specs.values() if s.direction == "output"}
        if len(inputs) != 1:
            raise ValueError(f"a gymnasium environment delivers one observation: the program must declare "
                             f"exactly one input event (it declares {len(inputs)})")
        if not self.outputs:
            raise ValueError("a gymnasium environment needs an action: declare an output event")
        self.input = inputs[0]
        classifiers = {d.outputs[0]: d.classifier[0] for d in program.dnns if d.classifier is not None}
        self.enum_field = classifiers
        try:
            self.env = gym.make(env_id, **{k: _value(v) for k, v in options.items()})
        except gym.error.Error as exc:
            raise ValueError(f"gymnasium cannot make `{env_id}`: {exc}") from None
        self._check_spaces(env_id, gym)

    def _check_spaces(self, env_id: str, gym: Any) -> None:
        """The program's events against the environment's spaces, before any episode runs."""
        shape = getattr(self.env.observation_space, "shape", None)
        if shape is not None and int(np.prod(shape)) != self.input.width:
            raise ValueError(f"`{env_id}` observes {int(np.prod(shape))} numbers, but `{self.input.name}` has "
                             f"{self.input.width} ({', '.join(f'{f.name}: {f.size}' for f in self.input.fields)})")
        space = self.env.action_space
        for name, spec in self.outputs.items():
            enum = spec.field(self.enum_field[name]) if name in self.enum_field else \
                next((f for f in spec.fields if f.kind == "enum"), None)
            if isinstance(space, gym.spaces.Discrete):
                if enum is None or len(enum.members) > int(space.n):
                    have = f"{len(enum.members)} members" if enum is not None else "no enum field"
                    raise ValueError(f"`{env_id}` takes one of {int(space.n)} actions; `{name}` needs an enum "
                                     f"field with at most {int(space.n)} members (it has {have})")
            elif isinstance(space, gym.spaces.Box) and enum is None:
                n_real = sum(f.size for f in spec.fields if f.kind in ("real", "vec"))
                if n_real != int(np.prod(space.shape)):
                    raise ValueError(f"`{env_id}` takes {int(np.prod(space.shape))} numbers per action, `{name}` "
                                     f"has {n_real} real values")

    def reset(self, seed: int | None) -> dict[str, dict[str, Any]]:
        obs, _ = self.env.reset(seed=seed)
        return {self.input.name: payload_from_flat(self.input, obs)}

    def step(self, output: Event | None) -> tuple[dict[str, dict[str, Any]], bool, Mapping[str, Any]]:
        if output is None or output.name not in self.outputs:
            raise ValueError("the gymnasium environment needs an output event to act on")
        action = action_of(self.outputs[output.name], output, self.enum_field.get(output.name))
        obs, reward, terminated, truncated, _ = self.env.step(action)
        info: dict[str, Any] = {"reward": float(reward)}
        done = bool(terminated or truncated)
        if done:
            info["outcome"] = "terminated" if terminated else "truncated"
        return {self.input.name: payload_from_flat(self.input, obs)}, done, info

    def close(self) -> None:
        self.env.close()
