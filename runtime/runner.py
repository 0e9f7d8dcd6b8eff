"""Running many episodes: models, environments, seeds and the choice of engine.

Episode ``j`` of a run seeded ``s`` resets its environment with seed ``s + j`` and draws its selection
uniforms from the environment's generator when it offers one, else from ``SeedSequence([s, j])`` —
so an episode's result depends on ``(s, j)`` only, never on the batch size or on a resumed run.

Engines: with an environment and ``batch > 1`` the episodes run ``batch`` at a time on the batched
engine (:mod:`.batch`), one model forward per step for all of them; otherwise, or when the program
uses something the batched engine does not vectorize, one at a time on the scalar engine.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from .dnn import ModelError, resolve_model_path, wrap_model
from .env import EnvEntry, SingleFromVec, VecFromSingle
from .executor import DEFAULT_MAX_EVENTS_PER_STEP, EpisodeResult, Executor
from .exprs import Unsupported
from .plan import Plan
from .selection import UniformStream, episode_generator


@dataclass
class RunOptions:
    episodes: int = 1
    seed: int = 0
    start: int = 0
    batch: int = 64
    trace: bool = False
    max_events: int | None = None
    # livelock bound: an episode with an environment ends as `livelock` after this many events without an
    # environment step (None or 0: no bound)
    max_events_per_step: int | None = DEFAULT_MAX_EVENTS_PER_STEP
    engine: str = "auto"                  # auto | scalar | batch
    env_options: Mapping[str, str] = field(default_factory=dict)
    record: bool = False                  # keep the triggered events (EpisodeResult.triggered)


def load_models(plan: Plan, overrides: Mapping[str, Any] | None = None, *, allow_torchscript: bool = False,
                model_timeout: float | None = None) -> list[Any]:
    """One model per dnn binding: ``overrides[name]`` (a path, module or callable) or the `model` option.

    ``allow_torchscript``: load TorchScript archives bpc does not ship (they are code, see :mod:`.dnn`);
    ``model_timeout``: seconds a model's load and each of its forward calls may take (None: no limit;
    ``bpc run`` gives :data:`~.dnn.DEFAULT_MODEL_TIMEOUT`)."""
    overrides = overrides or {}
    out: list[Any] = []
    for dp in plan.dnns:
        given = overrides.get(dp.name)
        named = dp.model if given is None else given
        if isinstance(named, str) and not named.strip():   # Path("") would be the working folder
            raise ModelError(f"dnn `{dp.name}`: the model path is empty")
        if given is None:
            if dp.model is None:
                raise ModelError(f"dnn `{dp.name}` has no `model`; give one with --model PATH")
            given = resolve_model_path(dp.model, plan.program.file)
        elif isinstance(given, str):
            given = resolve_model_path(given, plan.program.file)
        out.append(wrap_model(given, dp, allow_torchscript=allow_torchscript, timeout=model_timeout))
    return out


def choose_engine(plan: Plan, env: EnvEntry | None, opts: RunOptions) -> str:
    """The engine a run uses: ``batch`` only where the batched engine applies (a program it does not
    vectorize, :class:`Unsupported`, runs on the scalar engine, whose rows it would give anyway)."""
    if opts.engine == "scalar":
        return "scalar"
    if opts.engine != "batch" and (env is None or opts.batch <= 1):
        return "scalar"
    from .batchplan import batch_program  # here: a scalar run never loads the batched engine

    try:
        batch_program(plan)
    except Unsupported:
        return "scalar"
    return "batch"


def run_episodes(plan: Plan, env: EnvEntry | None, models: Sequence[Any], opts: RunOptions,
                 on_result: Callable[[EpisodeResult], None] | None = None) -> list[EpisodeResult]:
    """Run episodes ``opts.start .. opts.episodes - 1``; ``on_result`` sees each one, in episode order.

    Returns the results only without ``on_result`` (a caller that streams them, like `bpc run`, must not
    have every episode and its trace kept in memory: ``--episodes`` may be in the millions)."""
    engine = choose_engine(plan, env, opts)
    results: list[EpisodeResult] = []
    pending: dict[int, EpisodeResult] = {}
    nxt = [opts.start]

    def deliver(r: EpisodeResult) -> None:
        pending[r.episode] = r
        while nxt[0] in pending:
            done = pending.pop(nxt[0])
            if on_result is not None:
                on_result(done)
            else:
                results.append(done)
            nxt[0] += 1

    if engine == "batch":
        B = max(1, opts.batch)
        lo = (opts.start // B) * B   # batches stay aligned, so a resumed run computes the same bits

        def keep(r: EpisodeResult) -> None:
            if r.episode >= opts.start:
                deliver(r)

        while lo < opts.episodes:
            hi = min(opts.episodes, lo + B)
            _run_batch(plan, env, models, opts, list(range(lo, hi)), keep)
            lo = hi
        return results
    cache: dict[Any, Any] = {}
    for j in range(opts.start, opts.episodes):
        deliver(_run_one(plan, env, models, opts, j, cache))
    return results


def _run_one(plan: Plan, env: EnvEntry | None, models: Sequence[Any], opts: RunOptions, j: int,
             cache: dict[Any, Any]) -> EpisodeResult:
    e: Any = None
    obs = None
    gen = None
    if env is not None and plan.inputs:
        if env.single is not None:
            e = env.single(plan.program, opts.env_options)
        else:
            assert env.vec is not None
            e = SingleFromVec(env.vec(plan.program, 1, opts.env_options), plan.program)
        obs = e.reset(opts.seed + j)
        gen_fn = getattr(e, "selection_generator", None)
        gen = gen_fn() if gen_fn is not None else None
    if gen is None:
        gen = episode_generator(opts.seed, j)
    ex = Executor(plan, stream=UniformStream(gen), models=models, episode=j, seed=opts.seed, trace=opts.trace,
                  record=opts.record, max_events=opts.max_events, cache=cache,
                  max_events_per_step=opts.max_events_per_step)
    if obs is not None:
        ex.provide_inputs(obs)
    return ex.run(e)


def _run_batch(plan: Plan, env: EnvEntry | None, models: Sequence[Any], opts: RunOptions, episodes: list[int],
               deliver: Callable[[EpisodeResult], None]) -> None:
    n = len(episodes)
    venv: Any = None
    obs = None
    gens = None
    if env is not None and plan.inputs:
        if env.vec is not None:
            venv = env.vec(plan.program, n, opts.env_options)
        else:
            assert env.single is not None
            venv = VecFromSingle([env.single(plan.program, opts.env_options) for _ in range(n)], plan.program)
        obs = venv.reset([opts.seed + j for j in episodes])
        gens_fn = getattr(venv, "selection_generators", None)
        gens = gens_fn() if gens_fn is not None else None
    if not gens:
        gens = [episode_generator(opts.seed, j) for j in episodes]
    from .batch import BatchExecutor

    bx = BatchExecutor(plan, episodes, opts.seed, gens, models, trace=opts.trace, max_events=opts.max_events,
                       pad_to=opts.batch, record=opts.record, max_events_per_step=opts.max_events_per_step)

    def done(rs: list[EpisodeResult]) -> None:
        for r in rs:
            deliver(r)

    bx.run(venv, obs, on_done=done)
