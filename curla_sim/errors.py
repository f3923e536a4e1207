"""The one exception base class of curla_sim, and the mixin every package's ConfigError has."""


class CurlaSimError(Exception):
    """Base of every error curla_sim raises on purpose (bad config, unknown track, ...)."""


class InvalidConfig(ValueError):
    """Mixin of each package's ConfigError (not a base of its own): any bad configuration.

    Every package keeps its own base class; its ConfigError is also this, so code that
    builds another package's config can catch every configuration error with one class.
    """


class ConfigError(CurlaSimError, InvalidConfig):
    """A configuration value is out of range; the message says what would be valid."""
