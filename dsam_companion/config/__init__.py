"""Typed, validated parameter sets loaded from ``params/*.toml`` (see :mod:`.core`)."""

from .controller import ControllerParams, load_controller
from .core import Frequency, ParameterError, ParameterWarning, ParamsBase, load_params, vary
from .search import params_dir, resolve_param_file
from .vehicle import ArmParams, BaseParams, RotorParams, VehicleParams, load_vehicle

__all__ = [
    "ArmParams",
    "ControllerParams",
    "load_controller",
    "BaseParams",
    "Frequency",
    "ParameterError",
    "ParameterWarning",
    "ParamsBase",
    "RotorParams",
    "VehicleParams",
    "load_params",
    "load_vehicle",
    "params_dir",
    "resolve_param_file",
    "vary",
]
