"""Pictures of runs: off-screen MP4 videos (:mod:`~quadfl.viz.render`), the paper's figures and others
(:mod:`~quadfl.viz.plots`), run labels and video defaults.

Imports :mod:`quadfl.sim` and below; never studies, verify or cli.
"""
