"""The two errors of bad input; each message names the file and the key or column."""

from __future__ import annotations


class ConfigError(ValueError):
    """A configuration file or override is invalid; the message names file and key.

    ``errors`` holds one ``file: dotted.key: message`` line per problem; the message is those
    lines, one per line, so a bad file reports every error at once.
    """

    def __init__(self, message: str, errors: list[str] | None = None):
        super().__init__(message)
        self.errors = errors if errors is not None else [message]

    @classmethod
    def of(cls, errors: list[str]) -> ConfigError:
        """One error for several problems."""
        return cls("\n".join(errors), errors)


class DataError(ValueError):
    """Recorded data are missing or malformed; the message names the file and the column."""
