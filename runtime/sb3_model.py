"""Stable-Baselines3 policies (``model "ppo_agent.zip"``): the actor of an ``MlpPolicy``, read from SB3's zip.

Why bpc reads the zip itself: ``PPO.load`` unpickles the zip's ``data`` fields marked ``:serialized:``
(cloudpickle: code that runs when it loads) and needs stable-baselines3 installed.  bpc does neither.
It reads two members of the archive:

* ``policy.pth``, the policy's ``state_dict``, with ``torch.load(weights_only=True)`` (tensors only, as
  for every torch file, :func:`bpc.runtime.dnn.load_model`);
* ``data``, the JSON of the algorithm's attributes, of which only the readable keys SB3 writes next to
  each ``:serialized:`` blob are used: the policy class's name, ``policy_kwargs``' ``net_arch`` (checked
  against the weights), ``activation_fn``, ``squash_output``, ``features_extractor_class``, and the
  spaces' ``_shape``, ``n``, ``low``, ``high``.  The serialized blobs are never decoded.

What is loaded: the deterministic actor, which is an MLP.

* ``ActorCriticPolicy`` (PPO, A2C ``MlpPolicy``): ``mlp_extractor.shared_net`` (SB3 < 1.8) and
  ``mlp_extractor.policy_net`` layers with the policy's activation after each, then ``action_net``.  A
  ``Discrete`` action space gives a classifier: softmax of the logits is the policy's categorical
  distribution, so ``select sample`` samples the policy and ``select argmax`` is ``predict(obs,
  deterministic=True)``.  A ``Box`` action space gives a regression: the Gaussian's mean, clipped to the
  space's bounds as SB3's ``predict`` does (with ``squash_output``: ``tanh`` then rescaled to them).
  The value network (``value_net``, ``mlp_extractor.value_net``) and ``log_std`` are the critic's and
  the exploration noise's, and are not read.
* ``DQNPolicy`` (DQN ``MlpPolicy``): ``q_net.q_net``; the scores are the softmax of the Q-values, whose
  argmax is DQN's greedy action (``q_net_target`` is not read).

Everything else (a CNN or a custom features extractor, a ``Dict`` or ``Discrete`` observation space, a
``MultiDiscrete`` action space, an activation other than ReLU or tanh, SAC/TD3 actors) is a
:class:`~bpc.runtime.dnn.ModelError` that says which, as are a zip without ``data`` or ``policy.pth``,
members past the size bound, and spaces that do not fit the program's events: the observation's
flattened shape against the input event's fields, ``Discrete(n)`` against the classifier's enum,
a ``Box`` action against the regression's real fields.  Observation normalisation (``VecNormalize``) is
saved by SB3 in its own file and is not applied: rules see, and the actor gets, the raw observation.
"""

from __future__ import annotations

import io
import json
import math
import re
import warnings
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .dnn import ModelError, TorchMLP, _layout, _linear_layers, _load_reason, size_bound
from .plan import DnnPlan

DATA = "data"
POLICY = "policy.pth"
VERSION = "_stable_baselines3_version"
MAX_DATA_BYTES = 64 << 20        # the JSON of attributes: a few kB in practice
ACTIVATIONS = {"ReLU": "relu", "Tanh": "tanh"}
POLICIES = {"ActorCriticPolicy": "PPO/A2C", "DQNPolicy": "DQN"}


@dataclass(frozen=True, eq=False)
class Sb3Actor:
    """The actor an SB3 zip holds, as bpc runs it: float32 (weight, bias) tensors in order and what
    follows them.  ``action`` is ``"discrete"`` (``n_actions`` scores) or ``"box"`` (``n_actions`` reals,
    clipped to ``low``/``high``, or squashed into them when ``squash``)."""

    policy: str                      # the policy class (ActorCriticPolicy, DQNPolicy)
    layers: tuple[tuple[Any, Any], ...]
    activation: str
    obs_shape: tuple[int, ...]
    action: str
    n_actions: int
    low: np.ndarray | None = None
    high: np.ndarray | None = None
    squash: bool = False
    version: str = "?"

    @property
    def n_obs(self) -> int:
        return math.prod(self.obs_shape)

    @property
    def space(self) -> str:
        """The action space as SB3 would print it."""
        return f"Discrete({self.n_actions})" if self.action == "discrete" else f"Box({self.n_actions},)"

    @property
    def algorithm(self) -> str:
        return POLICIES.get(self.policy, self.policy)


