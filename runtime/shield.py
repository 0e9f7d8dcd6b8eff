"""`Shield`: a gymnasium wrapper that applies a .bp program's rules to any policy's actions.

The program declares one ``dnn Policy: In -> Out`` binding; the wrapped policy plays the DNN.  At
every step the shield delivers the observation as the input event ``In``, takes the policy's action
as the DNN's own choice, lets the rules block or modify it, and sends the resulting ``Out`` event to
the environment (converted back to an action).  With a stable-baselines3 model::

    env = Shield(gym.make("CartPole-v1"), "rules/cartpole.bp")
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs)
    obs, reward, terminated, truncated, info = env.step(action)   # info["shield"] says what changed

Mappings (each can be replaced by a callable argument):

* ``obs_to_input(obs) -> {field: value}``: default, the flattened observation split over the input
  event's fields in declaration order (``real`` takes one number, ``real[K]`` K numbers).
* ``action_to_index(action) -> int``: for a classifier output (an enum field and ``score``), the enum
  member the action stands for; default ``int(action)`` (a ``Discrete`` space in member order).
* ``output_to_action(event) -> action``: default, the member index of the enum field (classifier) or
  the array of the real fields (regression, e.g. a ``Box`` action).
* ``scores(obs) -> array``: the policy's score per member (e.g. its action probabilities), for rules
  that read ``score``; default, 1 for the chosen member and 0 for the others.

When the chosen action is blocked, the best-scoring enabled one is taken (the next-best rule).  A
deadlock (every action blocked) raises :class:`ShieldDeadlock`, or with ``on_deadlock="pass"`` lets
the policy's action through and restarts the rules' scenarios (``info["shield"]["deadlock"]``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from bpc.compiler.errors import BpcError
from bpc.compiler.ir import Program

from .executor import Executor
from .gym_env import action_of, payload_from_flat
from .outcome import Advance
from .plan import Plan, build_plan
from .selection import UniformStream
from .values import Event, json_payload


class ShieldDeadlock(BpcError, RuntimeError):
    """Every output the rules allow is blocked for this observation."""


def load_program(program: str | Path | Program, sets: Mapping[str, Any] | None = None) -> Program:
    if isinstance(program, Program):
        return program
    from bpc.compiler.frontend import load
    from bpc.compiler.lower import lower

    return lower(load(program, sets)[1])


class Shield(gym.Wrapper):
    """Wrap ``env`` so that the rules of ``program`` guard the actions passed to :meth:`step`."""

    def __init__(self, env: gym.Env, program: str | Path | Program, *,
                 obs_to_input: Callable[[Any], Mapping[str, Any]] | None = None,
                 action_to_index: Callable[[Any], int] | None = None,
                 output_to_action: Callable[[Event], Any] | None = None,
                 scores: Callable[[Any], Any] | None = None,
                 sets: Mapping[str, Any] | None = None, on_deadlock: str = "raise", seed: int = 0) -> None:
        super().__init__(env)
        self.plan: Plan = build_plan(load_program(program, sets))
        if len(self.plan.dnns) != 1:
            raise ValueError("a shielded program declares exactly one `dnn` (the policy)")
        if on_deadlock not in ("raise", "pass"):
            raise ValueError("on_deadlock is `raise` or `pass`")
        self.dnn = self.plan.dnns[0]
        self.obs_to_input = obs_to_input or self._default_input
        self.action_to_index = action_to_index or (lambda a: int(np.asarray(a).reshape(-1)[0]))
        self.output_to_action = output_to_action or self._default_action
        self.scores = scores
        self.on_deadlock = on_deadlock
        self.seed = seed
        self.episode = -1
        self.ex: Executor | None = None
        self.obs: Any = None
        self.overrides: dict[str, int] = {}

    # ---------------------------------------------------------------- mappings
    def _default_input(self, obs: Any) -> dict[str, Any]:
        try:
            return payload_from_flat(self.dnn.input, obs)
        except ValueError as exc:
            raise ValueError(f"{exc}; pass obs_to_input=...") from None

    def _default_action(self, ev: Event) -> Any:
        classifier = self.dnn.classifier[0] if self.dnn.classifier is not None and ev.name in self.dnn.outputs \
            else None
        return action_of(self.plan.specs[ev.name], ev, classifier)

    # ---------------------------------------------------------------- gymnasium
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self.episode += 1
        self._start(seed)
        self._deliver(obs)
        return obs, info

    def _start(self, seed: int | None) -> None:
        gen = np.random.default_rng(np.random.SeedSequence([self.seed if seed is None else seed, self.episode]))
        self.ex = Executor(self.plan, stream=UniformStream(gen), episode=self.episode, trace=True)

    def _deliver(self, obs: Any) -> None:
        """Offer the observation and run the program until the DNN must decide."""
        assert self.ex is not None
        self.obs = obs
        self.ex.provide_inputs({self.dnn.input.name: self.obs_to_input(obs)})
        status = self.ex.advance()
        if status is Advance.DONE:
            self._ended()

    def _ended(self) -> None:
        assert self.ex is not None
        res = self.ex.res
        if res.outcome == "deadlock" and self.on_deadlock == "raise":
            raise ShieldDeadlock(res.message)
        if res.outcome not in ("deadlock",):
            raise RuntimeError(f"the shield's program ended: {res.outcome} {res.message}")

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        ex = self.ex
        if ex is None:
            raise RuntimeError("call reset() first")
        report: dict[str, Any] = {"proposed": action, "changed_by": [], "deadlock": False}
        executed = action
        if ex.done:  # a deadlock passed through: restart the rules
            report["deadlock"] = True
            self._start(None)
            self._deliver(self.obs)
            ex = self.ex
            assert ex is not None
        if not ex.done and ex.pending_dnn:
            d = self.dnn.index
            n_out = self.dnn.n_out
            if self.dnn.classifier is not None:
                k = self.action_to_index(action)
                ex.forced[d] = k
                y = np.zeros(n_out) if self.scores is None else np.asarray(self.scores(self.obs), dtype=np.float64)
                if self.scores is None:
                    y[k] = 1.0
            else:
                y = np.asarray(action, dtype=np.float64).reshape(-1)
            ex.pending_dnn = []
            mark = len(ex.res.trace or [])
            ex.provide_dnn(d, y)
            status = ex.advance()
            lines = (ex.res.trace or [])[mark:]
            for line in lines:
                for s in line.get("changed_by", []):
                    report["changed_by"].append(s)
                    self.overrides[s] = self.overrides.get(s, 0) + 1
            if status is Advance.ENV and ex.pending_output is not None:
                out = ex.pending_output
                executed = self.output_to_action(out)
                report["event"] = {"event": out.name, "payload": json_payload(out.p)}
                ex.pending_output = None
                ex.env_wants_step = False
            elif ex.done:
                if ex.res.outcome == "deadlock" and self.on_deadlock == "raise":
                    raise ShieldDeadlock(ex.res.message)
                report["deadlock"] = ex.res.outcome == "deadlock"
                report["outcome"] = ex.res.outcome
            if ex.res.trace is not None:
                del ex.res.trace[:]
        report["executed"] = executed
        obs, reward, terminated, truncated, info = self.env.step(executed)
        info = dict(info)
        info["shield"] = report
        if not (terminated or truncated) and not ex.done:
            self._deliver(obs)
        else:
            self.obs = obs
        return obs, reward, terminated, truncated, info
