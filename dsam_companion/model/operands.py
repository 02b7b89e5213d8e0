"""Operands of the laws that are written once for numpy and CasADi alike (the INDI laws, the
wrench estimate, the tilt layer's arm correction): numeric input is taken as a float array and the
result is numpy; a CasADi symbol passes through and the result is an expression (the schemes'
compiled inner step builds its function from the same laws)."""

from __future__ import annotations

import casadi as ca
import numpy as np


def is_symbolic(*xs) -> bool:
    """Any of ``xs`` is a CasADi SX/MX symbol or expression."""
    return any(isinstance(x, (ca.SX, ca.MX)) for x in xs)


def operand(x):
    """A float array of numeric input; a CasADi expression unchanged."""
    return x if is_symbolic(x) else np.asarray(x, dtype=float)


def vcat(*xs):
    """Stack vectors: ``ca.vertcat`` if any is symbolic, else ``np.concatenate`` of float arrays."""
    return ca.vertcat(*xs) if is_symbolic(*xs) else np.concatenate([np.asarray(x, dtype=float) for x in xs])
