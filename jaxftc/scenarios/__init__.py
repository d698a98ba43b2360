"""Scenario files (TOML): loading, validation, overlays, the built-in thesis scenarios, and
the built scenario every consumer takes (:class:`BuiltScenario`).

``schema`` reads, merges and validates (no JAX); ``loader`` builds; ``built`` holds the
:class:`BuiltScenario` and its :class:`Residuals`.
"""

from jaxftc.scenarios.built import BuiltScenario, Residuals
from jaxftc.scenarios.loader import build
from jaxftc.scenarios.schema import (
    FaultOutsideHorizonWarning,
    HorizonRoundedWarning,
    ScenarioError,
    builtin_names,
    load,
    merge,
    parse_set,
    to_toml,
)

__all__ = ["BuiltScenario", "FaultOutsideHorizonWarning", "HorizonRoundedWarning", "Residuals",
           "ScenarioError", "build", "builtin_names", "load", "merge", "parse_set", "to_toml"]
