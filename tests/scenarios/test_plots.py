"""A report or sweep figure is rendered once when it is saved (scenarios/plots.py, `_save`).

`tight_layout` leaves a placeholder layout engine on the figure, and matplotlib's savefig then draws
the whole figure once more, unseen, before it renders: a third of a figure's cost for the same pixels
(the PNG files were byte-identical with and without that draw, benchmarks/README.md)."""

from __future__ import annotations

from pathlib import Path

import pytest

from scenarios import plots


def test_a_saved_figure_is_drawn_once(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from matplotlib.figure import Figure

    draws = []
    real_draw = Figure.draw

    def counting_draw(self, renderer):
        draws.append(renderer)
        return real_draw(self, renderer)

    monkeypatch.setattr(Figure, "draw", counting_draw)
    fig, ax = plots.plt.subplots(figsize=(6.5, 4.5))
    ax.plot([0.0, 1.0, 2.0], [1.0, 3.0, 2.0], "-o")
    ax.set_xlabel("tether.stiffness")
    ax.set_ylabel("tension_max_n")
    path = plots._save(fig, tmp_path / "figure.png")
    assert path.stat().st_size > 0
    assert len(draws) == 1
