"""Scenario files (TOML): loading, validation, overlays and the built-in thesis scenarios."""

from jaxftc.scenarios.loader import (
    Built,
    FaultOutsideHorizonWarning,
    ScenarioError,
    build,
    builtin_names,
    load,
    merge,
    parse_set,
    to_toml,
)

__all__ = ["Built", "FaultOutsideHorizonWarning", "ScenarioError", "build", "builtin_names",
           "load", "merge", "parse_set", "to_toml"]
