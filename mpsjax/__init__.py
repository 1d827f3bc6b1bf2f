"""mpsjax: a differentiable, jitted MPS free-surface flow simulator in JAX (Feng et al. 2021)."""
# No process-wide side effects: float64 (jax_enable_x64) is turned on where a config with
# precision float64 is built (api.build), and the jax-cfd shims stay on jax-cfd's modules.
from .errors import ConfigError
from .config import load_config
from .scheme import Scheme, SchemeError
from .api import Built, build, run, simulate, write_outputs
from . import api, plotting  # noqa: F401
from .scenes import SCENES

__all__ = ["Scheme", "SchemeError", "ConfigError", "load_config", "build", "run", "simulate",
           "write_outputs", "plotting", "Built", "SCENES"]
