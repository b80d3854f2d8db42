"""Locating and loading ``models/quadrotor.xml``."""

from __future__ import annotations

import os
from pathlib import Path

import mujoco

__all__ = ["model_path", "load_model"]


def model_path() -> Path:
    """Path of the MJCF: $QUADFL_MODEL, else the copy in an installed wheel, else the repository's."""
    env = os.environ.get("QUADFL_MODEL")
    if env:
        return Path(env)
    package = Path(__file__).resolve().parents[1]  # src/quadfl (this file is quadfl/model/template.py)
    # the wheel's copy (quadfl/models/), else the repository's models/ beside src/
    for candidate in (package / "models" / "quadrotor.xml", package.parents[1] / "models" / "quadrotor.xml"):
        if candidate.is_file():
            return candidate
    raise FileNotFoundError("models/quadrotor.xml not found; set QUADFL_MODEL to its path")


def load_model(timestep: float | None = None) -> mujoco.MjModel:
    """Compile the quadrotor MJCF; ``timestep`` [s] overrides the file's."""
    model = mujoco.MjModel.from_xml_path(str(model_path()))
    if timestep is not None:
        model.opt.timestep = timestep
    return model
