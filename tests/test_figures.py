"""The report's figures: which rows they show, how they group and colour them, their sizes,
the error maps, and the replay GIF's colours. Synthetic results and grids, no pipeline."""

from __future__ import annotations

from types import SimpleNamespace

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.colors import to_rgb  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from PIL import Image  # noqa: E402

from dynocc.baselines import BASELINE_KINDS  # noqa: E402
from dynocc.grids import Cell  # noqa: E402
from dynocc.report.figures import draw_figures, qualitative_figure  # noqa: E402
from dynocc.report.results import comparison_lines, pose_panels  # noqa: E402
from dynocc.viz.curves import horizon_panels, mse_vs_is  # noqa: E402
from dynocc.viz.grids import EOGM_COLOURS, eogm_rgb, occupancy_error  # noqa: E402
from dynocc.viz.rows import chosen_rows, entry_of, row_groups, row_styles  # noqa: E402
from dynocc.viz.stream_gif import (  # noqa: E402
    FORECAST_PANELS_S,
    GAP_PX,
    LEGEND_PX,
    SCALE,
    TITLE_PX,
    GifWriter,
    legend_entries,
)

LEARNED = {
    "double_prong_predicted": "double_prong",
    "prednet": "prednet",
    "double_prong_predicted_ego": "double_prong",
    "double_prong_predicted_ego_planned": "double_prong",
    "double_prong_gt_ego": "double_prong",
    "prednet_ego": "prednet",
    "prednet_ego_planned": "prednet",
    "mim_ego": "mim",
    "mim_ego_planned": "mim",
}
STEPS, OBSERVED, SIZE = 15, 5, 32
METRIC_NAMES = ("mse", "dynamic_mse", "image_similarity")


