"""The terms of the force controller's objective, one per module (`base` holds what they
share). Each needs torch."""

from controllers.force.terms.base import AnalyticTerm, Term, TermInputs
from controllers.force.terms.clearance import ArmClearance
from controllers.force.terms.floor import TcpFloor
from controllers.force.terms.joint_limits import JointLimitMargin
from controllers.force.terms.joint_targets import JointTargets

__all__ = [
    "AnalyticTerm",
    "ArmClearance",
    "JointLimitMargin",
    "JointTargets",
    "TcpFloor",
    "Term",
    "TermInputs",
]
