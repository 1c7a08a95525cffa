"""Estimators behind one interface, a registry by name, and the runner that feeds them."""

from fgquad.estimators.base import (
    ESTIMATORS,
    Estimator,
    StateEstimate,
    make_estimator,
    register,
)

__all__ = ["ESTIMATORS", "Estimator", "StateEstimate", "make_estimator", "register"]
