"""References: the expression language of scenario files (data, never code), sympy references with exact
derivatives and their cache across processes, and minimum-snap waypoint courses.

Imports :mod:`quadfl.model` and the base modules only.
"""
