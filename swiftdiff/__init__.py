"""swiftdiff: one-step diffusion for real-time human motion prediction, and the study service that tunes it."""

__version__ = "0.1.0"