class ClippedMLP(TorchMLP):
    """A Box actor: the MLP's linear output clipped to the action space (or tanh-squashed into it)."""

    def __init__(self, actor: Sb3Actor) -> None:
        super().__init__(actor.layers, actor.activation, "tanh" if actor.squash else "linear")
        assert actor.low is not None and actor.high is not None
        self.low, self.high, self.squash = actor.low, actor.high, actor.squash

    def __call__(self, x: np.ndarray) -> np.ndarray:
        y = super().__call__(x)
        if self.squash:
            return self.low + 0.5 * (y + 1.0) * (self.high - self.low)
        return np.clip(y, self.low, self.high)


def is_sb3_zip(data: bytes) -> bool:
    """Whether ``data`` is a zip with SB3's ``data`` member (and its ``policy.pth`` or version file) at
    its root.  Reads the zip's directory only."""
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as z:
            names = set(z.namelist())
    except (zipfile.BadZipFile, zipfile.LargeZipFile, ValueError, OSError, EOFError, NotImplementedError):
        return False
    return DATA in names and (POLICY in names or VERSION in names)


def not_a_model_zip(data: bytes, where: str, shown: str) -> None:
    """Refuse a zip that is neither SB3's nor a ``torch.save`` file (which holds ``<name>/data.pkl``),
    e.g. a folder zipped by hand, with a message naming both, instead of torch's unpickling error."""
    with zipfile.ZipFile(io.BytesIO(data)) as z:
        names = z.namelist()
    if any(n == "data.pkl" or n.endswith("/data.pkl") for n in names):
        return
    listed = ", ".join(f"`{n}`" for n in sorted(names)[:6]) or "nothing"
    raise ModelError(f"{where}: the model file {shown} is a zip archive holding {listed}: neither a "
                     f"Stable-Baselines3 model (`{DATA}` and `{POLICY}`, what model.save(path) writes) nor a torch "
                     "file (torch.save(model.state_dict(), path))")


def _member(z: zipfile.ZipFile, name: str, bound: int, where: str, shown: str) -> bytes:
    """One member's bytes, its declared and its actual size bounded (a zip bomb stops at the bound)."""
    try:
        info = z.getinfo(name)
    except KeyError:
        raise ModelError(f"{where}: the Stable-Baselines3 zip {shown} has no `{name}` (members: "
                         f"{', '.join(sorted(z.namelist())[:8])}); save the model with model.save(path)") from None
    if info.file_size > bound:
        raise ModelError(f"{where}: {shown}: the zip member `{name}` unpacks to {info.file_size} bytes, more "
                         f"than the bound of {bound} bytes")
    try:
        with z.open(info) as f:
            got = f.read(bound + 1)
    except (zipfile.BadZipFile, OSError, EOFError, NotImplementedError, RuntimeError, ValueError) as exc:
        raise ModelError(f"{where}: {shown}: cannot read the zip member `{name}`: {exc}") from None
    if len(got) > bound:
        raise ModelError(f"{where}: {shown}: the zip member `{name}` unpacks past the bound of {bound} bytes")
    return got


def _readable(value: Any, key: str) -> Any:
    """A readable key SB3 wrote next to a ``:serialized:`` blob (the blob itself is never read)."""
    return value.get(key) if isinstance(value, Mapping) else None


def _class_name(text: Any) -> str | None:
    """``"<class 'torch.nn.modules.activation.ReLU'>"`` -> ``"ReLU"``."""
    m = re.fullmatch(r"<class '([\w.]+)'>", str(text).strip())
    return m.group(1).rsplit(".", 1)[-1] if m else None


