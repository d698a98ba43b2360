"""Model-based fault detectors run inside the closed-loop scan: an extended Kalman filter on
the model plant with the ocean current as an augmented state (:mod:`.ekf`) and a Willsky-Jones
GLR bank on its innovations (:mod:`.glr`); :mod:`.run` simulates the loop with them and
:mod:`.study` computes thresholds and confusion matrices."""
