"""Where the project keeps things unless told otherwise: the home folder (cached teachers, artifacts,
reports), the study database and the artifact store, and the environment variables that move them. Light on purpose:
every command's parser reads it."""

DEFAULT_HOME = "storage"
HOME_ENV = "SWIFTDIFF_HOME"
DEFAULT_STORAGE = "sqlite:///storage/swiftdiff.db"
STORAGE_ENV = "SWIFTDIFF_STORAGE"
ARTIFACTS_ENV = "SWIFTDIFF_ARTIFACTS"  # an artifact store URL (default: the study's, else HOME/artifacts)
