"""The vehicle and its equations: parameters and allocation (Table 1, eq. (1) and any layout), presets,
the ``[vehicle]`` / ``[plant]`` tables and MJCF import, the attitude kinematics (R, J, H), eqs. (3)-(4) as
pure functions, and the state type.

The lowest role: imports only the base modules :mod:`quadfl.errors`, :mod:`quadfl.diagnostics` and
:mod:`quadfl.paths` (the layers contract in ``pyproject.toml``, checked by ``lint-imports``).
"""
