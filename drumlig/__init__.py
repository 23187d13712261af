"""drumlig: LIGGGHTS studies of a rotating drum around a fixed coaxial pipe."""

__version__ = "0.4.0"
