"""bpc's case studies: simulators, agents, experiments and training (casestudies/turtlebot, aurora).

:data:`ENVIRONMENTS` is the one registry of the environments they give `bpc run --env NAME`: a name
and where its :class:`bpc.runtime.env.EnvEntry` lives.  The runtime imports a module only when its
name is asked for, so `bpc run` of one case study never loads the other's simulator, and the runtime
itself names no case study (a new one adds a line here)."""

#: environment name -> "module:attribute" of its EnvEntry
ENVIRONMENTS: dict[str, str] = {
    "turtlebot": "bpc.casestudies.turtlebot.runtime_env:ENVIRONMENT",
    "aurora": "bpc.casestudies.aurora.runtime_env:ENVIRONMENT",
}
