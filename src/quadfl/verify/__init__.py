"""Requirements and their verdicts: what a controller *must* do, stated in signal temporal logic.

:mod:`quadfl.verify.stl` parses a requirement's formula (``always[10, 20](abs(e_z) <= 5 cm)``) into a
typed syntax tree, :mod:`quadfl.verify.signals` computes the signals a formula names (``e_z`` [m],
``tilt`` [rad], ``sat_time`` [s], ...) from a run's log or a batch's recorded rows, and
:mod:`quadfl.verify.monitor` computes its quantitative robustness (Donzé & Maler 2010) vectorised over
(N simulations x n samples); the verify campaign (envelopes, falsification, verdicts) will live here
too. The package sits above :mod:`quadfl.studies` and below :mod:`quadfl.cli`: it may import
:mod:`quadfl.sim` (the log, its metrics), numpy and scipy, and nothing from :mod:`quadfl.cli`.
"""