def _policy_name(d: Mapping[str, Any]) -> str | None:
    """The policy class's name, from the readable ``__init__`` entry of ``policy_class``
    (``"<function ActorCriticPolicy.__init__ at 0x...>"``)."""
    init = _readable(d.get("policy_class"), "__init__")
    m = re.match(r"<function (\w+)\.__init__ ", str(init)) if init is not None else None
    return m.group(1) if m else None


def _numbers(text: Any, what: str, where: str, shown: str) -> np.ndarray:
    """A numpy repr of an array (``'[-2.  0.5]'``, ``'[[1. 2.]]'``, ``inf``) as float64, flattened."""
    body = str(text).replace("[", " ").replace("]", " ").replace(",", " ").split()
    try:
        if not body or "..." in body:
            raise ValueError("elided")
        return np.array([float(t) for t in body], dtype=np.float64)
    except ValueError:
        raise ModelError(f"{where}: {shown}: cannot read the action space's `{what}` from the zip's data "
                         f"({str(text)[:80]!r})") from None


def _shape(space: Any, what: str, where: str, shown: str) -> tuple[int, ...]:
    shape = _readable(space, "_shape")
    if not isinstance(shape, list) or not all(isinstance(s, int) and s > 0 for s in shape):
        raise ModelError(f"{where}: {shown}: the {what} space has no readable shape in the zip's data")
    return tuple(shape)


def _space_kind(space: Any) -> str:
    return _class_name(_readable(space, ":type:")) or "?"


