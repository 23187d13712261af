"""Typed errors. The CLI maps every :class:`DrumligError` to one line and exit code 1."""


class DrumligError(Exception):
    """Base class of every error drumlig raises on purpose."""


class ConfigError(DrumligError, ValueError):
    """A scene or option value is out of its allowed range."""


class TemplateError(DrumligError):
    """A deck template is missing or refers to an undefined value."""


class MeshError(DrumligError):
    """A mesh could not be built or read."""


class RunFolderError(DrumligError):
    """A run folder is missing, incomplete, or would be overwritten."""


class EngineError(DrumligError):
    """LIGGGHTS is missing, refused the deck, or stopped abnormally."""


class DumpError(DrumligError, ValueError):
    """A dump file is corrupt or lacks a needed column."""


class AnalysisError(DrumligError):
    """An analysis cannot be done on the data given."""


class NotComputedError(DrumligError, AttributeError):
    """A result property was read before ``compute()`` ran."""
