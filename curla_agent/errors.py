"""The one exception base class of curla_agent."""

from curla_sim.errors import InvalidConfig


class CurlaAgentError(Exception):
    """Base of every error curla_agent raises on purpose (bad config, missing weights, ...)."""


class ConfigError(CurlaAgentError, InvalidConfig):
    """A configuration value is out of range; the message says what would be valid."""


class CheckpointError(CurlaAgentError):
    """A checkpoint is missing, unreadable or does not fit the configured model."""