def read_sb3(data: bytes, where: str, shown: str) -> Sb3Actor:
    """The actor an SB3 zip holds, from its ``data`` JSON and ``policy.pth`` (raises :class:`ModelError`)."""
    import torch

    bound, _ = size_bound()
    try:
        z = zipfile.ZipFile(io.BytesIO(data))
    except (zipfile.BadZipFile, zipfile.LargeZipFile, ValueError, OSError, EOFError) as exc:
        raise ModelError(f"{where}: the model file {shown} is not a readable zip: {exc}") from None
    with z:
        raw = _member(z, DATA, MAX_DATA_BYTES, where, shown)
        pth = _member(z, POLICY, bound, where, shown)
        version = z.read(VERSION).decode("utf-8", "replace").strip()[:40] if VERSION in z.namelist() else "?"
    try:
        d = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise ModelError(f"{where}: {shown}: the zip's `data` is not JSON ({str(exc)[:120]})") from None
    if not isinstance(d, dict):
        raise ModelError(f"{where}: {shown}: the zip's `data` is not a JSON object")
    policy = _policy_name(d) or "?"
    kwargs = d.get("policy_kwargs") or {}
    if not isinstance(kwargs, Mapping):
        raise ModelError(f"{where}: {shown}: the zip's `policy_kwargs` is not an object")
    extractor = _class_name(kwargs.get("features_extractor_class"))
    if extractor not in (None, "FlattenExtractor"):
        raise ModelError(f"{where}: {shown}: the policy uses the features extractor `{extractor}`; bpc loads "
                         "MlpPolicy actors (FlattenExtractor)")
    obs_kind = _space_kind(d.get("observation_space"))
    if obs_kind != "Box":
        raise ModelError(f"{where}: {shown}: the observation space is a `{obs_kind}`; bpc feeds a Box "
                         "(the input event's real fields, flattened)\nhelp: MultiInputPolicy (Dict) and one-hot "
                         "(Discrete) observations are not supported")
    obs_shape = _shape(d.get("observation_space"), "observation", where, shown)
    act_space = d.get("action_space")
    act_kind = _space_kind(act_space)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sd = torch.load(io.BytesIO(pth), weights_only=True, map_location="cpu")
    except Exception as exc:  # torch raises many kinds here (pickle, zip, runtime)
        raise ModelError(f"{where}: {shown}: cannot read its `{POLICY}` as a torch state_dict (weights only): "
                         f"{_load_reason(exc)}") from None
    if not isinstance(sd, Mapping):
        raise ModelError(f"{where}: {shown}: its `{POLICY}` holds a {type(sd).__name__}, not a state_dict")
    keys = [k for k in sd if isinstance(k, str)]
    ignored: tuple[str, ...]
    if any(k.startswith("q_net.q_net.") for k in keys):
        policy = policy if policy != "?" else "DQNPolicy"
        prefixes, ignored = ["q_net.q_net."], ("q_net_target.",)
        default_act = "relu"
    elif any(k.startswith("action_net.") for k in keys):
        policy = policy if policy != "?" else "ActorCriticPolicy"
        prefixes = ["mlp_extractor.shared_net.", "mlp_extractor.policy_net.", "action_net."]
        ignored = ("mlp_extractor.value_net.", "value_net.", "log_std")
        default_act = "tanh"
    else:
        raise ModelError(f"{where}: {shown}: the policy `{policy}` has neither `action_net` (PPO, A2C) nor "
                         "`q_net` (DQN) weights\nhelp: bpc loads the MlpPolicy actors of PPO, A2C and DQN")
    if policy not in POLICIES:
        raise ModelError(f"{where}: {shown}: the policy class is `{policy}`; bpc loads "
                         f"{', '.join(POLICIES)} (the MlpPolicy of PPO, A2C and DQN)")
    actor: dict[str, Any] = {}
    for prefix in prefixes:
        for k in sorted((k for k in keys if k.startswith(prefix)), key=lambda k: _layer_index(k, prefix)):
            actor[k] = sd[k]
    unknown = [k for k in keys if k not in actor and not k.startswith(ignored)]
    unknown += [repr(k) for k in sd if not isinstance(k, str)]
    if unknown:
        raise ModelError(f"{where}: {shown}: its `{POLICY}` has weights bpc does not know: "
                         f"{', '.join(f'`{k}`' for k in unknown[:4])} (a custom network or features extractor?)")
    layers = _linear_layers(actor, where, f"{shown} ({POLICY})")
    act_name = kwargs.get("activation_fn")
    act = default_act if act_name is None else ACTIVATIONS.get(_class_name(act_name) or "", "")
    if not act:
        raise ModelError(f"{where}: {shown}: the policy's activation is {act_name}; bpc runs ReLU or Tanh")
    hidden = [int(w.shape[0]) for w, _ in layers[:-1]]
    arch = _pi_arch(kwargs.get("net_arch"))
    if arch is not None and arch != hidden:
        raise ModelError(f"{where}: {shown} is inconsistent: its policy_kwargs say net_arch "
                         f"{kwargs.get('net_arch')} but the actor's hidden layers are {hidden}")
    n_net_in = int(layers[0][0].shape[1])
    n_net_out = int(layers[-1][0].shape[0])
    n_obs = math.prod(obs_shape)
    if n_net_in != n_obs:
        raise ModelError(f"{where}: {shown} is inconsistent: its observation space has shape {obs_shape} "
                         f"({n_obs} numbers) but the policy's first layer takes {n_net_in}")
    if act_kind == "Discrete":
        try:
            n = int(str(_readable(act_space, "n")))
        except ValueError:
            raise ModelError(f"{where}: {shown}: the Discrete action space has no readable `n`") from None
        out = Sb3Actor(policy, tuple(layers), act, obs_shape, "discrete", n, version=version)
    elif act_kind == "Box" and policy == "ActorCriticPolicy":
        shape = _shape(act_space, "action", where, shown)
        n = math.prod(shape)
        low = _numbers(_readable(act_space, "low"), "low", where, shown)
        high = _numbers(_readable(act_space, "high"), "high", where, shown)
        if low.shape != (n,) or high.shape != (n,):
            raise ModelError(f"{where}: {shown}: the Box action space's bounds do not have its shape {shape}")
        squash = bool(kwargs.get("squash_output", False))
        if squash and not (np.isfinite(low).all() and np.isfinite(high).all()):
            raise ModelError(f"{where}: {shown}: a squashed policy needs finite action bounds")
        out = Sb3Actor(policy, tuple(layers), act, obs_shape, "box", n, low, high, squash, version)
    else:
        raise ModelError(f"{where}: {shown}: the action space is a `{act_kind}`; bpc maps a Discrete one (a "
                         "classifier's enum) or, for PPO/A2C, a Box (a regression's real fields)")
    if n_net_out != out.n_actions:
        raise ModelError(f"{where}: {shown} is inconsistent: its action space is {out.space} but the policy's "
                         f"last layer gives {n_net_out} values")
    return out