def _results(seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    names = [*LEARNED, *BASELINE_KINDS]
    return {
        name: {
            "mse": float(rng.uniform(0.01, 0.05)),
            "mse_se": 0.002,
            "dynamic_mse": float(rng.uniform(1e-3, 2e-3)),
            "dynamic_mse_se": 1e-4,
            "image_similarity": float(rng.uniform(4, 14)),
            "image_similarity_se": 0.8,
        }
        for name in names
    }


def _curves(results: dict) -> list[dict]:
    return [
        {
            "model": name,
            "step": s + 1,
            "seconds": round(0.1 * (s + 1), 2),
            **{m: row[m] * (1 + 0.1 * s) for m in METRIC_NAMES},
        }
        for name, row in results.items()
        for s in range(STEPS)
    ]


def _examples(results: dict, seed: int = 1) -> dict:
    rng = np.random.default_rng(seed)

    def masses(frames: int) -> np.ndarray:
        occupied = rng.uniform(0, 1, (frames, SIZE, SIZE)).astype(np.float32)
        free = (1 - occupied) * rng.uniform(0, 1, (frames, SIZE, SIZE)).astype(np.float32)
        return np.stack([occupied, free], axis=1)

    return {"ground truth": masses(OBSERVED + STEPS), **{n: masses(STEPS) for n in results}}


def test_groups_put_every_row_in_exactly_one_panel_row():
    names = list(_results())
    groups = row_groups(names, LEARNED)
    assert list(groups) == ["paper", "other", "baselines"]
    assert sorted(n for rows in groups.values() for n in rows) == sorted(names)
    assert all(LEARNED[n] == "double_prong" for n in groups["paper"])
    assert all(LEARNED[n] != "double_prong" for n in groups["other"])
    assert groups["baselines"] == list(BASELINE_KINDS)
    # A row whose family is unknown counts as another family; empty groups are left out.
    assert row_groups(["plugin_ego", "last_frame"], {}) == {
        "other": ["plugin_ego"],
        "baselines": ["last_frame"],
    }


def test_colours_are_one_per_model_and_the_line_tells_the_setting():
    names = list(_results())
    styles = row_styles(names, LEARNED)
    for name in LEARNED:
        same_entry = [n for n in LEARNED if entry_of(n) == entry_of(name)]
        assert {styles[n].colour for n in same_entry} == {styles[name].colour}
    entry_colours = {entry_of(n): styles[n].colour for n in LEARNED}
    assert len(set(entry_colours.values())) == len(entry_colours)  # distinct models, distinct
    assert styles["prednet"].linestyle != styles["prednet_ego"].linestyle
    assert styles["prednet_ego"].linestyle != styles["prednet_ego_planned"].linestyle
    for baseline in BASELINE_KINDS:  # grey, and never a learned row's colour
        r, g, b = to_rgb(styles[baseline].colour)
        assert r == g == b and styles[baseline].colour not in entry_colours.values()
    # Deterministic: the same rows give the same styles in every figure of a run.
    assert row_styles(names, LEARNED) == styles


def test_horizon_panels_group_rows_with_consistent_colours_and_legends_outside():
    results = _results()
    names = list(results)
    styles = row_styles(names, LEARNED)
    figure = horizon_panels(_curves(results), names, LEARNED, METRIC_NAMES)
    axes = np.array(figure.axes).reshape(3, len(METRIC_NAMES))
    groups = list(row_groups(names, LEARNED).values())
    figure.canvas.draw()
    renderer = figure.canvas.get_renderer()
    for r, rows in enumerate(groups):
        for axis in axes[r]:
            # The group's own curves (wide grey reference line aside), in the rows' styles.
            lines = [line for line in axis.get_lines() if line.get_linewidth() < 3]
            assert [to_rgb(line.get_color()) for line in lines] == [
                to_rgb(styles[n].colour) for n in rows
            ]
            assert [line.get_linestyle() for line in lines] == [
                Line2D([], [], linestyle=styles[n].linestyle).get_linestyle() for n in rows
            ]
        legend = axes[r][-1].get_legend()
        assert [t.get_text() for t in legend.get_texts()][: len(rows)] == rows
        box = legend.get_window_extent(renderer)
        for axis in axes[r]:  # the legend covers no data
            assert not box.overlaps(axis.get_window_extent(renderer))
    plt.close(figure)


def test_scatter_has_one_marker_per_row_with_its_standard_errors():
    results = _results()
    panels = pose_panels(list(results))
    assert sorted(n for rows in panels.values() for n in rows) == sorted(results)
    assert set(panels["implicit (no pose)"]) == {"double_prong_predicted", "prednet", "last_frame"}
    styles = row_styles(list(results), LEARNED)
    figure = mse_vs_is(results, LEARNED, panels)
    drawn = {}
    for axis in figure.axes:
        for container in axis.containers:  # one errorbar container per marker
            line = container.lines[0]
            x, y = line.get_xdata()[0], line.get_ydata()[0]
            name = next(
                n
                for n, r in results.items()
                if np.isclose(100 * r["mse"], x) and np.isclose(r["image_similarity"], y)
            )
            drawn[name] = to_rgb(line.get_color())
            horizontal = container.lines[2][0].get_segments()[0]
            assert np.allclose([p[0] for p in horizontal], [x - 0.2, x + 0.2])  # ± mse_se (×1e-2)
    shown = [n for rows in panels.values() for n in rows]
    assert set(drawn) <= set(shown) and len(drawn) >= len(LEARNED)
    for name, colour in drawn.items():
        assert colour == to_rgb(styles[name].colour)
    plt.close(figure)


def test_the_chosen_rows_are_the_papers_method_the_best_other_family_and_baseline():
    results = _results()
    chosen = chosen_rows(results, LEARNED)
    others = [n for n in LEARNED if LEARNED[n] != "double_prong"]
    assert chosen["paper"] == "double_prong_predicted_ego"
    assert chosen["other"] == min(others, key=lambda n: results[n]["mse"])
    assert chosen["baseline"] == min(BASELINE_KINDS, key=lambda n: results[n]["mse"])
    del results["double_prong_predicted_ego"]
    assert chosen_rows(results, LEARNED)["paper"] == "double_prong_predicted"
    only_other = {n: results[n] for n in ("prednet_ego", "mim_ego", "last_frame")}
    assert chosen_rows(only_other, LEARNED) == {  # no double prong: the best learned row
        "learned": min(("prednet_ego", "mim_ego"), key=lambda n: results[n]["mse"]),
        "other": max(("prednet_ego", "mim_ego"), key=lambda n: results[n]["mse"]),
        "baseline": "last_frame",
    }


def test_error_map_is_the_occupancy_probability_difference():
    rng = np.random.default_rng(3)
    predicted, truth = rng.uniform(0, 0.5, (2, 2, 8, 8)).astype(np.float32)
    p = 0.5 * predicted[0] + 0.5 * (1 - predicted[1])
    p_truth = 0.5 * truth[0] + 0.5 * (1 - truth[1])
    assert np.allclose(occupancy_error(predicted, truth), np.abs(p - p_truth))
    assert np.allclose(occupancy_error(truth, truth), 0.0)


def test_qualitative_figure_shows_the_chosen_rows_with_their_error_maps():
    results = _results()
    examples = _examples(results)
    shown = chosen_rows(results, LEARNED)
    figure = qualitative_figure(examples, shown, OBSERVED)
    truth = examples["ground truth"]
    errors = [a.images[0] for a in figure.axes if a.images and a.images[0].get_array().ndim == 2]
    assert len(errors) == 3 * 4  # three prediction rows at four horizons
    for image, (name, step) in zip(
        errors, [(n, s) for n in shown.values() for s in (1, 5, 10, 15)]
    ):
        expected = occupancy_error(examples[name][step - 1], truth[OBSERVED + step - 1])
        assert np.allclose(image.get_array(), expected)
        assert image.get_clim() == (0.0, 1.0)
    labels = [a.get_ylabel() for a in figure.axes if a.get_ylabel()]
    assert labels[:2] == ["observed", "ground truth"]
    assert [label.split(":")[0] for label in labels[2:5]] == [
        "the paper's method",
        "best other family (MSE)",
        "best baseline (MSE)",
    ]
    plt.close(figure)


def test_draw_figures_writes_readable_sizes_and_labels_within_the_image(tmp_path):
    results = _results()
    paths = draw_figures(
        tmp_path / "plots",
        tmp_path / "figures",
        results,
        _curves(results),
        _examples(results),
        OBSERVED,
        LEARNED,
    )
    assert set(paths) == {"curves", "scatter", "qualitative", "animation"}
    for key in ("curves", "scatter", "qualitative"):
        with Image.open(paths[key]) as image:
            width, height = image.size
            assert width <= 1800 and height <= 1400, (key, image.size)
    with Image.open(paths["qualitative"]) as image:
        assert image.size[0] > image.size[1]  # landscape, for a laptop screen
    with Image.open(paths["animation"]) as animation:
        assert animation.n_frames >= 2 and animation.size[0] > 2 * animation.size[1]
        colours = _frame_colours(animation, animation.n_frames - 1)
    for colour in EOGM_COLOURS.values():  # the legend's swatches (a 256-colour palette)
        assert _near(colours, colour, tolerance=0.12)


def _frame_colours(image, frame: int) -> np.ndarray:
    image.seek(frame)
    return np.asarray(image.convert("RGB")).reshape(-1, 3) / 255.0


def _near(colours: np.ndarray, colour, tolerance: float = 0.08) -> bool:
    return bool((np.abs(colours - np.asarray(colour)).max(axis=1) < tolerance).any())


def test_replay_gif_is_in_the_reports_eogm_colours_with_a_legend(tmp_path):
    size = 16
    sgm = np.full((size, size), int(Cell.FREE), np.uint8)
    eogm = np.zeros((2, size, size), np.float32)
    eogm[0, :4] = 1.0  # occupied rows ahead
    eogm[1, 4:8] = 1.0  # free
    records = [
        SimpleNamespace(
            flags=SimpleNamespace(accepted=accepted),
            sgm=sgm,
            dynamic_mask=None,
            eogm=eogm,
            future=future,
        )
        for accepted, future in ((True, None), (False, None), (True, np.stack([eogm] * 15)))
    ]
    writer = GifWriter(tmp_path / "stream.gif")
    for record in records:
        writer.log(record)
    writer.close()
    with Image.open(tmp_path / "stream.gif") as gif:
        assert gif.n_frames == 2  # the rejected sweep is skipped
        width, height = gif.size
        assert width == SCALE * (6 * size + 5 * GAP_PX)
        assert (height - SCALE * size - TITLE_PX) % LEGEND_PX == 0  # whole legend lines
        frame = _frame_colours(gif, 1).reshape(gif.size[1], gif.size[0], 3)
    panel = SCALE * (size + GAP_PX)
    eogm_expected = eogm_rgb(eogm)
    for k in (2, 3, 3 + len(FORECAST_PANELS_S) - 1):  # the eOGM and the forecast panels
        cells = frame[
            TITLE_PX : TITLE_PX + SCALE * size : SCALE, k * panel : k * panel + SCALE * size : SCALE
        ]
        assert np.allclose(cells, eogm_expected, atol=0.03), k
    legend = frame[TITLE_PX + SCALE * size :].reshape(-1, 3)
    for _, colour in legend_entries():  # every swatch, the eOGM's colours included
        assert _near(legend, colour, tolerance=0.02)
    assert {tuple(c) for c in EOGM_COLOURS.values()} <= {tuple(c) for _, c in legend_entries()}


def test_summary_sentence_counts_rows_below_every_fair_baseline():
    def row(mse, image_similarity):
        return {"mse": mse, "mse_se": 0.001, "image_similarity": image_similarity}

    results = {
        "double_prong_gt_ego": row(0.019, 3.0),
        "double_prong_predicted_ego": row(0.021, 7.0),
        "double_prong_none_ego": row(0.0199, 6.0),
        "constant_velocity_last_frame": row(0.0205, 6.5),
        "constant_velocity_last_frame_border": row(0.0200, 4.0),
    }
    text = "\n".join(comparison_lines(results))
    assert (
        "Of the 3 learned rows, 2 (all but double_prong_predicted_ego) have a lower MSE than "
        "every baseline with the same pose information and 1 (double_prong_gt_ego) has also "
        "a lower Image Similarity"
    ) in text
    assert "best first): double_prong_gt_ego 1.9000 ± 0.1000, double_prong_none_ego" in text
    assert "| model | baseline |" not in text


@pytest.mark.parametrize("missing", ["mse", "image_similarity"])
def test_scatter_leaves_out_a_row_without_both_means(missing):
    results = _results()
    results["prednet"][missing] = None
    figure = mse_vs_is(results, LEARNED, pose_panels(list(results)))
    markers = sum(len(axis.containers) for axis in figure.axes)
    assert markers <= len(results) - 1
    plt.close(figure)
