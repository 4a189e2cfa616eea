"""Exceptions raised by the solver for inputs it cannot accept."""


class ParameterError(ValueError):
    """A material or press parameter is outside its admissible range.

    The message names the parameter, the offending value and, for tabulated
    parameters, the relative density at which it occurs.
    """