def _pi_arch(arch: Any) -> list[int] | None:
    """The actor's hidden widths as ``net_arch`` states them (``[64, 64]``, ``{"pi": [...], "vf": [...]}``,
    SB3 < 1.8's ``[128, {"pi": [...]}]``), or None when it is absent or in another form (not checked)."""
    if isinstance(arch, dict):
        arch = arch.get("pi")
    if isinstance(arch, list) and arch and isinstance(arch[-1], dict):
        tail = arch[-1].get("pi", [])
        arch = arch[:-1] + (tail if isinstance(tail, list) else [])
    if isinstance(arch, list) and all(isinstance(w, int) and not isinstance(w, bool) for w in arch):
        return list(arch)
    return None


def _layer_index(key: str, prefix: str) -> tuple[int, str]:
    """``mlp_extractor.policy_net.10.weight`` after ``...2.weight``: the Sequential's index, numerically."""
    head = key[len(prefix):].split(".", 1)[0]
    return (int(head), key) if head.isdigit() else (-1, key)


def check_spaces(actor: Sb3Actor, dnn: DnnPlan, shown: str) -> None:
    """The zip's spaces against the dnn's events (its declared ``layers``/``activation``/``output`` too)."""
    where = f"dnn `{dnn.name}`"
    what = f"the Stable-Baselines3 {actor.algorithm} policy {shown}"
    if actor.n_obs != dnn.n_in:
        raise ModelError(f"{where}: {what} observes a Box of shape {actor.obs_shape} ({actor.n_obs} numbers), "
                         f"but its input event `{dnn.input.name}` has {dnn.n_in} ({_layout(dnn)})")
    out = dnn.outputs[0].name if dnn.outputs else "?"
    if dnn.classifier is not None and actor.action != "discrete":
        raise ModelError(f"{where}: {what} acts in {actor.space} (continuous), but `{out}` is a classifier "
                         f"(enum field `{dnn.classifier[0]}`)\nhelp: a Box action maps to a dnn whose output "
                         "event has only real fields")
    if dnn.classifier is None and actor.action == "discrete":
        raise ModelError(f"{where}: {what} acts in {actor.space}, but `{out}` is not a classifier\nhelp: a "
                         "Discrete action maps to an output event with an enum field (one member per action)")
    if actor.n_actions != dnn.n_out:
        raise ModelError(f"{where}: {what} acts in {actor.space} ({actor.n_actions} actions), but `{out}` "
                         f"needs {dnn.n_out} ({dnn.out_layout})")
    widths = dnn.options.get("layers")
    got = [actor.n_obs] + [int(w.shape[0]) for w, _ in actor.layers]
    if widths is not None and [int(w) for w in widths] != got:
        raise ModelError(f"{where}: `layers {', '.join(str(w) for w in widths)}` is declared, but {what} has "
                         f"layers {', '.join(map(str, got))}")
    declared = dnn.options.get("activation")
    if declared is not None and str(declared[0]) != actor.activation:
        raise ModelError(f"{where}: `activation {declared[0]}` is declared, but {what} uses {actor.activation}")
    want_out = "softmax" if actor.action == "discrete" else ("tanh" if actor.squash else "linear")
    declared = dnn.options.get("output")
    if declared is not None and str(declared[0]) != want_out:
        raise ModelError(f"{where}: `output {declared[0]}` is declared, but {what} ends in {want_out}")


def load_sb3(data: bytes, dnn: DnnPlan, shown: str) -> TorchMLP:
    """The actor of an SB3 zip as a batched model for ``dnn``, its spaces checked against the program."""
    actor = read_sb3(data, f"dnn `{dnn.name}`", shown)
    check_spaces(actor, dnn, shown)
    if actor.action == "discrete":
        return TorchMLP(actor.layers, actor.activation, "softmax")
    return ClippedMLP(actor)
