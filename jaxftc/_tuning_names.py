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
