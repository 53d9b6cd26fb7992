"""Figures of studies and predictions, drawn with matplotlib's object API (no pyplot, no display)."""

from pathlib import Path

from matplotlib.figure import Figure


def save_figure(figure: Figure, stem: Path, formats: tuple[str, ...] = ("png", "svg")) -> list[Path]:
    """Written to `stem.<format>` for each format, each file put in place only once complete."""
    stem.parent.mkdir(parents=True, exist_ok=True)
    paths = []
    for suffix in formats:
        path = stem.with_name(f"{stem.name}.{suffix}")
        partial = path.with_name(f".{path.name}.partial")
        figure.savefig(partial, format=suffix, dpi=120)
        partial.replace(path)
        paths.append(path)
    return paths
