"""The figures of ``fofro paper`` and ``fofro log plot`` show what they claim (issue 12):
Fig. 8 is drawn to scale, Fig. 6 shows every force and torque component, rotor-speed units
are named the same way everywhere, and no text is clipped at the figure's edge."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib
import numpy as np
import pytest
from matplotlib.figure import Figure
from matplotlib.text import Text
from mpl_toolkits.mplot3d import proj3d

from fofro.inprocess import COLUMNS, PaperRun, run_paper_scenario
from fofro.paper_report import figure_flight_pose, write_outputs
from logs.mcap_log import read_log
from logs.plot import PLOT_FILES, ROTOR_SPEED_LABEL, figure_control, plot_log

PAPER_FIGURES = (
    "fig5_tracking_errors.png",
    "fig6_control.png",
    "fig7_rotor_speeds.png",
    "fig8_flight_pose.png",
)
CLIP_TOLERANCE_PX = 1.0  # anti-aliasing may spill a pixel


@pytest.fixture(scope="module")
def run() -> PaperRun:
    """Section VI up to just past the t = 5 s position jump and its force peaks (ERRATA 13)."""
    return run_paper_scenario(duration_s=6.0)


@dataclass
class SavedFigure:
    figure: Figure
    path: Path
    texts: list[str] = field(default_factory=list)  # every non-empty text drawn
    outside: list[str] = field(default_factory=list)  # those whose extent leaves the canvas


@pytest.fixture
def saved_figures(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[SavedFigure]]:
    """Every figure saved while the test runs, with the texts the save actually drew (tick
    labels outside the view are never drawn) and those that fell outside the PNG."""
    saved: list[SavedFigure] = []
    drawing: list[SavedFigure] = []
    original_draw, original_savefig = Text.draw, Figure.savefig

    def draw(self: Text, renderer: matplotlib.backend_bases.RendererBase) -> None:
        original_draw(self, renderer)
        if drawing and self.get_visible() and self.get_text().strip():
            box = self.get_window_extent(renderer)
            drawing[-1].texts.append(self.get_text())
            width, height = renderer.get_canvas_width_height()
            tol = CLIP_TOLERANCE_PX
            if box.x0 < -tol or box.y0 < -tol or box.x1 > width + tol or box.y1 > height + tol:
                drawing[-1].outside.append(f"{self.get_text()!r} at {np.round(box.extents).tolist()}")

    def savefig(self: Figure, fname: str | Path, *args: object, **kwargs: object) -> None:
        drawing.append(SavedFigure(self, Path(fname)))
        try:
            original_savefig(self, fname, *args, **kwargs)
        finally:
            saved.append(drawing.pop())

    monkeypatch.setattr(Text, "draw", draw)
    monkeypatch.setattr(Figure, "savefig", savefig)
    yield saved


def _panel_labels(figure: Figure) -> list[str]:
    labels = []
    for ax in figure.axes:
        labels += [ax.get_xlabel(), ax.get_ylabel()]
        if hasattr(ax, "get_zlabel"):
            labels.append(ax.get_zlabel())
    return [label for label in labels if label]


# -- Fig. 8 --------------------------------------------------------------------------------


def _display_jacobian(ax: matplotlib.axes.Axes, centre: np.ndarray, step_m: float = 1.0) -> np.ndarray:
    """Pixels per metre along data X, Y and Z at ``centre``: the 2×3 map data → display."""
    proj = ax.get_proj()

    def pixel(point: np.ndarray) -> np.ndarray:
        x, y, _ = proj3d.proj_transform(*point, proj)
        return ax.transData.transform((x, y))

    origin = pixel(centre)
    return np.column_stack([(pixel(centre + step_m * e) - origin) / step_m for e in np.eye(3)])


def test_fig8_draws_the_three_axes_to_one_scale(run: PaperRun) -> None:
    figure = figure_flight_pose(run)
    figure.canvas.draw()
    ax = figure.axes[0]
    limits = np.array([ax.get_xlim3d(), ax.get_ylim3d(), ax.get_zlim3d()])  # rows (low, high)
    low, spans = limits[:, 0], limits[:, 1] - limits[:, 0]
    box = np.array(ax.get_box_aspect())
    np.testing.assert_allclose(box / box[0], spans / spans[0], rtol=1e-9)
    # A to-scale orthographic view maps data to display as s·(two rows of a rotation): the
    # rows are orthogonal and of one length, everywhere in the box. The old figure's cube box
    # and perspective view gave a metre of Z several times the pixels of a metre of X.
    for fraction in (0.5, 0.1, 0.9):
        jac = _display_jacobian(ax, low + fraction * spans)
        gram = jac @ jac.T
        np.testing.assert_allclose(gram / (np.trace(gram) / 2.0), np.eye(2), atol=1e-6)
    # The limits hold the path with room for the 4-m triad arms.
    pos = run.table[:, 1:4]
    assert np.all(limits[:, 0] <= pos.min(axis=0) - 4.0 + 1e-9)
    assert np.all(pos.max(axis=0) + 4.0 - 1e-9 <= limits[:, 1])


# -- Fig. 6 --------------------------------------------------------------------------------


def test_fig6_gives_every_component_a_panel_that_holds_its_extremes(run: PaperRun) -> None:
    t = run.column("t")
    i = COLUMNS.index("Fx")
    force, torque = run.table[:, i : i + 3], run.table[:, i + 3 : i + 6]
    figure = figure_control(t, force, torque)
    figure.canvas.draw()
    panels = np.array(figure.axes).reshape(3, 2)
    for column, values in enumerate((force, torque)):
        for axis in range(3):
            ax = panels[axis, column]
            (line,) = ax.get_lines()  # one trace per panel: nothing can hide behind another
            np.testing.assert_array_equal(line.get_ydata(), values[:, axis])
            low, high = ax.get_ylim()
            assert low <= values[:, axis].min() and values[:, axis].max() <= high
    # The case: the Fy spike at the t = 5 s jump, which Fz used to cover.
    fy_panel = panels[1, 0]
    peak = int(np.argmax(force[:, 1]))
    assert 5.0 < t[peak] < 5.2 and force[peak, 1] > 1000.0
    assert fy_panel.get_ylabel() == "Fy [N]"
    assert (
        f"peak {force[peak, 1]:.4g} N at {t[peak]:.2f} s" in fy_panel.get_legend().get_texts()[0].get_text()
    )


# -- every figure ---------------------------------------------------------------------------


def _check_saved(saved: list[SavedFigure], names: tuple[str, ...]) -> None:
    assert [s.path.name for s in saved] == list(names)
    for figure in saved:
        assert figure.texts, f"{figure.path.name}: no text drawn at all"
        assert not figure.outside, f"{figure.path.name}: clipped text {figure.outside}"
        labels = _panel_labels(figure.figure)
        for label in labels:
            assert label.endswith("]") and "[" in label, f"{figure.path.name}: {label!r} names no unit"
        rotor = [label for label in labels if "rotor" in label or "Ω" in label]
        assert all(label == ROTOR_SPEED_LABEL for label in rotor), f"{figure.path.name}: {rotor}"


def test_paper_figures_clip_no_text_and_name_every_unit(
    run: PaperRun, saved_figures: list[SavedFigure], tmp_path: Path
) -> None:
    write_outputs(run, tmp_path)
    _check_saved(saved_figures, PAPER_FIGURES)
    fig7 = saved_figures[2].figure
    assert {ax.get_ylabel() for ax in fig7.axes} == {ROTOR_SPEED_LABEL}


def test_log_plots_clip_no_text_and_name_every_unit(
    short_flight_log: Path, saved_figures: list[SavedFigure], tmp_path: Path
) -> None:
    plot_log(read_log(short_flight_log), tmp_path)
    _check_saved(saved_figures, PLOT_FILES)
    rotor_figure = saved_figures[PLOT_FILES.index("06_rotor_speeds.png")].figure
    assert {ax.get_ylabel() for ax in rotor_figure.axes} == {ROTOR_SPEED_LABEL}


def test_the_clip_check_sees_a_clipped_label(saved_figures: list[SavedFigure], tmp_path: Path) -> None:
    # The check itself must be able to fail: a y-label pushed off the left edge.
    figure = Figure(figsize=(4, 3))
    ax = figure.add_subplot()
    ax.set_ylabel("ωx [rad/s]", labelpad=60)
    figure.savefig(tmp_path / "clipped.png")
    assert saved_figures[0].outside and "ωx [rad/s]" in saved_figures[0].outside[0]
