"""The one exception base class of curla_trainer."""

from curla_sim.errors import InvalidConfig


class CurlaTrainerError(Exception):
    """Base of every error curla_trainer raises on purpose (bad config, bad run dir, ...)."""


class ConfigError(CurlaTrainerError, InvalidConfig):
    """A configuration value is out of range; the message says what would be valid."""

