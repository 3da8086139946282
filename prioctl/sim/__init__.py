"""MuJoCo simulation of a preset's scene (imports MuJoCo; not loaded by ``import prioctl``)."""

from prioctl.sim.stepper import Simulation, StepResult, load_scene_model

__all__ = ["Simulation", "StepResult", "load_scene_model"]
