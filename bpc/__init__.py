"""bpc: compile, model-check and run scenario-based override rules that guard DNN controllers."""

__version__ = "0.1.0"
