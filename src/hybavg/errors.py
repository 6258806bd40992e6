"""Exception classes of hybavg.

Every error the library raises on purpose derives from :class:`HybavgError`, so a caller (and the
CLI) can catch one root. Problems with a model description derive from :class:`ModelError`; problems
met while integrating derive from :class:`SimulationError`; problems of the return map and of the
averaging analysis have their own branches.
"""

from __future__ import annotations


class HybavgError(Exception):
    """Root of every error hybavg raises on purpose."""


# --------------------------------------------------------------------------- model layer
class ModelError(HybavgError, ValueError):
    """A model description (Python or file) is not valid (also a :class:`ValueError`)."""


class ModelFileError(ModelError):
    """A model file cannot be read or is not valid TOML or does not have the expected layout."""


class ModelSyntaxError(ModelError):
    """An expression in a model is not in the accepted (whitelisted) grammar."""

    def __init__(self, message: str, *, source: str | None = None, field: str | None = None,
                 position: tuple[int, int] | None = None) -> None:
        where = []
        if source:
            where.append(str(source))
        if field:
            where.append(f"field {field!r}")
        if position is not None:
            where.append(f"line {position[0]}, column {position[1]}")
        prefix = ", ".join(where)
        super().__init__(f"{prefix}: {message}" if prefix else message)
        self.source = source
        self.field = field
        self.position = position


class UnknownSymbolError(ModelSyntaxError):
    """An expression uses a name that is neither a state, a parameter nor a definition."""


class ComponentError(ModelError):
    """A flow or reset lacks a component for some state, or has one for a name that is not a state."""


class FlowComponentError(ComponentError):
    """A mode's flow lacks a component for some state, or names something that is not a state."""


class ResetComponentError(ComponentError):
    """A guard's reset omits a state, or names something that is not a state."""


class DirectionError(ModelError):
    """A guard direction is not one of 'rising', 'falling' or 'either'."""


class ParameterError(ModelError):
    """A parameter value is missing, not numeric, or not finite; or an unknown parameter is set."""


class FixedPointSpecError(ModelError):
    """The averaging data (phase, slow states, eps, fixed point) are incomplete or inconsistent."""


class ModeError(ModelError):
    """A guard targets a mode that does not exist, or mode names clash."""


class DefinitionError(ModelError):
    """A helper definition refers to itself (directly or through other definitions) or clashes."""


class UnknownModelError(ModelError):
    """A model name is neither a built-in model nor an existing file."""


# --------------------------------------------------------------------------- engine
class SimulationError(HybavgError):
    """Integration of a hybrid system failed."""


class FlowError(SimulationError):
    """The vector field produced a non-finite value."""


class ResetError(SimulationError):
    """A reset produced a non-finite value or left the model's domain."""


class PhaseRateError(SimulationError):
    """In an averageable model the phase rate is not positive where the flow goes."""


# --------------------------------------------------------------------------- return maps / analysis
class ReturnMapError(HybavgError):
    """A return map cannot be evaluated (for instance the section is never reached)."""


class FixedPointError(ReturnMapError):
    """Newton's method for a fixed point of a return map failed.

    Attributes
    ----------
    reason : str or None
        Why, in a word or two: 'diverged', 'left the domain', 'guard not reached', 'off the
        section', 'grazing', 'singular'; None for a bad argument (e.g. a non-positive ``tol``).
    status : hybavg.ReturnMapStatus or None
        The return-map status behind the failure.
    """

    def __init__(self, message: str, *, reason: str | None = None, status: object = None) -> None:
        super().__init__(message)
        self.reason = reason
        self.status = status


class AnalysisError(HybavgError):
    """The averaging analysis cannot be carried out for this model."""


__all__ = [
    "AnalysisError",
    "ComponentError",
    "DefinitionError",
    "DirectionError",
    "FixedPointError",
    "FixedPointSpecError",
    "FlowComponentError",
    "FlowError",
    "HybavgError",
    "ModeError",
    "ModelError",
    "ModelFileError",
    "ModelSyntaxError",
    "ParameterError",
    "PhaseRateError",
    "ResetComponentError",
    "ResetError",
    "ReturnMapError",
    "SimulationError",
    "UnknownModelError",
    "UnknownSymbolError",
]


# --------------------------------------------------------------------------- averaging analysis
class NoAveragingDataError(AnalysisError):
    """The model has no averaging data (phase, slow states, eps parameter, fixed point x*)."""


class UnsupportedModelError(AnalysisError):
    """The model is outside what the averaging analysis handles (e.g. a guard that cannot be chosen)."""


class GuardNotReachedError(AnalysisError):
    """No crossing of the guard was found near the point where the time-to-event map is needed."""


__all__ += ["GuardNotReachedError", "NoAveragingDataError", "UnsupportedModelError"]


# --------------------------------------------------------------------------- return maps
class SectionNotReachedError(ReturnMapError):
    """The cycle did not reach the section guard within the time, step or event limits."""


class DomainError(ReturnMapError):
    """The cycle left the model's domain (non-finite flow or reset, step underflow, phase rate <= 0)."""


class SectionError(ReturnMapError):
    """A point cannot be placed on the section, or the cycle does not end on it."""


__all__ += ["DomainError", "SectionError", "SectionNotReachedError"]


# --------------------------------------------------------------------------- derivation of the averageable form
class DerivationError(ModelError):
    """A model cannot be brought to phase-amplitude form, or its other modes cannot be folded."""


__all__ += ["DerivationError"]
