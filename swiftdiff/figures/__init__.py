"""Figures of studies and predictions, drawn with matplotlib's object API (no pyplot, no display)."""

from pathlib import Path

from matplotlib.figure import Figure

from swiftdiff.files import written_whole


def save_figure(figure: Figure, stem: Path, formats: tuple[str, ...] = ("png", "svg")) -> list[Path]:
    """Written to `stem.<format>` for each format, each file put in place only once complete."""
    paths = []
    for suffix in formats:
        path = stem.with_name(f"{stem.name}.{suffix}")
        with written_whole(path) as partial:
            figure.savefig(partial, format=suffix, dpi=120)
        paths.append(path)
    return paths
