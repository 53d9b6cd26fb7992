"""swiftdiff: one-step diffusion for real-time human motion prediction, and the study service that tunes it.

`swiftdiff.load_predictor(path)` opens a trained model for prediction (swiftdiff/api.py).
"""

__version__ = "0.1.0"


def __getattr__(name: str) -> object:
    # Imported on first use: `import swiftdiff` stays light for the command line's start-up.
    if name == "load_predictor":
        from swiftdiff.api import load_predictor

        return load_predictor
    raise AttributeError(f"module 'swiftdiff' has no attribute {name!r}")
