"""Exceptions raised by backlash_control; each names the thing that was wrong."""


class BacklashControlError(Exception):
    """Base class of every error this package raises on purpose."""


class ConfigError(BacklashControlError, ValueError):
    """A parameter file or a parameter value is unusable (names the file and the key)."""


class InputError(BacklashControlError, ValueError):
    """A control step received a non-finite or otherwise unusable input; the state is unchanged."""


class DesignError(BacklashControlError, ValueError):
    """The design cannot be carried out for the given plant (for example a non-positive
    inertia)."""


class SimulationError(BacklashControlError):
    """The simulated bench left the finite numbers (a model too stiff for its step, or absurd)."""


class IdentificationError(BacklashControlError, ValueError):
    """Recorded data cannot be used for identification (names the bag and what is missing)."""


class RenamedParameterWarning(UserWarning):
    """A parameter file uses a parameter's old name; it still reads, under the new one."""
