"""Studies built on many runs: the paper's claims and their reproduction, the HTML report, ``compare``,
Monte Carlo sweeps, and the wording of ``check``'s verdict.

Imports :mod:`quadfl.viz`, :mod:`quadfl.sim` and below; never verify or cli.
"""
