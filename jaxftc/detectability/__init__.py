"""What any detector could do: an information-theoretic ceiling on the isolation study (reference §6).

The isolation study (``jaxftc confusion``) asks our observers to tell the classes ``fa1..fam``,
``fs`` and ``none`` apart from noisy outputs. This module bounds what *any* detector could
achieve on the same problem, so that a published accuracy (the thesis' 87.5 %) can be called
reachable or not.

Model (every assumption makes the detector stronger, so the results are upper bounds):

- The detector sees the outputs sampled once per noise hold, ``y_k = y(t_k) + n_k`` with
  ``t_k = k Ts`` and ``n_k ~ N(0, diag(sigma^2))`` independent: the zero-order-held noise of
  reference §1.2 is constant within a hold, so one sample per hold *is* the sampled-data sensor. (A
  continuous-time detector could also exploit the differences of the noise-free signal within
  a hold, where the noise does not change; that is why the bound is stated per sample.)
- It knows the onset, the fault's kind and size, the input applied, the plant, the initial
  state exactly, and the current (``dc(0)``; no random walk). The current random walk (std
  ``sqrt(q_w t)``, about 0.13 N over 15 s at noise scale 1.1) and the 10 % mismatch between
  ``dc(0)`` and the observers' ``dc_nom`` (0.1 N) are unknown to a real detector and would
  lower the detectability of the actuator faults further.
- Fault signature: the noise-free output difference with and without the fault under the
  SAME known input, ``dy(t) = C_out (x_f(t) - x_0(t)) + Ds fs(t)`` (sensor faults add to
  ``y``, :func:`jaxftc.faults.apply_sensor_faults`). ``x_0`` is the plant driven by the input
  that makes it track the reference exactly against the known current, ``tau(t) = M(qd) qd'' +
  C qd' + D qd' + G - f_c(qd)`` along the reference ``qd(t)`` (``f_c = dc`` for the "force"
  current mapping, ``M(q) dc`` for "acceleration"), so ``x_0`` is the reference; ``x_f`` is the
  same plant with the same ``tau(t)`` through the actuator fault
  (:func:`jaxftc.faults.apply_actuator_faults`). Both are integrated from the reference state
  at the last hold instant before the onset (the fault is zero before it) with RK4 at the
  scenario's ``dt``, in one jitted ``lax.scan``. Conditioning on the applied input is what a
  feedback loop allows: the likelihood of the outputs given the input sequence factorises,
  and the input terms cancel in the likelihood ratio.
- Neyman-Pearson deflection of class ``c`` over the samples in ``(onset, onset + T_dec]``
  (``T_dec`` = the decision window's end, 15 s after the onset):
  ``d'_c^2 = sum_k sum_i (dy_i(t_k) / sigma_i)^2`` over the selected output rows.

From ``d'``: the best test between "none" and ``c`` at false-alarm probability ``alpha`` has
``P_D = Q(Q^-1(alpha) - d')``; a classifier's accuracy on class ``c`` is at most ``P_D`` at
``alpha`` = its rate of wrong decisions on "none", so over ``K`` equally frequent classes
(``K - 1`` faulty ones and "none") the accuracy is at most
``A(alpha) = [(1 - alpha) + sum_c Q(Q^-1(alpha) - d'_c)] / K`` (:func:`accuracy_ceiling`). It
ignores confusions between faults, so it is loose when two signatures look alike; the
Bayes-optimal (minimum-distance) classifier's accuracy for the known signatures
(:func:`bayes_accuracy`, from the Gram matrix of the whitened signatures, Monte Carlo in their
span) is the exact optimum of the same model and accounts for them.

Onsets: the signature depends weakly on the onset (through ``M(psi)`` and the trajectory), so
it is computed at a few onsets evenly spread over the study's range; ``d_prime`` is the max
over them (the bound), ``d_prime_min``/``d_prime_max`` show the spread.
"""

from jaxftc.detectability.ceiling import (
    BAYES_SAMPLES,
    TARGET,
    accuracy_ceiling,
    bayes_accuracy,
    best_alpha,
    detection_probability,
    onset_average,
)
from jaxftc.detectability.ideal import (
    Setup,
    deflection,
    fault_signature,
    onset_grid,
    output_mask,
    setup,
)
from jaxftc.detectability.realistic import kalman_deflection
from jaxftc.detectability.report import study, table

__all__ = ["BAYES_SAMPLES", "TARGET", "Setup", "accuracy_ceiling", "bayes_accuracy",
           "best_alpha", "deflection", "detection_probability", "fault_signature",
           "kalman_deflection", "onset_average", "onset_grid", "output_mask", "setup", "study",
           "table"]
