"""The DSAM model, written once in CasADi symbols: kinematics, dynamics, rotors, contact.

Numeric API: :class:`DSAMModel`. Symbolic building blocks: :mod:`.kinematics`, :mod:`.dynamics`,
:mod:`.rotors`, :mod:`.contact`, :mod:`.so3`.
"""

from .model import DSAMModel, ModelFunctions
from .rotors import RotorMaps, rotor_maps, thrust_axes_body

__all__ = ["DSAMModel", "ModelFunctions", "RotorMaps", "rotor_maps", "thrust_axes_body"]
