"""explore-viz: decentralized multi-agent exploration where communicating is an action."""

__version__ = "0.1.0"
