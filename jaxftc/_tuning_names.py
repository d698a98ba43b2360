"""Names of the tuner's parameters, modes and losses (no JAX import: the CLI's parser reads
them; :mod:`jaxftc.tuning` re-exports them)."""

#: every parameter the tuner can move, in this order
TUNABLE = ("K0", "K1", "rho1", "rho2", "lambda1", "delta1", "delta2", "tau_f", "rho_c",
           "delta_c", "omega_e")
#: the default set (issue 7); scheme 2 (``ftc2``) uses :data:`DEFAULT_PARAMS_FTC2`
DEFAULT_PARAMS = ("K0", "K1", "rho1", "rho2")
#: the default set of scheme 2 (no actuator observer: the FTC2 sliding gain instead of rho2)
DEFAULT_PARAMS_FTC2 = ("K0", "K1", "rho1", "rho_c")
#: differentiation modes of ``jaxftc tune --mode``
MODES = ("auto", "forward", "reverse")
#: the named losses of ``jaxftc tune --loss`` (weights: ``jaxftc.tuning.LossWeights``,
#: ``jaxftc.tuning.ISOLATION_WEIGHTS``)
LOSSES = ("default", "isolation")
#: the scenario tables whose declared parameters are tunable as ``TABLE.NAME`` (a user's
#: controller, observer or residual generator: ``controller.kp``, ...)
USER_TABLES = ("controller", "observer", "residual")


def is_user(name: str) -> bool:
    """Whether ``name`` is a declared parameter's name (``controller.kp``, ...)."""
    head, dot, tail = name.partition(".")
    return bool(dot) and head in USER_TABLES and tail.isidentifier()
